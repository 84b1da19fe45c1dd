//! Matching a frame's segmented objects to its true objects, shared by the evaluators.
//!
//! With per-point truth an object is a candidate for the true instance holding the
//! majority of its points, when that share is at least `min_fraction`; each true object
//! then goes to the candidate with the most of its points (ties: the lower object
//! index), and the other candidates are *duplicates*. Without per-point truth but with
//! true boxes, an object is a candidate for the true boxes containing its centroid, the
//! nearest centre first; each true object goes to the nearest candidate.

use std::collections::HashMap;

use flow_core::prelude::*;

use crate::groundtruth::PointTruth;

/// One true object counted in a frame.
#[derive(Clone, Debug)]
pub(crate) struct TrueObject {
    /// Its class index into the graph's classes; `None` when its label is not one.
    pub class: Option<usize>,
    /// Its box, when the truth has one.
    pub obb: Option<Obb>,
}

/// How a frame's objects met its true objects.
#[derive(Clone, Debug)]
pub(crate) struct Matching {
    /// The true objects counted in the frame.
    pub truth: Vec<TrueObject>,
    /// Per object: the index into `truth` of the true object it recovers.
    pub matched: Vec<Option<usize>>,
    /// Per object: a clear match of a true object that another object won.
    pub duplicate: Vec<bool>,
}

impl Matching {
    /// Per true object: whether some object recovered it.
    pub fn found(&self) -> Vec<bool> {
        let mut found = vec![false; self.truth.len()];
        for t in self.matched.iter().flatten() {
            found[*t] = true;
        }
        found
    }
}

/// Per object of `objects`: the true instance (`-1` background) of each of its points.
/// Points are looked up through the object's indices into the shared cloud when they are
/// consistent with it, else through the object's own points.
pub(crate) fn object_instances(
    pt: &PointTruth,
    objects: &Objects,
    cloud_ids: &[i32],
) -> Vec<Vec<i32>> {
    objects
        .items
        .iter()
        .map(|o| {
            let by_index = !o.indices.is_empty()
                && (o.cloud.is_empty() || o.cloud.len() == o.indices.len())
                && o.indices.iter().all(|&i| i < cloud_ids.len());
            if by_index {
                o.indices.iter().map(|&i| cloud_ids[i]).collect()
            } else {
                pt.instances(&o.cloud.points)
            }
        })
        .collect()
}

/// The most frequent value of `ids` (ties: the lower value), its count and share.
pub(crate) fn majority(ids: &[i32]) -> Option<(i32, usize, f64)> {
    let mut counts: HashMap<i32, usize> = HashMap::new();
    for &i in ids {
        *counts.entry(i).or_default() += 1;
    }
    counts
        .into_iter()
        .max_by(|a, b| a.1.cmp(&b.1).then(b.0.cmp(&a.0)))
        .map(|(id, n)| (id, n, n as f64 / ids.len() as f64))
}

/// Points per true instance among the finite points of the source cloud.
pub(crate) fn instance_sizes(instance: &[i32], source: Option<&PointCloud>) -> HashMap<i32, usize> {
    let mut sizes: HashMap<i32, usize> = HashMap::new();
    for (i, &id) in instance.iter().enumerate() {
        let finite = source
            .and_then(|s| s.points.get(i))
            .is_none_or(flow_core::cloud::is_finite);
        if id >= 0 && finite {
            *sizes.entry(id).or_default() += 1;
        }
    }
    sizes
}

fn class_of(label: &str, classes: &[String]) -> Option<usize> {
    classes.iter().position(|c| c == label)
}

/// Matches the frame's objects to its true objects; `None` when the frame has no truth
/// to match by (no truth, or neither per-point truth nor true boxes).
///
/// True objects with per-point truth count when at least `min_truth_points` of the
/// source cloud's points are theirs (an object nothing of which was seen cannot be found).
pub(crate) fn match_objects(
    ctx: &FrameContext,
    objects: &Objects,
    min_fraction: f64,
    min_truth_points: usize,
) -> Option<Matching> {
    let truth = ctx.truth?;
    if let Some(pt) = PointTruth::from_ctx(ctx) {
        let sizes = instance_sizes(
            truth.instance.as_deref().unwrap_or(&[]),
            ctx.source.map(|s| s.as_ref()),
        );
        let counted: Vec<&TruthObject> = truth
            .objects
            .iter()
            .filter(|o| {
                i32::try_from(o.id)
                    .ok()
                    .and_then(|id| sizes.get(&id))
                    .is_some_and(|&n| n >= min_truth_points.max(1))
            })
            .collect();
        let slot: HashMap<i64, usize> =
            counted.iter().enumerate().map(|(k, o)| (o.id, k)).collect();
        let cloud_ids = pt.instances(&objects.cloud.points);
        let per_object = object_instances(&pt, objects, &cloud_ids);
        // (truth slot, points of it) per object.
        let candidates: Vec<Option<(usize, usize)>> = per_object
            .iter()
            .map(|ids| {
                let (id, n, share) = majority(ids)?;
                let t = *slot.get(&i64::from(id))?;
                (id >= 0 && share >= min_fraction).then_some((t, n))
            })
            .collect();
        let winner = resolve(counted.len(), &candidates, |n| n as f64);
        return Some(finish_matching(
            counted
                .iter()
                .map(|o| TrueObject {
                    class: class_of(&o.label, ctx.classes),
                    obb: o.obb,
                })
                .collect(),
            &candidates,
            &winner,
        ));
    }
    let boxed: Vec<&TruthObject> = truth.objects.iter().filter(|o| o.obb.is_some()).collect();
    // Every true object needs a box to be matched by; per-point truth that does not fit
    // the source cloud, with nothing else, is no truth either.
    if boxed.len() < truth.objects.len() || (truth.instance.is_some() && boxed.is_empty()) {
        return None;
    }
    // (truth slot, distance) per object: the nearest true box holding the centroid.
    let candidates: Vec<Option<(usize, f64)>> = objects
        .items
        .iter()
        .map(|o| {
            boxed
                .iter()
                .enumerate()
                .filter_map(|(k, t)| {
                    let b = t.obb.as_ref()?;
                    contains(b, o.centroid).then(|| (k, dist(b.center, o.centroid)))
                })
                .min_by(|a, b| a.1.total_cmp(&b.1))
        })
        .collect();
    let winner = resolve(boxed.len(), &candidates, |d| -d);
    Some(finish_matching(
        boxed
            .iter()
            .map(|o| TrueObject {
                class: class_of(&o.label, ctx.classes),
                obb: o.obb,
            })
            .collect(),
        &candidates,
        &winner,
    ))
}

