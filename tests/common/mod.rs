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

/// Checks a report page: every picture is an inline PNG or SVG that decodes, the page
/// names no network resource, and — where Chromium is installed (`/usr/bin/chromium`, or
/// `FLOW_CHROMIUM`) — the page loads headless with every image decoded and a screenshot
/// is taken next to it. With `FLOW_REQUIRE_CHROMIUM=1` (set by `.ci/run`) a missing
/// browser fails the check. Returns the number of pictures.
pub fn check_report(page: &Path) -> usize {
    use base64::Engine;
    let html = std::fs::read_to_string(page).expect("index.html exists");
    assert!(html.starts_with("<!DOCTYPE html>"));
    assert!(
        !html.contains("http://") && !html.contains("https://") && !html.contains("src=\"/"),
        "the page must be self-contained"
    );
    let mut n = 0;
    for part in html.split("<img ").skip(1) {
        let src = part
            .split("src=\"")
            .nth(1)
            .and_then(|s| s.split('"').next())
            .expect("every image has a src");
        let (kind, data) = src
            .strip_prefix("data:image/")
            .and_then(|s| s.split_once(";base64,"))
            .unwrap_or_else(|| panic!("image not inline: {}", &src[..src.len().min(60)]));
        let bytes = base64::engine::general_purpose::STANDARD
            .decode(data)
            .expect("base64 decodes");
        match kind {
            "png" => {
                let img = image::load_from_memory(&bytes).expect("PNG decodes");
                assert!(img.width() > 10 && img.height() > 10);
            }
            "svg+xml" => {
                let svg = String::from_utf8(bytes).expect("SVG is text");
                assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
            }
            other => panic!("unexpected image type {other}"),
        }
        n += 1;
    }
    let browser = std::env::var("FLOW_CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    if !Path::new(&browser).exists() {
        assert!(
            std::env::var("FLOW_REQUIRE_CHROMIUM").is_err(),
            "FLOW_REQUIRE_CHROMIUM is set but {browser} is missing"
        );
        eprintln!("note: {browser} not installed; the browser half of the report check is skipped");
        return n;
    }
    let url = format!("file://{}", page.canonicalize().unwrap().display());
    let headless = |extra: &[&str]| {
        let out = Command::new(&browser)
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--hide-scrollbars",
                "--virtual-time-budget=10000",
                "--window-size=1400,2000",
            ])
            .args(extra)
            .arg(&url)
            .output()
            .expect("chromium starts");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let dom = headless(&["--dump-dom"]);
    let body = dom
        .split("<body")
        .nth(1)
        .and_then(|b| b.split('>').next())
        .expect("the DOM has a body");
    assert!(
        body.contains(&format!("data-images=\"ok {n}\"")),
        "not every image loaded in Chromium: <body{body}>"
    );
    let shot = page.with_file_name("screenshot.png");
    let arg = format!("--screenshot={}", shot.display());
    headless(&[&arg]);
    let img = image::open(&shot).expect("the screenshot is a PNG");
    assert_eq!((img.width(), img.height()), (1400, 2000));
    n
}

/// Every file under `dir` (relative path → bytes), `summary.json` left out; files that
/// vanish while listed (a running writer's temp files) are left out too.
pub fn result_files(dir: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    let mut out = std::collections::BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.file_name().is_some_and(|n| n != "summary.json")
                && let Ok(bytes) = std::fs::read(&p)
            {
                let rel = p.strip_prefix(dir).unwrap().display().to_string();
                out.insert(rel, bytes);
            }
        }
    }
    out
}
