//! Tests of `sim.binpick` and `sim.tabletop` renders.

use parry3d::math::Vec3;
use parry3d::query::PointQuery;

use super::binpick::{BinpickParams, build_scene, render_scene, render_scene_with};
use super::scene::Stacking;
use super::tabletop::{self, Motion, TabletopParams, TabletopSim};
use super::tof;

fn params(stacking: Stacking, noise: bool) -> BinpickParams {
    BinpickParams {
        scenes: 3,
        stacking,
        seed: None,
        noise,
        ..BinpickParams::default()
    }
}

#[test]
fn same_seed_same_frame() {
    let p = params(Stacking::Piled, true);
    let a = render_scene(&p, 1, 42);
    let b = render_scene(&p, 1, 42);
    let bits = |f: &flow_core::plugin::SourceFrame| {
        f.cloud
            .points
            .iter()
            .flat_map(|q| q.map(f32::to_bits))
            .collect::<Vec<_>>()
    };
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(a.truth, b.truth);
    let c = render_scene(&p, 1, 43);
    assert_ne!(bits(&a), bits(&c));
}

#[test]
fn cloud_is_organized_with_nan_for_invalid() {
    let f = render_scene(&params(Stacking::Separated, true), 0, 5);
    assert_eq!((f.cloud.width, f.cloud.height), (224, 171));
    assert_eq!(f.cloud.points.len(), 224 * 171);
    let t = f
        .truth
        .as_ref()
        .map(|t| t.instance.clone().unwrap_or_default());
    let inst = t.unwrap_or_default();
    assert_eq!(inst.len(), 224 * 171);
    for (p, i) in f.cloud.points.iter().zip(&inst) {
        let finite = p.iter().all(|v| v.is_finite());
        assert!(finite || p.iter().all(|v| v.is_nan()));
        if !finite {
            assert_eq!(*i, -1);
        }
    }
}

/// How a truth test renders: noise off, noise without range noise, full noise.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Noise {
    Off,
    NoRange,
    Full,
}

/// Worst distances found by [`check_truth`].
#[derive(Default)]
struct TruthStats {
    /// Largest distance of an instance-labelled point to its part's mesh, metres.
    worst: f32,
    /// Instance-labelled points, and those farther than 3 mm from their mesh.
    labelled: usize,
    beyond_3mm: usize,
    /// Flying pixels (valid), and those labelled with a part.
    flying: usize,
    flying_on_parts: usize,
}

/// Checks one frame's per-pixel truth against the posed meshes; see the test below.
fn check_truth(st: Stacking, seed: u64, noise: Noise, stats: &mut TruthStats) {
    let p = params(st, noise != Noise::Off);
    let (scene, camera, _) = build_scene(&p, 0, seed);
    let hits = tof::cast(&scene, &camera);
    let f = render_scene_with(&p, 0, seed, noise == Noise::Full);
    let truth = f.truth.unwrap_or_default();
    let inst = truth.instance.unwrap_or_default();
    let class = truth.class.unwrap_or_default();
    assert_eq!(truth.objects.len(), scene.parts.len());
    let poses: Vec<_> = scene.parts.iter().map(|q| q.pose()).collect();
    let mut fg = 0;
    for (i, q) in f.cloud.points.iter().enumerate() {
        let w = camera.to_world(Vec3::new(q[0], q[1], q[2]));
        // Without range noise only flying pixels leave their ray's hit (by >= 1 mm).
        let flying = noise == Noise::NoRange && (hits[i].depth - q[2]).abs() > 1e-4;
        stats.flying += usize::from(flying);
        let Ok(id) = usize::try_from(inst[i]) else {
            assert_eq!(
                class[i], -1,
                "{st:?} seed {seed}: pixel {i} class without instance"
            );
            if noise != Noise::NoRange || !w.is_finite() {
                continue;
            }
            // Truth must not miss a part: a background point off every bin and table
            // surface may not lie on a part.
            let statics = scene
                .slabs
                .iter()
                .map(|s| s.shape.distance_to_point(&s.pose, w, true))
                .fold(f32::MAX, f32::min);
            if statics > 0.001 {
                for (j, part) in scene.parts.iter().enumerate() {
                    let d = part.model.mesh.distance_to_point(&poses[j], w, false);
                    assert!(
                        d >= 0.0005,
                        "{st:?} seed {seed}: background pixel {i} lies {d} m from part {j} \
                         and {statics} m from the bin"
                    );
                }
            }
            continue;
        };
        fg += 1;
        stats.flying_on_parts += usize::from(flying);
        let part = &scene.parts[id];
        assert_eq!(class[i], part.model.class.index() as i32, "pixel {i}");
        let d = (part.model.mesh.project_point(&poses[id], w, false).point - w).length();
        // Range noise moves a point along its ray by at most 5 sigma (documented model).
        let allowance = if noise == Noise::Full {
            let len = Vec3::from(*q).length();
            5.0 * tof::range_sigma(len) / hits[i].cos_incidence.max(0.25).sqrt()
        } else {
            0.0
        };
        assert!(
            d <= 0.003 + allowance,
            "{st:?} seed {seed} {noise:?}: pixel {i} of part {id} lies {d} m off its mesh"
        );
        stats.worst = stats.worst.max(d);
        stats.labelled += 1;
        stats.beyond_3mm += usize::from(d > 0.003);
    }
    assert!(fg > 500, "{st:?}: only {fg} foreground points");
}

