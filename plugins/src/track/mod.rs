//! Tracking across frames: stateful nodes that see the frames of a sequence in order.
//!
//! - `track.hungarian`: cross-frame matching of objects by a cost matrix (centroid
//!   distance gated by a maximum speed, descriptor dissimilarity, label mismatch),
//!   solved by our own gated rectangular assignment ([`assignment`]); track births,
//!   deaths and constant-velocity coasting; dynamic features on every object.
//! - `track.particle_filter`: PCL's KLD-adaptive particle filter over the 6-DoF pose of
//!   reference clouds ([`particle_filter`]), with PCL's quantile and resampling defects
//!   fixed.

pub mod assignment;
pub mod hungarian;
pub mod particle_filter;

pub use assignment::{Assignment, CostMatrix, solve, solve_gated};
pub use hungarian::{Hungarian, HungarianParams, TrackFrame};
pub use particle_filter::{ParticleFilter, ParticleFilterParams};

use flow_core::prelude::*;

/// Registers the track family.
pub fn register(r: &mut Registry) {
    r.add(Hungarian);
    r.add(ParticleFilter);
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

    /// Runs `tests/graphs/tabletop-tracking.yaml` over `sequences` scenes of 60 frames
    /// with object 0 of class `class` (`None`: drawn at random) moving as `motion`, and
    /// `track` (YAML flow-map entries, may be empty) added to the tracker's parameters;
    /// the `tracking` metrics.
    fn tabletop_tracking(
        motion: &str,
        class: Option<&str>,
        sequences: usize,
        track: &str,
    ) -> serde_json::Value {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/graphs/tabletop-tracking.yaml");
        let text = std::fs::read_to_string(&path).unwrap();
        let class = class.map_or(String::new(), |c| format!(", moving_class: {c}"));
        let source = format!(
            "params: {{frames: {}, sequence_length: 60, motion: {motion}{class}}}",
            60 * sequences
        );
        let extra = if track.trim().is_empty() {
            String::new()
        } else {
            format!(", {track}")
        };
        let text = text
            .replace(
                "params: {frames: 120, sequence_length: 60, motion: free}",
                &source,
            )
            .replace("{select: central", &format!("{{select: central{extra}"));
        let mut registry = Registry::new();
        crate::register(&mut registry);
        let spec = flow_core::spec::parse(&path, &text).unwrap_or_else(|e| panic!("{e:?}"));
        let graph =
            flow_core::check::check(spec, &registry, Mode::Run).unwrap_or_else(|e| panic!("{e:?}"));
        let opts = flow_core::runtime::RunOptions {
            threads: 2,
            ..Default::default()
        };
        let summary =
            flow_core::runtime::run(&graph, &registry, &opts).unwrap_or_else(|e| panic!("{e:?}"));
        summary.metrics["tracking"].clone()
    }

    /// RMSE per axis (x, y, z in m; roll, pitch, yaw in degrees) of the pooled `tracking`
    /// metrics `m`.
    fn rmse_of(m: &serde_json::Value) -> [f64; 6] {
        let axes = ["x_m", "y_m", "z_m", "roll_deg", "pitch_deg", "yaw_deg"];
        std::array::from_fn(|k| m["rmse"][axes[k]].as_f64().unwrap_or(f64::NAN))
    }

    /// The sequences of `m` whose scores are not all about object 0 (the moving one):
    /// the tracker followed another object there.
    fn off_object(m: &serde_json::Value) -> Vec<String> {
        let mut out = Vec::new();
        for (name, s) in m["sequences"].as_object().into_iter().flatten() {
            let tracks = s["matches_by_track"].as_object();
            let only_0 = tracks.is_some_and(|t| t.len() == 1 && t.contains_key("0"));
            if !only_0 {
                out.push(format!("{name}: {:?}", s["matches_by_track"]));
            }
        }
        out
    }

    /// One line of the RMSE table (millimetres, degrees).
    fn row(motion: &str, class: &str, r: &[f64; 6], m: &serde_json::Value) -> String {
        let sd = |k: usize| {
            // The spread over sequences of the per-sequence RMSE of angle k.
            let axes = ["roll_deg", "pitch_deg", "yaw_deg"];
            let v: Vec<f64> = m["sequences"]
                .as_object()
                .into_iter()
                .flatten()
                .filter_map(|(_, s)| s["rmse"][axes[k]].as_f64())
                .collect();
            let max = v.iter().copied().fold(0.0, f64::max);
            format!("{max:5.1}")
        };
        format!(
            "{motion:6} {class:6} {:5.2} {:5.2} {:5.2} {:6.2} {:6.2} {:6.2}  (worst seq {} {} {}; {} pairs)",
            r[0] * 1e3,
            r[1] * 1e3,
            r[2] * 1e3,
            r[3],
            r[4],
            r[5],
            sd(0),
            sd(1),
            sd(2),
            m["angle_pairs"]
        )
    }

    const MOTIONS: [&str; 7] = ["free", "x", "y", "z", "roll", "pitch", "yaw"];

    /// Tracks `n` sequences of `motion` with `class` moving (`None`: drawn), prints the
    /// row labelled `label`, notes in `failures` what must hold for any setting (position
    /// RMSE below 1 cm, the tracker on object 0 in every sequence), and returns the RMSE.
    fn scored_row(
        motion: &str,
        label: &str,
        class: Option<&str>,
        n: usize,
        track: &str,
        failures: &mut Vec<String>,
    ) -> [f64; 6] {
        let m = tabletop_tracking(motion, class, n, track);
        let r = rmse_of(&m);
        println!("{}", row(motion, label, &r, &m));
        if !r[..3].iter().all(|e| *e < 0.01) {
            failures.push(format!("{motion}/{label}: position RMSE {r:?} m"));
        }
        for s in off_object(&m) {
            failures.push(format!("{motion}/{label}: off object 0 in {s}"));
        }
        r
    }

    /// A sweep for studying the tracker (what docs/performance.md reports): every motion
    /// of `FLOW_PF_MOTIONS` (default all), object 0 of each class of `FLOW_PF_CLASSES`
    /// (default all five; `random` draws it), `FLOW_PF_SEQUENCES` scenes each (default
    /// 6), the tracker's parameters plus `FLOW_PF_TRACK` (YAML flow-map entries). Prints
    /// the RMSE per axis; asserts what must hold for any sensible setting: position RMSE
    /// below 1 cm and the tracker on object 0 in every sequence.
    /// `FLOW_PF_CLASSES=box,teddy cargo test --release -p flow-plugins --lib tabletop_tracking_sweep -- --ignored --nocapture`.
    #[test]
    #[ignore = "release-mode study on simulated table-top sequences"]
    fn tabletop_tracking_sweep() {
        let var = |k: &str, d: &str| std::env::var(k).unwrap_or_else(|_| d.to_string());
        let motions = var("FLOW_PF_MOTIONS", &MOTIONS.join(","));
        let classes = var("FLOW_PF_CLASSES", "box,teddy,cup,can,ball");
        let n: usize = var("FLOW_PF_SEQUENCES", "6").parse().unwrap();
        let track = var("FLOW_PF_TRACK", "");
        println!("tracker: {{select: central, {track}}}, {n} sequences per row");
        println!("motion class  x_mm  y_mm  z_mm  roll°  pitch°  yaw°  (RMSE)");
        let mut failures = Vec::new();
        for class in classes.split(',') {
            for motion in motions.split(',') {
                let c = (class != "random").then_some(class);
                scored_row(motion, class, c, n, &track, &mut failures);
            }
        }
        assert!(failures.is_empty(), "{failures:#?}");
    }

    /// The table-top tracking graph loads and checks (its wiring, the new parameters).
    #[test]
    fn tabletop_tracking_graph_checks() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/graphs/tabletop-tracking.yaml");
        let mut registry = Registry::new();
        crate::register(&mut registry);
        let spec = flow_core::spec::load(&path).unwrap_or_else(|e| panic!("{e:?}"));
        flow_core::check::check(spec, &registry, Mode::Run).unwrap_or_else(|e| panic!("{e:?}"));
    }

    /// Classes of `sim.tabletop` whose rotation the points show: the box (three unequal
    /// sides; only its half-turns map it onto itself, far beyond a sequence's motion) and
    /// the teddy (head, ears, arms, legs). The ball, the can and the cup (whose handle is
    /// often out of view) look the same under some rotations, so their tracked rotation
    /// is not scored against the target; the sweep reports them.
    const OBSERVABLE: [&str; 2] = ["box", "teddy"];

    /// Scenes per class and motion of the target test.
    const SCENES: usize = 8;

    /// Issue 9's particle-filter target on `sim.tabletop` motion sequences, for moving
    /// objects whose rotation is observable ([`OBSERVABLE`]): [`SCENES`] scenes of 60
    /// frames at 30 Hz per class and motion, on the 6-DoF `free` motion and on each
    /// single-axis one. Asserts the target (position RMSE below 1 cm per axis, roll and
    /// yaw RMSE below 5°), the tracker on the moving object in every sequence, and each
    /// RMSE within the limits of `tests/graphs/tabletop-tracking-limits.csv` (what the
    /// tracker reaches, plus a margin; docs/performance.md). Slow in debug builds:
    /// `cargo test --release -p flow-plugins --lib tabletop_pose -- --ignored --nocapture`.
    #[test]
    #[ignore = "release-mode test on simulated table-top sequences"]
    fn tabletop_pose_tracking_meets_the_issue_target() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/graphs");
        let text = std::fs::read_to_string(dir.join("tabletop-tracking-limits.csv")).unwrap();
        // motion,class,x_mm,y_mm,z_mm,roll_deg,pitch_deg,yaw_deg
        let mut limits = std::collections::HashMap::new();
        for line in text
            .lines()
            .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        {
            let f: Vec<&str> = line.split(',').map(str::trim).collect();
            if f[0] == "motion" {
                continue;
            }
            let v: Vec<f64> = f[2..].iter().map(|x| x.parse().unwrap()).collect();
            assert_eq!(v.len(), 6, "{line}");
            limits.insert((f[0].to_string(), f[1].to_string()), v);
        }
        println!("motion class  x_mm  y_mm  z_mm  roll°  pitch°  yaw°  (RMSE)");
        let mut failures = Vec::new();
        for motion in MOTIONS {
            for class in OBSERVABLE {
                let r = scored_row(motion, class, Some(class), SCENES, "", &mut failures);
                // The issue's target on the angles the study tracked.
                for (k, axis) in [(3, "roll"), (5, "yaw")] {
                    if r[k].is_nan() || r[k] >= 5.0 {
                        failures.push(format!("{motion}/{class}: {axis} RMSE {:.2}° ≥ 5°", r[k]));
                    }
                }
                let Some(lim) = limits.get(&(motion.to_string(), class.to_string())) else {
                    failures.push(format!("{motion}/{class}: no limits"));
                    continue;
                };
                let got = [r[0] * 1e3, r[1] * 1e3, r[2] * 1e3, r[3], r[4], r[5]];
                for (k, (g, l)) in got.iter().zip(lim).enumerate() {
                    // NaN (nothing scored) fails too.
                    if g.is_nan() || g > l {
                        failures.push(format!("{motion}/{class}: axis {k} {g:.2} > {l}"));
                    }
                }
            }
        }
        assert!(failures.is_empty(), "targets missed: {failures:#?}");
    }
}
