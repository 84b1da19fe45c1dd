//! Helpers shared by the end-to-end tests.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report
#![allow(dead_code)]

use std::path::Path;
use std::process::{Command, Output};

/// Runs the `flow` binary from the repository root.
pub fn flow(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_flow"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("flow runs")
}

/// Standard output and standard error as text.
pub fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// `DIR/summary.json`, parsed.
pub fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(dir.join("summary.json")).expect("summary.json exists"))
        .expect("summary.json parses")
}

/// Arguments that make `graphs/binpick.yaml` train a small forest (12 scenes) once for
/// all tests of a test binary, in the target's temp folder.
pub fn small_training() -> Vec<String> {
    let models = Path::new(env!("CARGO_TARGET_TMPDIR")).join("models-small");
    vec![
        "--set".into(),
        "train.scenes=12".into(),
        "--models".into(),
        models.display().to_string(),
    ]
}

/// `flow ARGS` with [`small_training`] appended: for runs of `graphs/binpick.yaml`.
pub fn flow_binpick(args: &[&str]) -> Output {
    let extra = small_training();
    let mut all: Vec<&str> = args.to_vec();
    all.extend(extra.iter().map(String::as_str));
    flow(&all)
}
