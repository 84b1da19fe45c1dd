//! `describe.fpfh`: per-point 33-bin Fast Point Feature Histograms with PCL 1.13's
//! weighting (`algorithms.md` §1), and one pooled histogram per object.
//!
//! SPFH(p) bins the pair features of p with every other point strictly within
//! `radius_m` (f1 over `[−π, π]`, f2 and f3 over `[−1, 1]`, 11 bins each, increments
//! `100/(|N|−1)`). FPFH(p) = Σ_q SPFH(q)/d²(p, q) over the neighbours at non-zero
//! distance — PCL's quirk: weight 1/squared distance and no SPFH(p) term — and each
//! 11-bin block is rescaled to sum to 100 (a point without neighbours keeps zeros).
//!
//! Pooling: the object descriptor `fpfh` is the mean of the per-point histograms of the
//! points that have at least one neighbour, so each of its blocks also sums to 100.

use flow_core::prelude::*;
use rayon::prelude::*;

use super::pfh::{angle_bin, pair_features, unit_bin};
use crate::geom::SpatialIndex;

/// Bins per feature.
const BINS: usize = 11;
/// Histogram length.
pub const FPFH_LEN: usize = 3 * BINS;

/// Squared distance summed as FLANN's L2 does (sequentially, in `f32`).
#[inline]
fn dist2(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
}

/// The FPFH of every point in `valid` (points with finite position and normal), using
/// neighbours among `valid` strictly within `radius`. One histogram per entry of `valid`,
/// in that order.
pub fn fpfh(
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    valid: &[usize],
    radius: f64,
) -> Vec<[f32; FPFH_LEN]> {
    let index = SpatialIndex::from_subset(points, valid);
    // Row of each cloud index in `valid` (u32::MAX: not indexed).
    let mut row = vec![u32::MAX; points.len()];
    for (r, &i) in valid.iter().enumerate() {
        row[i] = r as u32;
    }
    // SPFH of every point, with its neighbour rows and block sums.
    let spfh: Vec<(Vec<u32>, [f32; FPFH_LEN], [f64; 3])> = valid
        .par_iter()
        .map_init(Vec::new, |nb, &p| {
            index.within(&points[p], radius, nb);
            let mut h = [0f32; FPFH_LEN];
            let incr = 100.0f32 / (nb.len() as f32 - 1.0);
            for &q in nb.iter() {
                if q == p {
                    continue;
                }
                let Some(f) = pair_features(points[p], normals[p], points[q], normals[q]) else {
                    continue;
                };
                h[angle_bin(f[0], BINS)] += incr;
                h[BINS + unit_bin(f[1], BINS)] += incr;
                h[2 * BINS + unit_bin(f[2], BINS)] += incr;
            }
            let sums =
                [0, 1, 2].map(|b| h[b * BINS..(b + 1) * BINS].iter().map(|v| *v as f64).sum());
            (nb.iter().map(|&q| row[q]).collect(), h, sums)
        })
        .collect();
    spfh.par_iter()
        .enumerate()
        .map(|(r, (nb, _, _))| {
            let p = &points[valid[r]];
            let mut h = [0f32; FPFH_LEN];
            let mut sums = [0f64; 3];
            for &q in nb {
                let d2 = dist2(p, &points[valid[q as usize]]);
                if d2 == 0.0 {
                    continue;
                }
                let w = 1.0f32 / d2;
                let (_, s, block) = &spfh[q as usize];
                for (hb, sb) in h.iter_mut().zip(s) {
                    *hb += sb * w;
                }
                // PCL sums the weighted bins in f64; the weighted block sums equal that
                // up to rounding, and keep the loop above vectorisable.
                for k in 0..3 {
                    sums[k] += block[k] * w as f64;
                }
            }
            for (block, sum) in sums.iter().enumerate() {
                if *sum != 0.0 {
                    let f = 100.0 / sum;
                    for v in &mut h[block * BINS..(block + 1) * BINS] {
                        *v = (*v as f64 * f) as f32;
                    }
                }
            }
            h
        })
        .collect()
}

/// The mean of the histograms that are not all zero; zeros when none is.
pub fn pool_mean(hists: &[[f32; FPFH_LEN]]) -> Vec<f32> {
    let mut sum = vec![0f64; FPFH_LEN];
    let mut n = 0usize;
    for h in hists.iter().filter(|h| h.iter().any(|v| *v != 0.0)) {
        for (s, v) in sum.iter_mut().zip(h) {
            *s += *v as f64;
        }
        n += 1;
    }
    sum.iter().map(|s| (s / n.max(1) as f64) as f32).collect()
}

