//! `cluster.dbscan`: DBSCAN with Open3D's `cluster_dbscan` semantics (algorithms.md §10).
//!
//! Points are binned into cells of side `eps / √3` (any two points of a cell are
//! neighbours) and clusters are joined cell by cell ([`dbscan_cells`]'s grid DBSCAN);
//! clouds too sparse for such a grid expand clusters point by point. Neither stores a
//! neighbourhood, so memory stays proportional to the cloud, not to the total neighbour
//! count that Open3D precomputes (a 1 M-point scan at 8 mm / 40: 0.16 s).
//!
//! `eps_m: auto` picks the radius from the knee of the sorted k-distance curve (see
//! [`auto_eps`]) and notes the value chosen as `eps_m` in the frame metrics.

use flow_core::prelude::*;
use rayon::prelude::*;

use crate::geom::{self, Cells, SpatialIndex, squared_distance};

/// What happens to border points (non-core points within `eps_m` of a core point).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Border {
    /// Open3D: a border point joins the first cluster (lowest seed index) that reaches it.
    #[default]
    First,
    /// Border points are noise; clusters hold core points only.
    Exclude,
}

/// The word `auto`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum AutoWord {
    /// Chosen per frame from the data.
    Auto,
}

/// DBSCAN's radius: metres, or `auto`.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize, JsonSchema)]
#[serde(untagged)]
pub enum Eps {
    /// A fixed radius, metres.
    Metres(f64),
    /// From the knee of each frame's k-distance curve ([`auto_eps`]).
    Auto(AutoWord),
}

/// Parameters of `cluster.dbscan`.
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DbscanParams {
    /// Neighbourhood radius; neighbours are strictly closer than this (Open3D's `eps`).
    /// `auto`: per frame, the knee of the sorted distances to the (`min_points` − 1)-th
    /// neighbour, noted as `eps_m`.
    #[schemars(extend("unit" = "m", "exclusiveMinimum" = 0.0))]
    pub eps_m: Eps,
    /// A point is a core point when at least this many points, itself included, lie
    /// within `eps_m` (Open3D's `min_points`).
    #[schemars(range(min = 1))]
    pub min_points: usize,
    /// Border points: `first` (Open3D, default) or `exclude` (core points only).
    #[serde(default)]
    pub border: Border,
}

impl Params for DbscanParams {
    fn validate(&self) -> Vec<ParamIssue> {
        match self.eps_m {
            Eps::Metres(e) if !(e.is_finite() && e > 0.0) => vec![ParamIssue::new(
                "eps_m",
                "must be a positive number of metres or `auto`",
            )],
            _ => Vec::new(),
        }
    }
}

/// The `cluster.dbscan` plugin.
pub struct Dbscan;

impl Plugin for Dbscan {
    type Params = DbscanParams;
    fn name(&self) -> &'static str {
        "cluster.dbscan"
    }
    fn doc(&self) -> &'static str {
        "DBSCAN as Open3D's cluster_dbscan (min_points counts the point itself; clusters in \
         order of their lowest seed index; noise is no object); `eps_m: auto` takes the knee \
         of the sorted k-distance curve and notes it"
    }
    fn inputs(&self) -> Vec<PortSpec> {
        super::ports().0
    }
    fn outputs(&self) -> Vec<PortSpec> {
        super::ports().1
    }
    fn build(&self, p: DbscanParams, _: &BuildContext) -> Result<BuiltNode, String> {
        Ok(BuiltNode::Stateless(Box::new(DbscanNode(
            p,
            super::Warned::default(),
        ))))
    }
}

struct DbscanNode(DbscanParams, super::Warned);

