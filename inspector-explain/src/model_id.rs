//! The id a checkpoint is shown under, one rule for everyone: the server's registry names its
//! models with it and the reports name theirs, so a report's model and the server's are the
//! same string.

use std::path::Path;

/// The id of a checkpoint: for a file under a models directory, its path below the directory
/// without `.safetensors`, components joined by `:` (as the server names it, e.g.
/// `Pendulum-v1-protosac-seed0:agent`); for a file named alone, its file stem, prefixed by its
/// folder when the stem is `agent` (as `protosac train` names every checkpoint).
pub fn model_id(path: &Path, root: Option<&Path>) -> String {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    if let Some(rel) = root.and_then(|r| path.strip_prefix(r).ok()) {
        let rel = rel.with_extension("");
        return rel.components().map(|c| c.as_os_str().to_string_lossy()).collect::<Vec<_>>().join(":");
    }
    match path.parent().and_then(|p| p.file_name()) {
        Some(dir) if stem == "agent" => format!("{}:{stem}", dir.to_string_lossy()),
        _ => stem,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_follow_the_server_and_train() {
        let root = Path::new("/runs");
        assert_eq!(model_id(Path::new("/runs/a/agent.safetensors"), Some(root)), "a:agent");
        assert_eq!(
            model_id(Path::new("/runs/demo/checkpoints/step_30000.safetensors"), Some(root)),
            "demo:checkpoints:step_30000"
        );
        assert_eq!(model_id(Path::new("/x/run1/agent.safetensors"), None), "run1:agent");
        assert_eq!(model_id(Path::new("/x/pendulum-sac.safetensors"), None), "pendulum-sac");
        // A file outside the root is named as if alone.
        assert_eq!(model_id(Path::new("/x/run1/agent.safetensors"), Some(root)), "run1:agent");
    }
}