/// Parameters of `describe.fpfh`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FpfhParams {
    /// Neighbourhood radius (strict), used for both the SPFH and the weighting step; it
    /// should exceed the normals' radius (PCL's `setRadiusSearch`).
    #[schemars(extend("unit" = "m", "exclusiveMinimum" = 0.0))]
    pub radius_m: f64,
    /// Also store the per-point histograms as the descriptor `fpfh_points` (one 33-vector
    /// per point with a valid normal, in point order).
    #[serde(default = "yes")]
    pub per_point: bool,
    /// Refuse objects with more than this fraction of invalid normals.
    #[serde(default = "super::default_max_invalid")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub max_invalid_normals: f64,
}

fn yes() -> bool {
    true
}

impl Params for FpfhParams {}

/// The `describe.fpfh` plugin.
pub struct Fpfh;

impl Plugin for Fpfh {
    type Params = FpfhParams;
    fn name(&self) -> &'static str {
        "describe.fpfh"
    }
    fn doc(&self) -> &'static str {
        "33-bin FPFH per point (PCL weighting) and their mean per object; needs normals"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        super::objects_in("objects with normals")
    }
    fn outputs(&self) -> Vec<PortSpec> {
        super::objects_out(
            "the objects with the descriptors `fpfh` (mean, one 33-vector) and, with \
             `per_point`, `fpfh_points`",
        )
    }
    fn build(&self, p: FpfhParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(FpfhNode(p))))
    }
}

struct FpfhNode(FpfhParams);

impl Node for FpfhNode {
    fn process(&self, _: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let p = &self.0;
        let out = super::map_objects(super::objects_of(inputs)?, |o| {
            let (normals, valid) =
                super::checked_normals(&o.cloud, p.max_invalid_normals, "describe.fpfh")?;
            let h = fpfh(&o.cloud.points, normals, &valid, p.radius_m);
            o.descriptors.insert("fpfh".into(), vec![pool_mean(&h)]);
            if p.per_point {
                o.descriptors
                    .insert("fpfh_points".into(), h.iter().map(|v| v.to_vec()).collect());
            }
            Ok(())
        })?;
        Ok(Outputs::new().with("objects", out))
    }
}

#[cfg(test)]
mod tests {
    use super::super::testutil::{ctx, single, sphere};
    use super::*;

    #[test]
    fn blocks_sum_to_100_and_isolated_points_stay_zero() {
        let mut c = sphere(800, 0.05, [0.0, 0.0, 0.5]);
        c.points.push([1.0, 1.0, 1.0]);
        if let Some(n) = c.normals.as_mut() {
            n.push([0.0, 0.0, 1.0]);
        }
        let valid: Vec<usize> = (0..c.len()).collect();
        let h = fpfh(&c.points, c.normals.as_ref().expect("n"), &valid, 0.02);
        assert_eq!(h.len(), 801);
        for v in &h[..800] {
            for b in 0..3 {
                let s: f32 = v[b * 11..(b + 1) * 11].iter().sum();
                assert!((s - 100.0).abs() < 1e-3, "{s}");
            }
        }
        assert!(h[800].iter().all(|v| *v == 0.0));
        let m = pool_mean(&h);
        assert!((m[..11].iter().sum::<f32>() - 100.0).abs() < 1e-3);
    }

    #[test]
    fn sphere_fpfh_is_uniform_and_translation_invariant() {
        let c = sphere(1000, 0.05, [0.0, 0.0, 0.5]);
        let n = c.normals.as_ref().expect("n");
        let valid: Vec<usize> = (0..c.len()).collect();
        let a = pool_mean(&fpfh(&c.points, n, &valid, 0.02));
        let moved: Vec<[f32; 3]> = c.points.iter().map(|p| [p[0] + 0.25, p[1], p[2]]).collect();
        let b = pool_mean(&fpfh(&moved, n, &valid, 0.02));
        let l1: f32 = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).sum();
        assert!(l1 < 1.0, "L1 {l1}");
    }

    #[test]
    fn node_stores_pooled_and_per_point() {
        let c = sphere(300, 0.05, [0.0, 0.0, 0.5]);
        let v = Value::from(single(c));
        let node = FpfhNode(FpfhParams {
            radius_m: 0.03,
            per_point: true,
            max_invalid_normals: 0.05,
        });
        let out = node
            .process(&ctx(0), &Inputs::new(vec![("objects", Some(&v))]))
            .expect("ok");
        let Some(Value::Objects(o)) = out.get("objects") else {
            panic!()
        };
        assert_eq!(o.items[0].descriptors["fpfh"][0].len(), 33);
        assert_eq!(o.items[0].descriptors["fpfh_points"].len(), 300);
    }
}