impl Node for DbscanNode {
    fn process(&self, ctx: &FrameContext, inputs: &Inputs) -> NodeResult<Outputs> {
        let p = &self.0;
        let cloud = inputs.cloud("cloud")?;
        let pts = &cloud.points;
        // `auto` asks each sampled point for its `min_points` nearest.
        let tree = match p.eps_m {
            Eps::Metres(_) => SpatialIndex::new(pts),
            Eps::Auto(_) => SpatialIndex::for_knn(pts, p.min_points),
        };
        let (eps, auto) = match p.eps_m {
            Eps::Metres(e) => (Some(e), false),
            Eps::Auto(_) => (auto_eps(&tree, pts, p.min_points), true),
        };
        let Some(eps) = eps else {
            // `auto` on too few points: no point has min_points − 1 neighbours; all noise.
            return Ok(super::outputs(cloud, Vec::new()).note("eps_m", 0.0));
        };
        let spacing = super::check_scale(ctx.node_id, &tree, pts, "eps_m", eps, &self.1);
        let labels = match grid_cells(pts, tree.indices(), eps) {
            Some(cells) => dbscan_cells(&cells, pts.len(), eps, p.min_points, p.border),
            None => {
                let index = tree.with_radius_grid(pts, eps);
                dbscan_expand(&index, pts, eps, p.min_points, p.border)
            }
        };
        let mut out = super::outputs(cloud, group_labels(&labels));
        if let Some(s) = spacing {
            out = out.note("spacing_m", s);
        }
        if auto {
            out = out.note("eps_m", eps);
        }
        Ok(out)
    }
}

/// Points sampled for the k-distance curve of [`auto_eps`].
const AUTO_SAMPLES: usize = 20_000;

/// DBSCAN's radius for `min_points` from the data: the knee of the sorted k-distance
/// curve (Ester et al.'s heuristic), `k = min_points − 1` other points (at least 1), so
/// that a point at the knee is just a core point.
///
/// The curve is the ascending distance from each point of a deterministic sample (every
/// `⌈n / 20000⌉`-th finite point) to its k-th nearest other point. The top 0.5 % is
/// trimmed (isolated outliers would otherwise flatten the rest of the curve), both axes are
/// scaled to `[0, 1]`, and the knee is the sample farthest below the chord from the first
/// to the last value (the "kneedle" criterion). The radius returned is a hair (10⁻⁶
/// relative) above the knee's distance, since neighbours must be strictly closer (and at
/// least 1 nm).
/// `None` when no point has k others.
pub fn auto_eps(index: &SpatialIndex, points: &[[f32; 3]], min_points: usize) -> Option<f64> {
    let k = min_points.saturating_sub(1).max(1);
    let d = geom::k_distances(index, points, k, AUTO_SAMPLES);
    let knee = knee(&d)?;
    // All points identical: any tiny radius holds them together.
    Some((knee * (1.0 + 1e-6)).max(1e-9))
}

/// The knee of an ascending curve (see [`auto_eps`]); `None` when it is empty.
fn knee(d: &[f64]) -> Option<f64> {
    let m = d.len();
    if m == 0 {
        return None;
    }
    let keep = (m - m / 200).max(1);
    let d = &d[..keep];
    let (lo, hi) = (d[0], d[keep - 1]);
    if keep < 3 || hi <= lo {
        return Some(hi);
    }
    let mut best = (f64::NEG_INFINITY, hi);
    for (i, &v) in d.iter().enumerate() {
        let x = i as f64 / (keep - 1) as f64;
        let y = (v - lo) / (hi - lo);
        // Distance below the chord y = x, up to the constant 1/√2.
        if x - y > best.0 {
            best = (x - y, v);
        }
    }
    Some(best.1)
}

/// DBSCAN labels of `points`: `0..C` in order of each cluster's lowest core index, `-1`
/// for noise and for non-finite points. Identical to Open3D's `cluster_dbscan(eps,
/// min_points)` with `Border::First`.
pub fn dbscan(points: &[[f32; 3]], eps: f64, min_points: usize, border: Border) -> Vec<i32> {
    let valid: Vec<usize> = (0..points.len())
        .filter(|&i| flow_core::cloud::is_finite(&points[i]))
        .collect();
    match grid_cells(points, &valid, eps) {
        Some(cells) => dbscan_cells(&cells, points.len(), eps, min_points, border),
        None => dbscan_expand(
            &SpatialIndex::for_radius(points, eps),
            points,
            eps,
            min_points,
            border,
        ),
    }
}

/// [`dbscan`] over an index already built on the finite points of `points`.
pub fn dbscan_indexed(
    index: &SpatialIndex,
    points: &[[f32; 3]],
    eps: f64,
    min_points: usize,
    border: Border,
) -> Vec<i32> {
    match grid_cells(points, index.indices(), eps) {
        Some(cells) => dbscan_cells(&cells, points.len(), eps, min_points, border),
        None => dbscan_expand(index, points, eps, min_points, border),
    }
}

