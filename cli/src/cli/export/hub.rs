//! `protosac export --hub DIR`: a Hugging Face model repository laid out as rl-zoo3's
//! `push_to_hub` lays one out before uploading (rl_zoo3/push_to_hub.py with huggingface_sb3's
//! `_generate_metadata` and `_evaluate_agent`): README.md, a model card whose YAML front matter
//! has `library_name`, `tags` and a `model-index` with `mean_reward` "M +/- S" over a
//! deterministic evaluation of the final model, `results.json` with that evaluation, the
//! files themselves (the checkpoint, the ONNX policy) and `replay.gif`, one explained episode
//! (`protosac video`'s GIF). Uploading needs the network and is left to `huggingface-cli upload`.

use super::file_name;
use anyhow::{Context, Result};
use inspector_core::checkpoint::write_atomic;
use inspector_core::explain::evaluate::{self, EvalResult};
use inspector_core::explain::video::{write_episode_gif, VideoOptions, DEFAULT_FPS};
use inspector_core::explain::{onnx, Algo, Model};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// rl-zoo3's `--n-eval-episodes` default for `push_to_hub`.
pub const DEFAULT_EVAL_EPISODES: usize = 10;
/// An evaluation is one batch of env copies (evaluate.rs); beyond this it is a mistake.
const MAX_EVAL_EPISODES: usize = 1000;
/// The `library_name` of the card (the Hub shows it as the model's library).
pub const LIBRARY_NAME: &str = "protosac-inspector";

pub fn check_episodes(episodes: usize) -> Result<()> {
    evaluate::check_episodes(episodes, MAX_EVAL_EPISODES).context("--hub-eval-episodes")?;
    Ok(())
}

/// How the card's evaluation runs.
pub struct HubOptions {
    pub episodes: usize,
    /// Episode k is reset with seed `seed + k`.
    pub seed: u64,
}

/// What `write` put in the folder.
pub struct HubCard {
    pub dir: PathBuf,
    pub eval: EvalResult,
    pub files: Vec<String>,
}

impl HubCard {
    pub fn summary(&self) -> String {
        format!(
            "wrote {} ({}): mean_reward {} over {} episodes",
            self.dir.display(),
            self.files.join(", "),
            mean_reward(&self.eval),
            self.eval.returns.len()
        )
    }
}

/// The Hub's name for the algorithm (the card's title and `model-index` name).
pub fn algo_name(algo: Algo) -> &'static str {
    match algo {
        Algo::Sac => "SAC",
        Algo::ProtoSac => "ProtoSAC",
        Algo::SharedPwNet => "Shared-PW-Net",
        Algo::MixtureImitation => "Mixture-Imitation",
    }
}

/// huggingface_sb3's metric value: `f"{mean_reward:.2f} +/- {std_reward:.2f}"`.
pub fn mean_reward(eval: &EvalResult) -> String {
    format!("{:.2} +/- {:.2}", eval.mean, eval.std)
}

/// Evaluates `model` and writes the repository into `dir`: the checkpoint (copied from
/// `checkpoint`), the ONNX file (`onnx_bytes`, named as `onnx_path`), results.json and README.md.
/// Every file is written atomically; nothing else in `dir` is touched.
pub fn write(
    dir: &Path,
    checkpoint: &Path,
    model: &Model,
    onnx_path: &Path,
    onnx_bytes: &[u8],
    opts: &HubOptions,
) -> Result<HubCard> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let eval = evaluate::evaluate(model, &model.info.env_id, opts.episodes, opts.seed)?;
    let checkpoint_name = file_name(checkpoint)?;
    let bytes = std::fs::read(checkpoint).with_context(|| format!("reading {}", checkpoint.display()))?;
    write_atomic(&dir.join(&checkpoint_name), &bytes)?;
    let onnx_name = file_name(onnx_path)?;
    write_atomic(&dir.join(&onnx_name), onnx_bytes)?;
    let results = serde_json::json!({
        "mean_reward": eval.mean,
        "std_reward": eval.std,
        "is_deterministic": true,
        "n_eval_episodes": opts.episodes,
        "eval_datetime": crate::cli::utc::rfc3339(std::time::SystemTime::now()),
        // Beyond huggingface_sb3's fields: what makes the evaluation repeatable.
        "seed": opts.seed,
        "returns": eval.returns,
        "lengths": eval.lengths,
    });
    write_atomic(&dir.join(RESULTS_NAME), format!("{results:#}\n").as_bytes())?;
    let mut files = vec![checkpoint_name, onnx_name, RESULTS_NAME.to_string()];
    // As huggingface_sb3's `_generate_replay`: one deterministic episode (here the evaluation's
    // first, seed `seed`), and a repository without it rather than none when it fails.
    let replay = VideoOptions { seed: opts.seed, episodes: 1, max_steps: None, fps: DEFAULT_FPS };
    let replay_written = match write_episode_gif(model, &replay, &dir.join(REPLAY_NAME), |_| {}) {
        Ok(_) => {
            files.push(REPLAY_NAME.to_string());
            true
        }
        Err(e) => {
            eprintln!("warning: no {REPLAY_NAME} in {} (the card goes without it): {e}", dir.display());
            false
        }
    };
    let card = model_card(model, &eval, opts, &files, replay_written);
    write_atomic(&dir.join("README.md"), card.as_bytes())?;
    let mut listed = vec!["README.md".to_string()];
    listed.extend(files);
    Ok(HubCard { dir: dir.to_path_buf(), eval, files: listed })
}

