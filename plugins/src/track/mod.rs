//! Tracking across frames: stateful nodes that see the frames of a sequence in order.
//!
//! - `track.hungarian`: cross-frame matching of objects by a cost matrix (centroid
//!   distance gated by a maximum speed, descriptor dissimilarity, label mismatch),
//!   solved by our own gated rectangular assignment ([`assignment`]); track births,
//!   deaths and constant-velocity coasting; dynamic features on every object.

pub mod assignment;
pub mod hungarian;

pub use assignment::{Assignment, CostMatrix, solve, solve_gated};
pub use hungarian::{Hungarian, HungarianParams, TrackFrame};

use flow_core::prelude::*;

/// Registers the track family.
pub fn register(r: &mut Registry) {
    r.add(Hungarian);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::evaluate::tracking::{Tracking, tests::scene};
    use flow_core::testkit::TestNode;
    use serde_json::json;

    /// Constant velocity, crossing paths and an object the detector misses for 2 frames,
    /// through `track.hungarian` and `evaluate.tracking`, counted by hand.
    #[test]
    fn tracker_and_evaluator_on_a_synthetic_sequence() {
        let mut track = TestNode::build(&Hungarian, "track", json!({"dt_s": 1.0})).unwrap();
        let mut eval = TestNode::build(&Tracking, "tracking", json!({})).unwrap();
        let mut ids = Vec::new();
        for k in 0..8 {
            let x = k as f64;
            // A moves +x, B −x 0.3 m beside it (they cross between frames 3 and 4),
            // C stands; A is not detected in frames 4 and 5 (but is in the truth).
            let truths = [
                (1, [-3.5 + x, 0.0, 0.0]),
                (2, [3.5 - x, 0.3, 0.0]),
                (3, [0.0, 5.0, 0.0]),
            ];
            let hidden = k == 4 || k == 5;
            let hyps: Vec<(i64, Option<i64>)> = truths
                .iter()
                .filter(|t| !(hidden && t.0 == 1))
                .map(|t| (t.0, None))
                .collect();
            let (truth, source, objects) = scene(&truths, &hyps);
            let out = track.run_frame(k, None, &[("objects", &objects)]).unwrap();
            let tracked = out.get("objects").unwrap().clone();
            if let Value::Objects(o) = &tracked {
                ids.push(o.items.iter().map(|o| o.track).collect::<Vec<_>>());
            }
            eval.run_truth(k, &truth, &source, &[("objects", &tracked)])
                .unwrap();
        }
        let all = vec![Some(0), Some(1), Some(2)];
        let without_a = vec![Some(1), Some(2)];
        for (k, frame) in ids.iter().enumerate() {
            let expected = if k == 4 || k == 5 { &without_a } else { &all };
            assert_eq!(frame, expected, "frame {k}: {ids:?}");
        }
        let m = eval.finish().unwrap().unwrap();
        assert_eq!(m["truth_objects"], json!(24));
        assert_eq!(m["misses"], json!(2));
        assert_eq!(m["false_positives"], json!(0));
        assert_eq!(m["id_switches"], json!(0));
        assert_eq!(m["fragmentations"], json!(1));
        assert!((m["mota"].as_f64().unwrap() - 11.0 / 12.0).abs() < 1e-12);
        assert_eq!(m["continuations"], json!(21));
        assert!((m["continuations_kept"].as_f64().unwrap() - 18.0 / 21.0).abs() < 1e-12);
        assert_eq!(m["continuations_kept_detected"], json!(1.0));
    }

    /// Issue 9's target on `sim.lidar` sequences through `tests/graphs/lidar-tracking.yaml`
    /// (DBSCAN → `track.hungarian` → `evaluate.tracking`): at least 95 % of the true track
    /// continuations (among those detected in both frames) kept, at most one identity
    /// switch per 100 track-frames. Slow in debug builds:
    /// `cargo test --release -p flow-plugins --lib lidar_tracking -- --ignored --nocapture`.
    #[test]
    #[ignore = "release-mode test on simulated lidar sequences"]
    fn lidar_tracking_meets_the_issue_target() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/graphs/lidar-tracking.yaml");
        let mut registry = Registry::new();
        crate::register(&mut registry);
        let spec = flow_core::spec::load(&path).unwrap_or_else(|e| panic!("{e:?}"));
        let graph =
            flow_core::check::check(spec, &registry, Mode::Run).unwrap_or_else(|e| panic!("{e:?}"));
        let opts = flow_core::runtime::RunOptions {
            threads: 2,
            ..Default::default()
        };
        let summary =
            flow_core::runtime::run(&graph, &registry, &opts).unwrap_or_else(|e| panic!("{e:?}"));
        let m = &summary.metrics["tracking"];
        println!("{}", serde_json::to_string_pretty(m).unwrap_or_default());
        let kept = m["continuations_kept_detected"].as_f64().unwrap_or(0.0);
        let switches = m["switches_per_100_track_frames"]
            .as_f64()
            .unwrap_or(f64::MAX);
        assert!(kept >= 0.95, "continuations kept {kept}");
        assert!(switches <= 1.0, "switches per 100 track-frames {switches}");
    }
}