/// Cells of side `eps / √3` (a hair less), so any two points of one cell are strictly
/// closer than `eps`; `None` where the grid would be too sparse (then DBSCAN expands
/// point by point).
fn grid_cells(points: &[[f32; 3]], valid: &[usize], eps: f64) -> Option<Cells> {
    if !(eps.is_finite() && eps > 0.0) {
        return None;
    }
    Cells::new(points, valid, eps / 3f64.sqrt() * (1.0 - 1e-6))
}

/// Cells, on each axis, within which a point closer than `eps` can lie (side `eps / √3`).
const REACH: usize = 2;

/// DBSCAN on cells of side `eps / √3` (Gunawan's grid DBSCAN), with the labels of the
/// point-by-point expansion ([`dbscan_expand`]) and so of Open3D:
/// - a point is core when at least `min_points` points lie within `eps` (its own cell's
///   points all do, so dense cells count for free); in parallel;
/// - the core points of one cell are one cluster; two cells' clusters join when some core
///   pair between them is closer than `eps` (union–find over cells, each pair of
///   neighbouring cells tested at most once and only while they are apart);
/// - clusters are numbered in order of their lowest core index, as the expansion seeds
///   them;
/// - a border point takes the lowest-numbered cluster with a core point within `eps`: the
///   expansion grows clusters one after another, so that cluster reaches it first.
///
/// Each core point is visited a few times in place of a full neighbourhood query each.
fn dbscan_cells(cells: &Cells, n: usize, eps: f64, min_points: usize, border: Border) -> Vec<i32> {
    let eps2 = eps * eps;
    let ncells = cells.len();
    // Core flags in sorted order (cell after cell).
    let core: Vec<bool> = (0..ncells)
        .into_par_iter()
        .flat_map_iter(|c| {
            let (pts, _) = cells.cell(c);
            let own = pts.len();
            let at = cells.coords(c);
            pts.iter().map(move |p| {
                let mut count = own;
                if count >= min_points {
                    return true;
                }
                cells.for_each_cell_near(at, REACH, |k| {
                    if k == c || count >= min_points {
                        return;
                    }
                    for q in cells.cell(k).0 {
                        if squared_distance(p, q) < eps2 {
                            count += 1;
                        }
                    }
                });
                count >= min_points
            })
        })
        .collect();
    // The core points of each cell, in their own sorted arrays.
    let mut core_start = Vec::with_capacity(ncells + 1);
    let mut core_pts: Vec<[f64; 3]> = Vec::new();
    core_start.push(0u32);
    for c in 0..ncells {
        let (pts, _) = cells.cell(c);
        let r = cells.range(c);
        core_pts.extend(
            pts.iter()
                .zip(&core[r])
                .filter(|(_, k)| **k)
                .map(|(p, _)| *p),
        );
        core_start.push(core_pts.len() as u32);
    }
    let core_of = |c: usize| &core_pts[core_start[c] as usize..core_start[c + 1] as usize];
    let close = |a: &[[f64; 3]], b: &[[f64; 3]]| {
        a.iter()
            .any(|p| b.iter().any(|q| squared_distance(p, q) < eps2))
    };
    // Union–find over the cells holding core points.
    let mut parent: Vec<u32> = (0..ncells as u32).collect();
    fn find(parent: &mut [u32], mut x: u32) -> u32 {
        while parent[x as usize] != x {
            let up = parent[parent[x as usize] as usize];
            parent[x as usize] = up;
            x = up;
        }
        x
    }
    for c in 0..ncells {
        let mine = core_of(c);
        if mine.is_empty() {
            continue;
        }
        cells.for_each_cell_near(cells.coords(c), REACH, |k| {
            if k <= c || core_of(k).is_empty() {
                return;
            }
            let (a, b) = (find(&mut parent, c as u32), find(&mut parent, k as u32));
            if a != b && close(mine, core_of(k)) {
                parent[a.max(b) as usize] = a.min(b);
            }
        });
    }
    // Clusters numbered by their lowest core index; each cell's cluster.
    let ids = cells.sorted_ids();
    let mut root_of = vec![u32::MAX; n];
    for c in 0..ncells {
        if !core_of(c).is_empty() {
            let r = find(&mut parent, c as u32);
            for s in cells.range(c) {
                if core[s] {
                    root_of[ids[s]] = r;
                }
            }
        }
    }
    let mut number = vec![-1i32; ncells];
    let mut labels = vec![-1i32; n];
    let mut next = 0;
    for (i, &r) in root_of.iter().enumerate() {
        if r != u32::MAX {
            if number[r as usize] < 0 {
                number[r as usize] = next;
                next += 1;
            }
            labels[i] = number[r as usize];
        }
    }
    if border == Border::Exclude {
        return labels;
    }
    let cell_label: Vec<i32> = (0..ncells)
        .map(|c| {
            if core_of(c).is_empty() {
                -1
            } else {
                number[find(&mut parent, c as u32) as usize]
            }
        })
        .collect();
    // Border points: the lowest cluster with a core point within eps, in parallel.
    let found: Vec<(usize, i32)> = (0..ncells)
        .into_par_iter()
        .flat_map_iter(|c| {
            let (pts, cids) = cells.cell(c);
            let r = cells.range(c);
            let at = cells.coords(c);
            let core = &core[r];
            let cell_label = &cell_label;
            pts.iter()
                .zip(cids)
                .zip(core)
                .filter(|(_, k)| !**k)
                .filter_map(move |((p, &id), _)| {
                    let mut best = i32::MAX;
                    cells.for_each_cell_near(at, REACH, |k| {
                        let l = cell_label[k];
                        if l >= 0 && l < best && close(std::slice::from_ref(p), core_of(k)) {
                            best = l;
                        }
                    });
                    (best != i32::MAX).then_some((id, best))
                })
        })
        .collect();
    for (id, l) in found {
        labels[id] = l;
    }
    labels
}