/// huggingface_sb3's name for the evaluation file.
const RESULTS_NAME: &str = "results.json";
/// The replay's file name (huggingface_sb3's is replay.mp4; a GIF needs no ffmpeg).
pub const REPLAY_NAME: &str = "replay.gif";

/// A YAML scalar: JSON's string syntax is YAML's double-quoted one, so any text is safe.
fn yaml_str(s: &str) -> String {
    serde_json::to_string(s).expect("a string serialises")
}

/// The YAML front matter: huggingface_sb3's `_generate_metadata` (library, tags with the env
/// id, and `metadata_eval_result`'s model-index) with our library name and tags.
pub fn front_matter(model: &Model, eval: &EvalResult) -> String {
    let env = &model.info.env_id;
    let name = algo_name(model.info.algo);
    let mut y = String::from("---\n");
    writeln!(y, "library_name: {}", yaml_str(LIBRARY_NAME)).unwrap();
    y.push_str("tags:\n");
    for tag in [env.as_str(), "deep-reinforcement-learning", "reinforcement-learning", LIBRARY_NAME, "onnx"] {
        writeln!(y, "- {}", yaml_str(tag)).unwrap();
    }
    if model.proto().is_some() {
        y.push_str("- \"prototype-networks\"\n- \"interpretability\"\n");
    }
    y.push_str("model-index:\n");
    writeln!(y, "- name: {}", yaml_str(name)).unwrap();
    y.push_str("  results:\n  - task:\n      type: \"reinforcement-learning\"\n      name: \"reinforcement-learning\"\n");
    writeln!(y, "    dataset:\n      name: {}\n      type: {}", yaml_str(env), yaml_str(env)).unwrap();
    y.push_str("    metrics:\n    - type: \"mean_reward\"\n");
    writeln!(y, "      value: {}", yaml_str(&mean_reward(eval))).unwrap();
    y.push_str("      name: \"mean_reward\"\n      verified: false\n---\n");
    y
}

fn model_card(model: &Model, eval: &EvalResult, opts: &HubOptions, files: &[String], replay: bool) -> String {
    let info = &model.info;
    let (name, env) = (algo_name(info.algo), &info.env_id);
    let (checkpoint, onnx_file) = (&files[0], &files[1]);
    let mut s = front_matter(model, eval);
    writeln!(s, "\n# **{name}** agent playing **{env}**\n").unwrap();
    writeln!(
        s,
        "A **{name}** agent for **{env}** (step {}, seed {}), trained and exported with ProtoSAC Inspector.",
        info.step, info.seed
    )
    .unwrap();
    match model.proto() {
        Some(p) => writeln!(
            s,
            "Its actor decides by similarity to {} learned prototype states: the ONNX file returns, with each \
             action, the similarity to every prototype, their weights, the most active one and the action \
             without it, so the policy says why it acts wherever it runs.",
            p.n
        )
        .unwrap(),
        None => s.push_str("A plain SAC actor (no prototypes): the ONNX file returns the action.\n"),
    }
    if replay {
        writeln!(
            s,
            "\n![One deterministic episode: the env, the most active prototype's source state, the weights]({REPLAY_NAME})"
        )
        .unwrap();
    }
    writeln!(s, "\n## Evaluation\n").unwrap();
    writeln!(
        s,
        "mean_reward **{}** over {} deterministic episodes of the final model (episode k reset with seed {} + k; \
         per episode in `{RESULTS_NAME}`).",
        mean_reward(eval),
        opts.episodes,
        opts.seed
    )
    .unwrap();
    writeln!(s, "\n## Files\n").unwrap();
    writeln!(
        s,
        "- `{checkpoint}`: the checkpoint (safetensors; its config is in `__metadata__`, and NumPy alone can \
         recompute the policy from it)."
    )
    .unwrap();
    let outputs = onnx::output_names(model).iter().map(|o| format!("`{o}`")).collect::<Vec<_>>().join(", ");
    writeln!(
        s,
        "- `{onnx_file}`: the deterministic policy, ONNX opset 17. Input `{}` float32 [batch, {}]; outputs {outputs}.",
        onnx::INPUT,
        model.obs_dim()
    )
    .unwrap();
    writeln!(s, "- `{RESULTS_NAME}`: the evaluation above.").unwrap();
    if replay {
        writeln!(
            s,
            "- `{REPLAY_NAME}`: episode 0 of the evaluation (seed {}), each frame the env, the most active \
             prototype's source state and the weights (`protosac video`).",
            opts.seed
        )
        .unwrap();
    }
    let zeros = vec!["0.0"; model.obs_dim()].join(", ");
    writeln!(
        s,
        "\n## Usage\n\nWith onnxruntime (`pip install onnxruntime`):\n\n```python\nimport numpy as np\n\
         import onnxruntime as ort\n\nsession = ort.InferenceSession(\"{onnx_file}\")\n\
         obs = np.array([[{zeros}]], dtype=np.float32)  # [batch, {}]\n\
         names = [o.name for o in session.get_outputs()]\n\
         out = dict(zip(names, session.run(None, {{\"{}\": obs}})))\nprint(out[\"action\"])\n```\n",
        model.obs_dim(),
        onnx::INPUT
    )
    .unwrap();
    writeln!(
        s,
        "With ProtoSAC Inspector:\n\n```sh\nprotosac eval --model {checkpoint} --episodes {} --seed {}\n\
         protosac explain --model {checkpoint} --state {}\nprotosac serve --models .\n```",
        opts.episodes,
        opts.seed,
        vec!["0"; model.obs_dim()].join(",")
    )
    .unwrap();
    s
}
