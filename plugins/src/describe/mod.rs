//! Describe: per-object normals, descriptors (VFH, CVFH, OUR-CVFH, FPFH, ESF), oriented boxes and
//! geometric features. Every node takes `objects` and returns them with its result
//! stored on each object (PCL semantics and quirks per `algorithms.md` §0–§4).
//!
//! Descriptor nodes that need normals refuse (a frame error, never NaN output) when an
//! object has no normals or more than `max_invalid_normals` of them are invalid.

mod cvfh;
mod esf;
mod fpfh;
mod geometric;
mod normals;
mod obb;
mod pfh;
mod projection;
mod vfh;
mod whole;

pub use cvfh::{
    Cvfh, CvfhConfig, CvfhParams, CvfhResult, OurCvfh, OurCvfhOptions, OurCvfhParams,
    OurCvfhResult, SmoothRegion, cvfh, our_cvfh, smooth_regions,
};
pub use esf::{ESF_LEN, Esf, EsfParams, esf};
pub use fpfh::{FPFH_LEN, Fpfh, FpfhParams, fpfh, pool_mean};
pub use geometric::{Geometric, GeometricParams, geometric_features};
pub use normals::{Neighbourhood, Normals, NormalsParams, NormalsResult, Orient, estimate_normals};
pub use obb::{ObbMethod, ObbParams, OrientedBox, minimal_obb, pca_obb};
pub use pfh::pair_features;
pub use projection::{Projection, ProjectionParams, projection_descriptor};
pub use vfh::{VFH_LEN, Vfh, VfhOptions, VfhParams, vfh, vfh_given};
pub use whole::Whole;

use std::sync::Arc;

use flow_core::prelude::*;
use rayon::prelude::*;

/// Registers the describe family.
pub fn register(r: &mut Registry) {
    r.add(Normals);
    r.add(Vfh);
    r.add(Cvfh);
    r.add(OurCvfh);
    r.add(Fpfh);
    r.add(Esf);
    r.add(OrientedBox);
    r.add(Geometric);
    r.add(Projection);
    r.add(Whole);
}

/// The single `objects` input every describe node has.
fn objects_in(doc: &'static str) -> Vec<PortSpec> {
    vec![PortSpec::new("objects", PortType::Objects, doc)]
}

/// The single `objects` output every describe node has.
fn objects_out(doc: &'static str) -> Vec<PortSpec> {
    vec![PortSpec::new("objects", PortType::Objects, doc)]
}

/// A copy of `objects` with `f` applied to every object (in parallel); the first
/// failure, prefixed with the object's id and size, fails the frame.
fn map_objects<F>(objects: &Objects, f: F) -> NodeResult<Objects>
where
    F: Fn(&mut Object) -> Result<(), String> + Sync,
{
    let mut out = objects.clone();
    out.items
        .par_iter_mut()
        .enumerate()
        .try_for_each(|(id, o)| {
            f(o).map_err(|e| NodeError::new(format!("object {id} ({} points): {e}", o.cloud.len())))
        })?;
    Ok(out)
}

/// Default of `max_invalid_normals`: refuse when more than 5 % of an object's normals are
/// invalid.
fn default_max_invalid() -> f64 {
    0.05
}

/// Positions and normals of an object, and the indices of the points whose position and
/// normal are both finite. Errors when the cloud has no normals, when none is valid, or
/// when the invalid fraction exceeds `max_invalid` (user-needs item 5: refuse, do not emit
/// NaN).
fn checked_normals<'a>(
    cloud: &'a PointCloud,
    max_invalid: f64,
    plugin: &str,
) -> Result<(&'a [[f32; 3]], Vec<usize>), String> {
    let Some(normals) = cloud.normals.as_deref() else {
        return Err(format!(
            "{plugin} needs normals, but the object has none: put describe.normals before it"
        ));
    };
    if normals.len() != cloud.points.len() {
        return Err(format!(
            "{} normals for {} points",
            normals.len(),
            cloud.points.len()
        ));
    }
    let valid: Vec<usize> = (0..cloud.points.len())
        .filter(|&i| {
            flow_core::cloud::is_finite(&cloud.points[i])
                && flow_core::cloud::is_finite(&normals[i])
        })
        .collect();
    let n = cloud.points.len();
    let invalid = n - valid.len();
    if valid.is_empty() || invalid as f64 > max_invalid * n as f64 {
        return Err(format!(
            "{plugin}: {invalid} of {n} points have an invalid normal or position ({:.1} % > \
             max_invalid_normals {:.1} %); use a larger neighbourhood in describe.normals",
            100.0 * invalid as f64 / n.max(1) as f64,
            100.0 * max_invalid
        ));
    }
    Ok((normals, valid))
}

/// The objects of `inputs`, shared.
fn objects_of<'a>(inputs: &Inputs<'a>) -> NodeResult<&'a Arc<Objects>> {
    inputs.objects("objects")
}

