//! Schemathesis (PyPI) fuzzes the real server from its own /openapi.json: no request may get a
//! 5xx, and responses must match the documented status codes, content types and schemas. The
//! server serves a sweep directory beside a loose model (`sweeps.rs`), so `/api/sweeps` answers
//! with real cells and `/api/models` with sweep members.
//! (`positive_data_acceptance` is left out: the schema cannot say that a state needs obs_dim
//! finite numbers, so schema-valid inputs can rightly get 400.) Schemathesis comes from the
//! venv `make setup-test` provisions; this test never installs anything.

use crate::common::{heavy, venv_program, Server};
use std::process::Command;

#[test]
fn schemathesis_finds_no_server_errors() {
    let schemathesis = venv_program("schemathesis");
    let _one_at_a_time = heavy();
    let server = Server::on_dir(None, crate::sweeps::sweep_models_dir());
    let out = Command::new(&schemathesis)
        .args([
            "run",
            &format!("{}/openapi.json", server.url),
            "--checks",
            "all",
            "--exclude-checks",
            "positive_data_acceptance",
        ])
        .args(["--max-examples", "10", "--seed", "1", "--generation-deterministic", "--no-color"])
        .env("SCHEMATHESIS_HOOKS", "")
        .output()
        .expect("run schemathesis");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "schemathesis failed:\n{text}\n{}\n--- server stderr:\n{}",
        String::from_utf8_lossy(&out.stderr),
        server.log()
    );
    assert!(text.contains("passed") && !text.contains("failed"), "{text}");
}