/// Every point labelled with a part lies within 3 mm of that part's posed mesh and
/// carries its class, with noise off and with flying pixels and dropouts on (range
/// noise off, so only the truth's geometry is judged); no background point off the
/// bin lies on a part. With full noise the bound grows by 5 sigma of range noise.
#[test]
fn foreground_points_lie_on_their_meshes() {
    for noise in [Noise::Off, Noise::NoRange, Noise::Full] {
        let mut stats = TruthStats::default();
        for (k, st) in [Stacking::Separated, Stacking::Piled, Stacking::Arbitrary]
            .into_iter()
            .enumerate()
        {
            for seed in [100 + k as u64, 200 + k as u64] {
                check_truth(st, seed, noise, &mut stats);
            }
        }
        eprintln!(
            "{noise:?}: max distance of a labelled point to its mesh {:.6} m; {} of {} \
             beyond 3 mm; {} of {} flying pixels on parts",
            stats.worst, stats.beyond_3mm, stats.labelled, stats.flying_on_parts, stats.flying
        );
        if noise == Noise::NoRange {
            assert!(stats.flying > 1000, "{} flying pixels", stats.flying);
        }
    }
}

/// The table-top truth judged as binpick's above, with flying pixels and dropouts on and
/// range noise off, on still and moving (`free`) frames: every point labelled with an
/// object lies within 3 mm of that object's posed surface and carries its class; no
/// background point off the table and floor lies on an object; some flying pixels are
/// labelled with the object they lie on.
#[test]
fn tabletop_flying_pixels_on_objects_carry_their_labels() {
    let mut stats = TruthStats::default();
    for seed in 0..4 {
        let p = TabletopParams {
            frames: 21,
            sequence_length: 21,
            motion: Motion::Free,
            ..TabletopParams::default()
        };
        let sim = TabletopSim::new(p.clone(), seed).expect("valid parameters");
        let scene = sim.scene(0).expect("scene");
        let cam = scene.camera_pose();
        for index in [0, 20] {
            let (_, t) = sim.time(index);
            let posed: Vec<_> = (0..scene.items.len())
                .map(|i| scene.items[i].body.at(scene.pose(i, t)))
                .collect();
            let far = p.max_depth_m as f32 + 1.0;
            let hits = tabletop::cast(
                &sim.intrinsics(),
                &scene.camera,
                &scene.statics,
                &posed,
                far,
            );
            let f = sim.render_with(index, false).expect("frame");
            let truth = f.truth.unwrap_or_default();
            let inst = truth.instance.unwrap_or_default();
            let class = truth.class.unwrap_or_default();
            let mut fg = 0;
            for (i, q) in f.cloud.points.iter().enumerate() {
                if !q[2].is_finite() {
                    assert_eq!((inst[i], class[i]), (-1, -1), "invalid pixel {i}");
                    continue;
                }
                let w = cam * Vec3::from(*q);
                let flying = (hits[i].depth - q[2]).abs() > 1e-4;
                stats.flying += usize::from(flying);
                let Ok(id) = usize::try_from(inst[i]) else {
                    assert_eq!(
                        class[i], -1,
                        "seed {seed}: pixel {i} class without instance"
                    );
                    let statics = scene
                        .statics
                        .iter()
                        .map(|s| s.surface_distance(w))
                        .fold(f32::MAX, f32::min);
                    if statics > 0.001 {
                        for (j, o) in posed.iter().enumerate() {
                            let d = o.surface_distance(w);
                            assert!(
                                d >= 0.0005,
                                "seed {seed} frame {index}: background pixel {i} lies {d} m \
                                 from object {j} and {statics} m from the table"
                            );
                        }
                    }
                    continue;
                };
                fg += 1;
                stats.flying_on_parts += usize::from(flying);
                assert_eq!(class[i], scene.items[id].body.class, "pixel {i}");
                let d = posed[id].surface_distance(w);
                assert!(
                    d <= 0.003,
                    "seed {seed} frame {index}: pixel {i} of object {id} lies {d} m off it"
                );
                stats.worst = stats.worst.max(d);
                stats.labelled += 1;
            }
            assert!(
                fg > 300,
                "seed {seed} frame {index}: only {fg} object points"
            );
        }
    }
    eprintln!(
        "tabletop: max distance of a labelled point to its object {:.6} m over {} points; \
         {} of {} flying pixels on objects",
        stats.worst, stats.labelled, stats.flying_on_parts, stats.flying
    );
    assert!(stats.flying > 1000, "{} flying pixels", stats.flying);
    assert!(
        stats.flying_on_parts > 20,
        "only {} flying pixels labelled with an object",
        stats.flying_on_parts
    );
}

