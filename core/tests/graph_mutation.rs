//! Mutated graph files never panic the parser or the checker: each gives a report or a
//! checked graph. The seeds are the engine's YAML and RON test graphs and a graph using
//! every kind of input wiring; mutations cut, duplicate, swap and insert text.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

use std::path::Path;

use flow_core::check::check;
use flow_core::plugin::Mode;
use flow_core::registry::Registry;
use flow_core::spec::parse;
use proptest::prelude::*;

const WIRED: &str = "flow: 1\nname: wired\nseed: 3\nclasses: [a, b]\nsource: {plugin: test.frames, params: {frames: 2, points: 20}}\ntrain: {plugin: test.frames}\nnodes:\n  - {id: j, plugin: test.jitter, params: {amount_m: 0.01}, on_error: skip_frame}\n  - {id: s, plugin: test.split, in: j, params: {chunk: 5}}\n  - {id: k, plugin: test.join, in: {cloud: j.cloud, objects: s.objects}}\n  - id: c\n    plugin: test.count\n    in: s.rest\ncompare: {trials: 2, variants: {x: {node: c, plugin: test.count}}}\n";

fn seeds() -> Vec<(&'static str, String)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/graphs");
    vec![
        (
            "g.yaml",
            std::fs::read_to_string(root.join("engine.yaml")).unwrap(),
        ),
        (
            "g.ron",
            std::fs::read_to_string(root.join("engine.ron")).unwrap(),
        ),
        ("g.yaml", WIRED.to_string()),
    ]
}

/// Fragments that make the parser and checker take their less common paths.
const PIECES: &[&str] = &[
    ":",
    "- ",
    "{",
    "}",
    "[",
    "]",
    ",",
    "\"",
    "'",
    "#",
    "\n",
    "  ",
    "\t",
    "&a",
    "*a",
    "!!str",
    "~",
    "null",
    "1e400",
    "-0",
    "0x1F",
    "yes",
    "in: ",
    "plugin: ",
    "params: ",
    "id: ",
    "on_error: ",
    "test.pass",
    "test.nope",
    ".cloud",
    "(",
    ")",
    "Some(",
    "\u{0}",
    "é",
    "|",
    ">",
    "---",
    "...",
];

#[derive(Debug, Clone)]
enum Op {
    Delete(usize, usize),
    Insert(usize, usize),
    Duplicate(usize, usize),
    SwapLines(usize, usize),
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        (any::<usize>(), 1usize..40).prop_map(|(a, n)| Op::Delete(a, n)),
        (any::<usize>(), 0..PIECES.len()).prop_map(|(a, p)| Op::Insert(a, p)),
        (any::<usize>(), 1usize..60).prop_map(|(a, n)| Op::Duplicate(a, n)),
        (any::<usize>(), any::<usize>()).prop_map(|(a, b)| Op::SwapLines(a, b)),
    ]
}

fn boundary(s: &str, at: usize) -> usize {
    let mut i = at % (s.len() + 1);
    while !s.is_char_boundary(i) {
        i -= 1;
    }
    i
}

fn apply(s: &mut String, op: &Op) {
    match *op {
        Op::Delete(a, n) => {
            let a = boundary(s, a);
            let b = boundary(s, a + n);
            s.replace_range(a..b.max(a), "");
        }
        Op::Insert(a, p) => {
            let a = boundary(s, a);
            s.insert_str(a, PIECES[p]);
        }
        Op::Duplicate(a, n) => {
            let a = boundary(s, a);
            let b = boundary(s, a + n).max(a);
            let piece = s[a..b].to_string();
            s.insert_str(b, &piece);
        }
        Op::SwapLines(a, b) => {
            let mut lines: Vec<String> = s.lines().map(str::to_string).collect();
            if !lines.is_empty() {
                let (a, b) = (a % lines.len(), b % lines.len());
                lines.swap(a, b);
                *s = lines.join("\n");
            }
        }
    }
}

fn registry() -> Registry {
    let mut r = Registry::new();
    flow_core::testkit::register(&mut r);
    r
}

#[test]
fn the_seeds_are_valid_graphs() {
    let r = registry();
    for (name, text) in seeds() {
        let spec = parse(Path::new(name), &text).unwrap_or_else(|e| panic!("{name}: {e}"));
        check(spec, &r, Mode::Run).unwrap_or_else(|e| panic!("{name}: {e}"));
    }
}

/// Cases per run: `PROPTEST_CASES` for a longer run, else `default`.
fn cases(default: u32) -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(5_000), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn mutated_graphs_give_a_report_or_a_graph(seed in 0usize..3, ops in prop::collection::vec(op(), 1..6)) {
        let r = registry();
        let (name, mut text) = seeds().swap_remove(seed);
        for o in &ops {
            apply(&mut text, o);
        }
        if let Ok(spec) = parse(Path::new(name), &text) {
            for mode in [Mode::Run, Mode::Train] {
                if let Err(report) = check(spec.clone(), &r, mode) {
                    // Rendering the report walks every position it names.
                    prop_assert!(!report.to_string().is_empty());
                }
            }
        }
    }
}