#[cfg(test)]
pub(crate) mod testutil {
    //! Synthetic objects for the describe family's unit tests.

    use std::sync::Arc;

    use flow_core::prelude::*;

    /// Points on the surface of an axis-aligned box of full sides `ext` centred at `c`,
    /// on a regular grid of about `n` points (deterministic).
    pub fn box_surface(ext: [f64; 3], c: [f64; 3], step: f64) -> Vec<[f32; 3]> {
        let mut pts = Vec::new();
        let h = ext.map(|e| e / 2.0);
        let cnt = ext.map(|e| ((e / step).round() as usize).max(1));
        for face in 0..3 {
            let (a, b) = ((face + 1) % 3, (face + 2) % 3);
            for sign in [-1.0, 1.0] {
                for i in 0..=cnt[a] {
                    for j in 0..=cnt[b] {
                        let mut p = [0.0; 3];
                        p[face] = sign * h[face];
                        p[a] = -h[a] + ext[a] * i as f64 / cnt[a] as f64;
                        p[b] = -h[b] + ext[b] * j as f64 / cnt[b] as f64;
                        pts.push([
                            (p[0] + c[0]) as f32,
                            (p[1] + c[1]) as f32,
                            (p[2] + c[2]) as f32,
                        ]);
                    }
                }
            }
        }
        pts
    }

    /// Points on a sphere (Fibonacci lattice) of radius `r` centred at `c`, with outward
    /// normals.
    pub fn sphere(n: usize, r: f64, c: [f64; 3]) -> PointCloud {
        let mut pts = Vec::with_capacity(n);
        let mut nrm = Vec::with_capacity(n);
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        for i in 0..n {
            let y = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let rr = (1.0 - y * y).sqrt();
            let t = golden * i as f64;
            let d = [rr * t.cos(), y, rr * t.sin()];
            pts.push([
                (c[0] + r * d[0]) as f32,
                (c[1] + r * d[1]) as f32,
                (c[2] + r * d[2]) as f32,
            ]);
            nrm.push([d[0] as f32, d[1] as f32, d[2] as f32]);
        }
        let mut cloud = PointCloud::from_points(pts);
        cloud.normals = Some(nrm);
        cloud
    }

    /// One-object `Objects` holding `cloud`.
    pub fn single(cloud: PointCloud) -> Objects {
        let cloud = Arc::new(cloud);
        let idx: Vec<usize> = (0..cloud.len()).collect();
        Objects {
            cloud: Arc::clone(&cloud),
            items: vec![Object::from_indices(&cloud, idx)],
        }
    }

    /// A frame context for tests.
    pub fn ctx(seed: u64) -> FrameContext<'static> {
        FrameContext {
            node_id: "test",
            index: 0,
            name: "frame",
            sequence: "",
            path: None,
            seed,
            truth: None,
            source: None,
            classes: &[],
            out_dir: None,
            timings_ms: &[],
        }
    }

    /// Rotates `p` by the row-major matrix `r`.
    pub fn rotate(r: &[[f64; 3]; 3], p: [f32; 3]) -> [f32; 3] {
        let p = p.map(f64::from);
        let mut o = [0f32; 3];
        for (k, ok) in o.iter_mut().enumerate() {
            *ok = (r[k][0] * p[0] + r[k][1] * p[1] + r[k][2] * p[2]) as f32;
        }
        o
    }

    /// The rotation by `angle` about the unit axis `a` (Rodrigues), row-major.
    pub fn axis_angle(a: [f64; 3], angle: f64) -> [[f64; 3]; 3] {
        let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
        let [x, y, z] = a.map(|v| v / n);
        let (s, c) = angle.sin_cos();
        let t = 1.0 - c;
        [
            [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
            [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
            [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn registers_every_describe_plugin_with_documented_parameters() {
        let mut r = Registry::new();
        register(&mut r);
        let names: Vec<&str> = r.names().collect();
        for n in [
            "describe.normals",
            "describe.vfh",
            "describe.cvfh",
            "describe.our_cvfh",
            "describe.fpfh",
            "describe.esf",
            "describe.obb",
            "describe.geometric",
            "describe.projection",
            "cluster.whole",
        ] {
            assert!(names.contains(&n), "{n} missing");
        }
        let fpfh = r.info("describe.fpfh").expect("fpfh");
        let radius = fpfh
            .params
            .iter()
            .find(|f| f.name == "radius_m")
            .expect("radius_m");
        assert!(radius.required);
        let normals = r.info("describe.normals").expect("normals");
        let k = normals.params.iter().find(|f| f.name == "k").expect("k");
        assert_eq!(k.min, Some(3.0));
        let esf = r.info("describe.esf").expect("esf");
        let s = esf
            .params
            .iter()
            .find(|f| f.name == "samples")
            .expect("samples");
        assert_eq!(s.default, Some(serde_json::json!(20_000)));
    }
}