#[test]
fn noise_matches_the_documented_model() {
    let seed = 9;
    let noisy = render_scene(&params(Stacking::Separated, true), 0, seed);
    let clean = render_scene(&params(Stacking::Separated, false), 0, seed);
    let n = noisy.cloud.points.len() as f64;
    let invalid_noisy = noisy.cloud.points.iter().filter(|p| p[2].is_nan()).count();
    let invalid_clean = clean.cloud.points.iter().filter(|p| p[2].is_nan()).count();
    let extra = (invalid_noisy as f64 - invalid_clean as f64) / n;
    eprintln!("extra invalid fraction with noise: {extra:.4}");
    assert!((0.003..0.012).contains(&extra), "{extra}");
    // Range noise on floor pixels near the image centre (normal incidence).
    let ci = clean
        .truth
        .as_ref()
        .and_then(|t| t.instance.clone())
        .unwrap_or_default();
    let ni = noisy
        .truth
        .as_ref()
        .and_then(|t| t.instance.clone())
        .unwrap_or_default();
    let mut diffs = Vec::new();
    let mut ranges = Vec::new();
    for v in 40..130 {
        for u in 50..170 {
            let i = v * tof::WIDTH + u;
            let (c, q) = (clean.cloud.points[i], noisy.cloud.points[i]);
            if ci[i] != -1 || ni[i] != -1 || !c[2].is_finite() || !q[2].is_finite() {
                continue;
            }
            if (c[2] - 0.42).abs() > 0.002 {
                continue;
            }
            let len = Vec3::from(c).length();
            let diff = (Vec3::from(q).length() - len) as f64;
            if diff.abs() < 0.02 {
                diffs.push(diff);
                ranges.push(len as f64);
            }
        }
    }
    assert!(diffs.len() > 2000, "{} floor pixels", diffs.len());
    let m = diffs.len() as f64;
    let mean = diffs.iter().sum::<f64>() / m;
    // Robust sigma (median absolute deviation): flying pixels at part edges are outliers.
    let mut dev: Vec<f64> = diffs.iter().map(|d| (d - mean).abs()).collect();
    dev.sort_by(f64::total_cmp);
    let sd = 1.4826 * dev[dev.len() / 2];
    let expect = ranges.iter().map(|&r| 0.0005 + 0.0025 * r).sum::<f64>() / m;
    eprintln!("floor range noise sd {sd:.6} m (model {expect:.6} m), mean {mean:.6}");
    assert!((sd / expect - 1.0).abs() < 0.1, "sd {sd} vs {expect}");
    assert!(mean.abs() < 0.0002);
}