/// Per true slot: the candidate object with the highest merit (ties: lower index).
fn resolve<T: Copy>(
    slots: usize,
    candidates: &[Option<(usize, T)>],
    merit: impl Fn(T) -> f64,
) -> Vec<Option<usize>> {
    let mut best: Vec<Option<(usize, f64)>> = vec![None; slots];
    for (k, c) in candidates.iter().enumerate() {
        if let Some((t, v)) = *c {
            let m = merit(v);
            if best[t].is_none_or(|(_, b)| m > b) {
                best[t] = Some((k, m));
            }
        }
    }
    best.into_iter().map(|b| b.map(|(k, _)| k)).collect()
}

fn finish_matching<T>(
    truth: Vec<TrueObject>,
    candidates: &[Option<(usize, T)>],
    winner: &[Option<usize>],
) -> Matching {
    let mut matched = vec![None; candidates.len()];
    let mut duplicate = vec![false; candidates.len()];
    for (k, c) in candidates.iter().enumerate() {
        if let Some((t, _)) = c {
            if winner[*t] == Some(k) {
                matched[k] = Some(*t);
            } else {
                duplicate[k] = true;
            }
        }
    }
    Matching {
        truth,
        matched,
        duplicate,
    }
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
}

/// Whether `p` lies in the box (its rotation taken as orthonormal).
pub(crate) fn contains(b: &Obb, p: [f64; 3]) -> bool {
    let r: Vec<f64> = (0..3).map(|k| p[k] - b.center[k]).collect();
    (0..3).all(|j| {
        let along: f64 = (0..3).map(|k| r[k] * b.rotation[k][j]).sum();
        along.abs() <= b.extent[j].abs() / 2.0 * (1.0 + 1e-9)
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use std::sync::Arc;

    /// A frame of three true objects on a line (ids 0, 1, 2; classes tee, elbow, tee),
    /// ten points each at x = id + k/100, plus five background points at x = 10.
    pub fn frame() -> (Truth, Arc<PointCloud>) {
        let mut points = Vec::new();
        let mut instance = Vec::new();
        for id in 0..3 {
            for k in 0..10 {
                points.push([id as f32 + k as f32 / 100.0, 0.0, 1.0]);
                instance.push(id);
            }
        }
        for k in 0..5 {
            points.push([10.0 + k as f32 / 100.0, 0.0, 1.0]);
            instance.push(-1);
        }
        let labels = ["tee", "elbow", "tee"];
        let objects = (0..3)
            .map(|id| TruthObject {
                id,
                label: labels[id as usize].to_string(),
                obb: Some(Obb {
                    center: [id as f64 + 0.045, 0.0, 1.0],
                    extent: [0.09, 0.02, 0.02],
                    rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                }),
                track: None,
            })
            .collect();
        (
            Truth {
                instance: Some(instance),
                class: None,
                objects,
            },
            Arc::new(PointCloud::from_points(points)),
        )
    }

    /// Objects over `cloud` made of the given index lists.
    pub fn objects_of(cloud: &Arc<PointCloud>, groups: &[Vec<usize>]) -> Objects {
        Objects {
            cloud: Arc::clone(cloud),
            items: groups
                .iter()
                .map(|g| Object::from_indices(cloud, g.clone()))
                .collect(),
        }
    }

    #[test]
    fn majority_breaks_ties_to_the_lower_id() {
        assert_eq!(majority(&[2, 2, 1, 1, 3]), Some((1, 2, 0.4)));
        assert_eq!(majority(&[]), None);
    }

    #[test]
    fn box_containment() {
        let (truth, _) = frame();
        let b = truth.objects[1].obb.unwrap();
        assert!(contains(&b, [1.0, 0.0, 1.0]));
        assert!(!contains(&b, [1.1, 0.0, 1.0]));
    }
}