/// DBSCAN by expanding each cluster point by point from its seed (the textbook algorithm,
/// as Open3D runs it), for clouds too sparse for [`dbscan_cells`]' grid.
fn dbscan_expand(
    index: &SpatialIndex,
    points: &[[f32; 3]],
    eps: f64,
    min_points: usize,
    border: Border,
) -> Vec<i32> {
    let valid = index.indices();
    let mut core = vec![false; points.len()];
    let flags: Vec<bool> = valid
        .par_iter()
        .map(|&i| index.has_within(&points[i], eps, min_points))
        .collect();
    for (&i, f) in valid.iter().zip(flags) {
        core[i] = f;
    }
    let mut labels = vec![-1i32; points.len()];
    let mut assigned = vec![false; points.len()];
    let mut stack = Vec::new();
    let mut nb = Vec::new();
    let mut cluster = 0i32;
    for &seed in valid {
        if assigned[seed] || !core[seed] {
            continue;
        }
        assigned[seed] = true;
        labels[seed] = cluster;
        stack.push(seed);
        while let Some(p) = stack.pop() {
            index.within(&points[p], eps, &mut nb);
            for &q in &nb {
                if assigned[q] {
                    continue;
                }
                if core[q] {
                    assigned[q] = true;
                    labels[q] = cluster;
                    stack.push(q);
                } else if border == Border::First {
                    assigned[q] = true;
                    labels[q] = cluster;
                }
            }
        }
        cluster += 1;
    }
    labels
}