#[test]
fn counts_and_sequences_follow_the_stacking() {
    let p = BinpickParams {
        scenes: 12,
        ..BinpickParams::default()
    };
    let planned = super::binpick::plan(&p);
    assert_eq!(planned.len(), 12);
    assert!(planned.iter().all(|q| q.stacking != Stacking::Mixed));
    let f = render_scene(&params(Stacking::Arbitrary, false), 2, 77);
    let n = f.truth.map_or(0, |t| t.objects.len());
    assert!((10..=16).contains(&n), "{n}");
}

#[test]
fn statistics_resemble_the_sample_scenes() {
    let dir = std::path::Path::new("/work/shared/data/sample/binpick/piled");
    let Ok(sample) = crate::io::read_cloud(&dir.join("scene_0000.pcd")) else {
        eprintln!("sample data not found; skipped");
        return;
    };
    let stats = |c: &flow_core::cloud::PointCloud| {
        let valid: Vec<f32> = c
            .points
            .iter()
            .filter(|p| p[2].is_finite())
            .map(|p| p[2])
            .collect();
        let mut z = valid.clone();
        z.sort_by(f32::total_cmp);
        (valid.len() as f64 / c.points.len() as f64, z[z.len() / 2])
    };
    let ours = render_scene(&params(Stacking::Piled, true), 0, 3);
    let (fs, zs) = stats(&sample);
    let (fo, zo) = stats(&ours.cloud);
    eprintln!(
        "valid fraction sample {fs:.3} ours {fo:.3}; median depth sample {zs:.4} ours {zo:.4}"
    );
    assert_eq!(
        (sample.width, sample.height),
        (ours.cloud.width, ours.cloud.height)
    );
    assert!(fo > 0.85 && fs > 0.85);
    assert!((zs - zo).abs() < 0.004);
}

#[test]
fn grazing_limit_invalidates_steep_pixels() {
    let nan = |limit: Option<f64>| {
        let p = BinpickParams {
            grazing_limit_deg: limit,
            ..params(Stacking::Piled, false)
        };
        let f = render_scene(&p, 0, 12);
        f.cloud.points.iter().filter(|q| q[2].is_nan()).count()
    };
    let (all, limited) = (nan(None), nan(Some(60.0)));
    assert!(limited > all, "{limited} vs {all}");
}

#[test]
fn multipath_lengthens_ranges_near_the_walls_only() {
    let base = BinpickParams {
        scenes: 2,
        noise: false,
        ..BinpickParams::default()
    };
    let with = BinpickParams {
        multipath_m: 0.005,
        ..base.clone()
    };
    for scene in 0..2 {
        let a = render_scene(&base, scene, 9).cloud;
        let b = render_scene(&with, scene, 9).cloud;
        let range = |p: &[f32; 3]| Vec3::from(*p).length();
        let mut longest = 0.0f32;
        for (p, q) in a.points.iter().zip(&b.points) {
            if !(flow_core::cloud::is_finite(p) && flow_core::cloud::is_finite(q)) {
                assert_eq!(p[0].is_finite(), q[0].is_finite(), "same pixels valid");
                continue;
            }
            let more = range(q) - range(p);
            assert!((-1e-5..=0.005 + 1e-5).contains(&more), "{more}");
            // Along the same ray.
            let cross = Vec3::from(*p).cross(Vec3::from(*q)).length() / (range(p) * range(q));
            assert!(cross < 1e-5);
            longest = longest.max(more);
        }
        assert!(longest > 0.004, "points at the walls: {longest}");
        // The image centre sees the floor about 10 cm from the nearest wall.
        let c = tof::WIDTH * (tof::HEIGHT / 2) + tof::WIDTH / 2;
        let (p, q) = (a.points[c], b.points[c]);
        if flow_core::cloud::is_finite(&p) {
            assert!(range(&q) - range(&p) < 2e-4, "{:?} {:?}", p, q);
        }
    }
    assert_eq!(
        render_scene(&base, 0, 9).cloud.points,
        render_scene(
            &BinpickParams {
                multipath_m: 0.0,
                ..base.clone()
            },
            0,
            9
        )
        .cloud
        .points,
        "off by default"
    );
}