/// Point indices per label `0..C` (ascending); negative labels are left out.
pub(crate) fn group_labels(labels: &[i32]) -> Vec<Vec<usize>> {
    let count = labels.iter().copied().max().map_or(0, |m| (m + 1).max(0)) as usize;
    let mut clusters = vec![Vec::new(); count];
    for (i, &l) in labels.iter().enumerate() {
        if l >= 0 {
            clusters[l as usize].push(i);
        }
    }
    clusters
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(c: [f32; 3], n: usize, step: f32) -> Vec<[f32; 3]> {
        (0..n)
            .map(|i| {
                [
                    c[0] + (i % 5) as f32 * step,
                    c[1] + (i / 5) as f32 * step,
                    c[2],
                ]
            })
            .collect()
    }

    #[test]
    fn min_points_counts_the_point_itself() {
        // Three collinear points 1 cm apart, eps 1.5 cm: the middle one has 3 neighbours
        // (itself included), the ends 2.
        let pts = [[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.02, 0.0, 0.0]];
        assert_eq!(dbscan(&pts, 0.015, 3, Border::First), vec![0, 0, 0]);
        assert_eq!(dbscan(&pts, 0.015, 3, Border::Exclude), vec![-1, 0, -1]);
        assert_eq!(dbscan(&pts, 0.015, 4, Border::First), vec![-1, -1, -1]);
    }

    #[test]
    fn labels_follow_lowest_seed_and_border_goes_to_first_cluster() {
        // Blob B listed first in the cloud gets label 0.
        let mut pts = blob([1.0, 0.0, 0.0], 20, 0.01);
        pts.push([f32::NAN; 3]);
        pts.extend(blob([0.0, 0.0, 0.0], 20, 0.01));
        let l = dbscan(&pts, 0.015, 4, Border::First);
        assert!(l[..20].iter().all(|&v| v == 0));
        assert_eq!(l[20], -1);
        assert!(l[21..].iter().all(|&v| v == 1));
        // A chain: interior points are core, the ends are border points.
        let pts: Vec<[f32; 3]> = (0..5).map(|i| [i as f32 * 0.01, 0.0, 0.0]).collect();
        assert_eq!(dbscan(&pts, 0.0105, 3, Border::First), vec![0; 5]);
        // A border point between two cores joins the cluster discovered first.
        let pts = [
            [0.0, 0.0, 0.0],
            [0.01, 0.01, 0.0],
            [0.01, 0.0, 0.0], // core A: sees 0, 1, 3 and itself
            [0.02, 0.0, 0.0], // border: sees 2, 4 and itself (3 < 4)
            [0.03, 0.0, 0.0], // core B: sees 3, 5, 6 and itself
            [0.04, 0.0, 0.0],
            [0.03, 0.01, 0.0],
        ];
        let l = dbscan(&pts, 0.0105, 4, Border::First);
        assert_eq!(l, vec![0, 0, 0, 0, 1, 1, 1]);
        let l = dbscan(&pts, 0.0105, 4, Border::Exclude);
        assert_eq!(l, vec![-1, -1, 0, -1, 1, -1, -1]);
    }

    #[test]
    fn the_grid_gives_the_labels_of_the_expansion() {
        // Random blobs, sheets, lines and noise; several eps and min_points.
        let mut state = 99u64;
        let mut next = || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        for case in 0..40 {
            let mut pts = Vec::new();
            for _ in 0..(1 + case % 6) {
                let c = [next() * 0.1, next() * 0.1, next() * 0.03];
                let (r, n) = (0.002 + next() * 0.02, 20 + (next() * 400.0) as usize);
                for _ in 0..n {
                    pts.push([
                        c[0] + (next() - 0.5) * r,
                        c[1] + (next() - 0.5) * r,
                        c[2] + (next() - 0.5) * r * (case % 3) as f32,
                    ]);
                }
            }
            for _ in 0..(case * 5) {
                pts.push([next() * 0.1, next() * 0.1, next() * 0.03]);
            }
            // A line of points eps apart (at 8 mm): distances a rounding away from eps.
            pts.extend((0..12).map(|i| [i as f32 * 0.008, 0.05, 0.0]));
            pts.push([f32::NAN; 3]);
            let valid: Vec<usize> = (0..pts.len())
                .filter(|&i| flow_core::cloud::is_finite(&pts[i]))
                .collect();
            for eps in [0.006, 0.008, 0.013] {
                let cells = grid_cells(&pts, &valid, eps).unwrap();
                let index = SpatialIndex::for_radius(&pts, eps);
                for min_points in [1, 3, 8, 25] {
                    for border in [Border::First, Border::Exclude] {
                        let want = dbscan_expand(&index, &pts, eps, min_points, border);
                        let got = dbscan_cells(&cells, pts.len(), eps, min_points, border);
                        assert_eq!(got, want, "case {case} eps {eps} min {min_points}");
                    }
                }
            }
        }
    }

    #[test]
    fn degenerate_inputs_do_not_panic() {
        assert!(dbscan(&[], 0.01, 3, Border::First).is_empty());
        assert_eq!(
            dbscan(&[[f32::NAN; 3]; 3], 0.01, 1, Border::First),
            vec![-1; 3]
        );
        assert_eq!(dbscan(&[[0.0; 3]], 0.01, 1, Border::First), vec![0]);
        assert_eq!(dbscan(&[[0.0; 3]], 0.01, 2, Border::First), vec![-1]);
        assert_eq!(
            dbscan(&[[0.5; 3]; 50], 0.01, 40, Border::First),
            vec![0; 50]
        );
        assert!(group_labels(&[-1, -1]).is_empty());
        assert_eq!(group_labels(&[1, -1, 0, 1]), vec![vec![2], vec![0, 3]]);
    }

    /// A 3-D lattice block of `n³` points at `step`, from `c`.
    fn block(c: [f32; 3], n: usize, step: f32) -> Vec<[f32; 3]> {
        let mut v = Vec::new();
        for i in 0..n {
            for j in 0..n {
                for k in 0..n {
                    v.push([
                        c[0] + i as f32 * step,
                        c[1] + j as f32 * step,
                        c[2] + k as f32 * step,
                    ]);
                }
            }
        }
        v
    }

    #[test]
    fn auto_eps_takes_the_knee_between_cluster_spacing_and_noise() {
        // Three 1 cm lattice blocks and 60 scattered noise points ~0.3 m apart.
        let mut pts = block([0.0; 3], 8, 0.01);
        pts.extend(block([1.0, 0.0, 0.0], 8, 0.01));
        pts.extend(block([0.0, 1.0, 0.0], 6, 0.01));
        for i in 0..60 {
            let t = i as f32;
            pts.push([
                2.0 + (t * 0.37).sin() * 0.8,
                2.0 + (t * 0.91).cos() * 0.8,
                t * 0.05,
            ]);
        }
        let index = SpatialIndex::new(&pts);
        let eps = auto_eps(&index, &pts, 5).unwrap();
        // The 4th neighbour inside a block is at 1 cm (edges) or √2 cm; noise is far.
        assert!((0.01..0.05).contains(&eps), "{eps}");
        let labels = dbscan(&pts, eps, 5, Border::First);
        let groups = group_labels(&labels);
        assert_eq!(groups.len(), 3);
        assert_eq!(
            groups.iter().map(Vec::len).collect::<Vec<_>>(),
            vec![512, 512, 216]
        );
        assert!(labels[1240..].iter().all(|&l| l == -1));
        // Degenerate clouds: no eps without k neighbours; identical points cluster.
        assert_eq!(auto_eps(&SpatialIndex::new(&[]), &[], 5), None);
        let one = [[0.0f32; 3]];
        assert_eq!(auto_eps(&SpatialIndex::new(&one), &one, 5), None);
        let same = [[1.0f32; 3]; 30];
        let e = auto_eps(&SpatialIndex::new(&same), &same, 5).unwrap();
        assert!(e > 0.0);
        assert_eq!(dbscan(&same, e, 5, Border::First), vec![0; 30]);
    }

    #[test]
    fn the_node_accepts_auto_and_notes_the_radius() {
        use flow_core::testkit::TestNode;
        let mut pts = block([0.0; 3], 6, 0.01);
        pts.extend(block([1.0, 0.0, 0.0], 6, 0.01));
        let v = Value::from(PointCloud::from_points(pts));
        let mut node = TestNode::build(
            &Dbscan,
            "objects",
            serde_json::json!({"eps_m": "auto", "min_points": 4}),
        )
        .unwrap();
        let out = node.run(&[("cloud", &v)]).unwrap();
        let eps = out.notes()["eps_m"].as_f64().unwrap();
        assert!((0.01..0.02).contains(&eps), "{eps}");
        assert_eq!(out.notes()["clusters"], serde_json::json!(2.0));
        assert!((out.notes()["spacing_m"].as_f64().unwrap() - 0.01).abs() < 1e-6);
        // A fixed radius still parses; a bad word or a negative radius does not.
        assert!(
            TestNode::build(
                &Dbscan,
                "o",
                serde_json::json!({"eps_m": 0.02, "min_points": 4})
            )
            .is_ok()
        );
        assert!(
            TestNode::build(
                &Dbscan,
                "o",
                serde_json::json!({"eps_m": "big", "min_points": 4})
            )
            .is_err()
        );
        assert!(
            TestNode::build(
                &Dbscan,
                "o",
                serde_json::json!({"eps_m": -1.0, "min_points": 4})
            )
            .is_err()
        );
        // A radius below the spacing warns (once) and shatters, but does not fail.
        let mut fine = TestNode::build(
            &Dbscan,
            "o",
            serde_json::json!({"eps_m": 0.005, "min_points": 2}),
        )
        .unwrap();
        let out = fine.run(&[("cloud", &v)]).unwrap();
        assert_eq!(out.notes()["clusters"], serde_json::json!(0.0));
        // Empty input: no clusters, no panic.
        let e = Value::from(PointCloud::default());
        let out = node.run(&[("cloud", &e)]).unwrap();
        assert_eq!(out.notes()["clusters"], serde_json::json!(0.0));
    }
}
