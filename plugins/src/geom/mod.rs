//! Shared geometry for every plugin family: the one spatial index (a k-d tree) and
//! covariance / PCA helpers. Families use this module and never keep a private copy.

use std::num::NonZero;

use kiddo::SquaredEuclidean;
use kiddo::immutable::float::kdtree::ImmutableKdTree;
use nalgebra::{Matrix3, SymmetricEigen, Vector3};

mod cells;
mod eigen33;
mod rigid;
pub use cells::Cells;
pub use eigen33::smallest_eigen;
pub use rigid::fit_rigid;

/// Points per k-d tree leaf.
const BUCKET: usize = 32;

/// A k-d tree over the finite points of a cloud, answering radius and k-nearest queries
/// with indices into the original cloud.
///
/// Wraps kiddo's `ImmutableKdTree` (the mutable tree panics when more than 32 points share a
/// coordinate). Non-finite points are left out. Coordinates are stored as `f64`, so distances
/// are compared as Open3D compares them (positions read as `f32`, measured in `f64`).
pub struct SpatialIndex {
    tree: Option<ImmutableKdTree<f64, u64, 3, BUCKET>>,
    indices: Vec<usize>,
    grid: Option<Grid>,
    /// Cells sized for k-nearest queries ([`SpatialIndex::for_knn`]).
    knn: Option<Cells>,
}

/// A dense uniform grid that answers radius queries up to its cell size by scanning the
/// 3 × 3 × 3 surrounding cells (faster than the tree for a fixed radius).
struct Grid {
    /// Largest radius served.
    radius: f64,
    cells: Cells,
}

impl Grid {
    /// A grid for radii up to `radius`; `None` when the grid would be too sparse to pay.
    fn new(points: &[[f32; 3]], indices: &[usize], radius: f64) -> Option<Grid> {
        if !(radius.is_finite() && radius > 0.0) {
            return None;
        }
        // A hair larger, so rounding in `p / cell` never hides a neighbour one cell away.
        let cells = Cells::new(points, indices, radius * (1.0 + 1e-9))?;
        Some(Grid { radius, cells })
    }

    /// Calls `f` with every point of the 3 × 3 × 3 cells around `q` and its cloud index,
    /// until `f` returns false. Every point within [`Grid::radius`] of `q` is among them.
    #[inline]
    fn for_each_near(&self, q: &[f64; 3], f: impl FnMut(&[f64; 3], usize) -> bool) {
        self.cells.for_each_point_near(q, f);
    }

    /// Calls `f` with the cloud index of every point strictly closer than `radius`, until
    /// `f` returns false.
    #[inline]
    fn for_each_within(&self, q: &[f64; 3], radius: f64, mut f: impl FnMut(usize) -> bool) {
        let r2 = radius * radius;
        self.for_each_near(q, |p, id| {
            let inside = squared_distance(p, q) < r2;
            !inside || f(id)
        });
    }

    /// The cloud index and squared distance of the nearest point of the cells around `q`:
    /// the nearest point of all when one lies within [`Grid::radius`].
    fn nearest(&self, q: &[f64; 3]) -> Option<(usize, f64)> {
        let mut best: Option<(usize, f64)> = None;
        self.for_each_near(q, |p, id| {
            let s2 = squared_distance(p, q);
            if best.is_none_or(|(_, b)| s2 < b) {
                best = Some((id, s2));
            }
            true
        });
        best
    }
}

/// `|p − q|²`, summed as kiddo sums it.
#[inline]
pub fn squared_distance(p: &[f64; 3], q: &[f64; 3]) -> f64 {
    let (dx, dy, dz) = (p[0] - q[0], p[1] - q[1], p[2] - q[2]);
    dx * dx + dy * dy + dz * dz
}

/// One neighbour found by a query.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Neighbour {
    /// Index of the point in the cloud the index was built from.
    pub index: usize,
    /// Euclidean distance to the query, metres.
    pub distance: f64,
}

impl SpatialIndex {
    /// Builds the index over the finite points of `points`.
    pub fn new(points: &[[f32; 3]]) -> SpatialIndex {
        let indices: Vec<usize> = (0..points.len())
            .filter(|&i| flow_core::cloud::is_finite(&points[i]))
            .collect();
        Self::build(points, indices)
    }

    /// Builds the index over the points of `points` at `subset` (non-finite ones left out).
    pub fn from_subset(points: &[[f32; 3]], subset: &[usize]) -> SpatialIndex {
        let indices: Vec<usize> = subset
            .iter()
            .copied()
            .filter(|&i| points.get(i).is_some_and(flow_core::cloud::is_finite))
            .collect();
        Self::build(points, indices)
    }

    fn build(points: &[[f32; 3]], indices: Vec<usize>) -> SpatialIndex {
        if indices.is_empty() {
            return SpatialIndex {
                tree: None,
                indices,
                grid: None,
                knn: None,
            };
        }
        // kiddo's items are positions in `indices`; `u64` holds any cloud size.
        let pts: Vec<[f64; 3]> = indices.iter().map(|&i| to_f64(&points[i])).collect();
        let tree = ImmutableKdTree::<f64, u64, 3, BUCKET>::new_from_slice(&pts);
        SpatialIndex {
            tree: Some(tree),
            indices,
            grid: None,
            knn: None,
        }
    }

    /// Builds the index over the finite points of `points`, tuned for radius queries of
    /// at most `radius` (a uniform grid beside the tree where the cloud is dense enough;
    /// results are the same, only faster).
    pub fn for_radius(points: &[[f32; 3]], radius: f64) -> SpatialIndex {
        let mut s = Self::new(points);
        s.grid = Grid::new(points, &s.indices, radius);
        s
    }

    /// Builds the index over the finite points of `points`, tuned for `k`-nearest queries:
    /// cells sized to hold about `k` points around each point, scanned outwards (kiddo's
    /// `nearest_n` keeps its best in a binary heap; on PCL's 2,000-point pipe at k = 30 that
    /// heap and the tree walk took 80 % of the normals' time). Results are the tree's, ties
    /// broken by lower index.
    pub fn for_knn(points: &[[f32; 3]], k: usize) -> SpatialIndex {
        let mut s = Self::new(points);
        s.knn = knn_cells(points, &s.indices, k);
        s
    }

    /// The same index, tuned for radius queries of at most `radius` (see
    /// [`SpatialIndex::for_radius`]); `points` must be the cloud it was built from.
    pub fn with_radius_grid(mut self, points: &[[f32; 3]], radius: f64) -> SpatialIndex {
        self.grid = Grid::new(points, &self.indices, radius);
        self
    }

    /// As [`SpatialIndex::for_radius`], over the points at `subset` only.
    pub fn for_radius_subset(points: &[[f32; 3]], subset: &[usize], radius: f64) -> SpatialIndex {
        let mut s = Self::from_subset(points, subset);
        s.grid = Grid::new(points, &s.indices, radius);
        s
    }

    /// Number of indexed (finite) points.
    pub fn len(&self) -> usize {
        self.indices.len()
    }

    /// True when no point is indexed.
    pub fn is_empty(&self) -> bool {
        self.indices.is_empty()
    }

    /// The cloud indices of the indexed points, ascending.
    pub fn indices(&self) -> &[usize] {
        &self.indices
    }

    /// Appends to `out` (after clearing it) the cloud indices of the points strictly closer
    /// than `radius` to `query`, the query point itself included, in no particular order.
    ///
    /// Strict, as FLANN (PCL) and nanoflann (Open3D) compare.
    pub fn within(&self, query: &[f32; 3], radius: f64, out: &mut Vec<usize>) {
        out.clear();
        let q = to_f64(query);
        if let Some(g) = self.grid.as_ref().filter(|g| radius <= g.radius) {
            g.for_each_within(&q, radius, |i| {
                out.push(i);
                true
            });
            return;
        }
        let Some(tree) = &self.tree else { return };
        let found = tree.within_unsorted_exclusive::<SquaredEuclidean>(&q, radius * radius, false);
        out.extend(found.iter().map(|n| self.indices[n.item as usize]));
    }

    /// The number of points strictly closer than `radius` to `query` (itself included).
    pub fn count_within(&self, query: &[f32; 3], radius: f64) -> usize {
        let q = to_f64(query);
        if let Some(g) = self.grid.as_ref().filter(|g| radius <= g.radius) {
            let mut n = 0;
            g.for_each_within(&q, radius, |_| {
                n += 1;
                true
            });
            return n;
        }
        let Some(tree) = &self.tree else { return 0 };
        tree.within_unsorted_exclusive::<SquaredEuclidean>(&q, radius * radius, false)
            .len()
    }

    /// True when at least `k` points (the query itself included, when indexed) are strictly
    /// closer than `radius` to `query`; stops counting at `k`.
    pub fn has_within(&self, query: &[f32; 3], radius: f64, k: usize) -> bool {
        if k == 0 {
            return true;
        }
        let q = to_f64(query);
        if let Some(g) = self.grid.as_ref().filter(|g| radius <= g.radius) {
            let mut n = 0;
            g.for_each_within(&q, radius, |_| {
                n += 1;
                n < k
            });
            return n >= k;
        }
        self.count_within(query, radius) >= k
    }

    /// The nearest point to `query` when its distance, squared, is below `radius`
    /// squared (what [`SpatialIndex::nearest_one`] and that check give), else `None`.
    /// The radius grid answers it when it serves `radius`: the particle filter asks this
    /// 1.5 M times a step, and 27 cells of a few points each beat a tree descent.
    pub fn nearest_within(&self, query: &[f64; 3], radius: f64) -> Option<Neighbour> {
        let n = match self.grid.as_ref().filter(|g| radius <= g.radius) {
            Some(g) => g.nearest(query).map(|(index, s2)| Neighbour {
                index,
                distance: s2.sqrt(),
            }),
            None => self.nearest_one(query),
        }?;
        (n.distance * n.distance < radius * radius).then_some(n)
    }

    /// The nearest point to `query` in `f64` coordinates (a point at the query itself
    /// included), `None` when nothing is indexed. Allocates nothing.
    pub fn nearest_one(&self, query: &[f64; 3]) -> Option<Neighbour> {
        let tree = self.tree.as_ref()?;
        let n = tree.nearest_one::<SquaredEuclidean>(query);
        Some(Neighbour {
            index: self.indices[n.item as usize],
            distance: n.distance.sqrt(),
        })
    }

    /// The `k` nearest points to `query` in no particular order, where the index has
    /// k-nearest cells ([`SpatialIndex::for_knn`]; a sort fewer), else as
    /// [`SpatialIndex::nearest`].
    pub fn nearest_set(&self, query: &[f32; 3], k: usize, out: &mut Vec<Neighbour>) {
        match &self.knn {
            Some(cells) => cells.nearest_set(&to_f64(query), k, out),
            None => self.nearest(query, k, out),
        }
    }

    /// The `k` nearest points to `query`, nearest first (the query point itself, when
    /// indexed, comes first at distance 0). Fewer when fewer points are indexed.
    pub fn nearest(&self, query: &[f32; 3], k: usize, out: &mut Vec<Neighbour>) {
        out.clear();
        if let Some(cells) = &self.knn {
            cells.nearest(&to_f64(query), k, out);
            return;
        }
        let (Some(tree), Some(k)) = (&self.tree, NonZero::new(k)) else {
            return;
        };
        let q = to_f64(query);
        out.extend(
            tree.nearest_n::<SquaredEuclidean>(&q, k)
                .iter()
                .map(|n| Neighbour {
                    index: self.indices[n.item as usize],
                    distance: n.distance.sqrt(),
                }),
        );
    }
}

/// Cells for `k`-nearest queries over the points at `indices`, holding about `k / 5`
/// points each, which puts the `k`-th neighbour about a cell away (on PCL's 2,000-point
/// pipe at k = 30: 1.07 µs a query at 2.5 mm cells, 1.2 at 2 mm, 1.3 at 3.6 mm). The first
/// side assumes the points fill their bounding box (each extent at least a thousandth of
/// the largest); where they lie on a surface the cells come out fuller, and the side is
/// scaled by `√(target / occupancy)` (a surface's count goes with the side squared).
fn knn_cells(points: &[[f32; 3]], indices: &[usize], k: usize) -> Option<Cells> {
    if indices.is_empty() || k == 0 {
        return None;
    }
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for &i in indices {
        for a in 0..3 {
            lo[a] = lo[a].min(points[i][a] as f64);
            hi[a] = hi[a].max(points[i][a] as f64);
        }
    }
    let e = [0, 1, 2].map(|a| hi[a] - lo[a]);
    let big = e[0].max(e[1]).max(e[2]);
    if !(big.is_finite() && big > 0.0) {
        return None;
    }
    let n = indices.len() as f64;
    let target = (k as f64 / 5.0).max(1.0);
    let volume: f64 = e.iter().map(|v| v.max(big * 1e-3)).product();
    let mut side = (volume * target / n).cbrt();
    let mut cells = Cells::new(points, indices, side)?;
    for _ in 0..2 {
        let occupied = (0..cells.len())
            .filter(|&c| !cells.range(c).is_empty())
            .count();
        let occupancy = n / occupied.max(1) as f64;
        if occupancy < 2.0 * target {
            break;
        }
        side *= (target / occupancy).sqrt();
        match Cells::new(points, indices, side) {
            Some(c) => cells = c,
            None => break,
        }
    }
    Some(cells)
}

/// A point as `f64`.
#[inline]
pub fn to_f64(p: &[f32; 3]) -> [f64; 3] {
    [p[0] as f64, p[1] as f64, p[2] as f64]
}

/// Centroid and covariance (divided by n) of the points at `indices`, in `f64`.
/// `None` when `indices` is empty.
pub fn mean_and_covariance(
    points: &[[f32; 3]],
    indices: &[usize],
) -> Option<(Vector3<f64>, Matrix3<f64>)> {
    if indices.is_empty() {
        return None;
    }
    let n = indices.len() as f64;
    let mut c = Vector3::zeros();
    for &i in indices {
        c += Vector3::from(to_f64(&points[i]));
    }
    c /= n;
    // Two passes (centre first) to keep precision for clouds far from the origin.
    let mut cov = Matrix3::zeros();
    for &i in indices {
        let d = Vector3::from(to_f64(&points[i])) - c;
        cov += d * d.transpose();
    }
    Some((c, cov / n))
}

/// Eigen decomposition of a symmetric 3×3 matrix: eigenvalues ascending with their unit
/// eigenvectors as columns. Each eigenvector's sign is fixed so that its component of
/// largest magnitude is positive (a deterministic choice, since the sign is arbitrary).
pub fn sorted_eigen(m: &Matrix3<f64>) -> ([f64; 3], Matrix3<f64>) {
    let e = SymmetricEigen::new(*m);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| e.eigenvalues[a].total_cmp(&e.eigenvalues[b]));
    let mut vectors = Matrix3::zeros();
    let mut values = [0.0; 3];
    for (col, &k) in order.iter().enumerate() {
        let mut v: Vector3<f64> = e.eigenvectors.column(k).into_owned();
        let big = (0..3)
            .max_by(|&a, &b| v[a].abs().total_cmp(&v[b].abs()))
            .unwrap_or(0);
        if v[big] < 0.0 {
            v = -v;
        }
        vectors.set_column(col, &v);
        values[col] = e.eigenvalues[k];
    }
    (values, vectors)
}

/// The least-squares plane `(a, b, c, d)` (unit normal, `n·p + d = 0`) of the points at
/// `indices`: the normal is the eigenvector of the smallest covariance eigenvalue.
/// `None` with fewer than 3 points or a non-finite result.
pub fn fit_plane(points: &[[f32; 3]], indices: &[usize]) -> Option<[f64; 4]> {
    if indices.len() < 3 {
        return None;
    }
    let (c, cov) = mean_and_covariance(points, indices)?;
    let (_, vecs) = sorted_eigen(&cov);
    let n: Vector3<f64> = vecs.column(0).into_owned();
    let d = -n.dot(&c);
    let plane = [n[0], n[1], n[2], d];
    plane.iter().all(|v| v.is_finite()).then_some(plane)
}

/// Connected components of the points of `index` (each indexed point once): seeds in
/// the order of [`SpatialIndex::indices`], breadth-first growth through neighbours strictly closer than
/// `radius`. Each component lists cloud indices in the order they were reached (seed
/// first); components come in the order of their seeds.
pub fn connected_components(
    index: &SpatialIndex,
    points: &[[f32; 3]],
    radius: f64,
) -> Vec<Vec<usize>> {
    let mut seen = vec![false; points.len()];
    let mut out = Vec::new();
    let mut nb = Vec::new();
    for &seed in index.indices() {
        if seen[seed] {
            continue;
        }
        seen[seed] = true;
        let mut queue = vec![seed];
        let mut head = 0;
        while head < queue.len() {
            index.within(&points[queue[head]], radius, &mut nb);
            for &j in &nb {
                if !seen[j] {
                    seen[j] = true;
                    queue.push(j);
                }
            }
            head += 1;
        }
        out.push(queue);
    }
    out
}

/// Sorted distances from (up to `max_samples`) indexed points to their `k`-th nearest
/// other indexed point, ascending. The sample takes every `⌈n / max_samples⌉`-th point in
/// index order, so it is deterministic. Points with fewer than `k` others are left out.
pub fn k_distances(
    index: &SpatialIndex,
    points: &[[f32; 3]],
    k: usize,
    max_samples: usize,
) -> Vec<f64> {
    use rayon::prelude::*;
    let ids = index.indices();
    if ids.is_empty() || k == 0 || max_samples == 0 {
        return Vec::new();
    }
    let stride = ids.len().div_ceil(max_samples);
    let sample: Vec<usize> = ids.iter().copied().step_by(stride).collect();
    let mut d: Vec<f64> = sample
        .par_iter()
        .map_init(Vec::new, |nb, &i| {
            // The query itself is among them (or a duplicate at distance 0, the same value):
            // the farthest of the k + 1 is the k-th other point.
            index.nearest_set(&points[i], k + 1, nb);
            (nb.len() > k).then(|| nb.iter().map(|n| n.distance).fold(0.0, f64::max))
        })
        .collect::<Vec<Option<f64>>>()
        .into_iter()
        .flatten()
        .collect();
    d.sort_by(f64::total_cmp);
    d
}

/// The median distance from a point to its nearest other point, over a deterministic
/// sample of at most `max_samples` points (see [`k_distances`]); `None` with fewer than
/// two indexed points. Over a voxel-grid output it is about the leaf.
pub fn median_spacing(
    index: &SpatialIndex,
    points: &[[f32; 3]],
    max_samples: usize,
) -> Option<f64> {
    let d = k_distances(index, points, 1, max_samples);
    (!d.is_empty()).then(|| d[d.len() / 2])
}

/// Two unit vectors `u`, `v` that with the unit normal `n` form a right-handed
/// orthonormal frame `(u, v, n)`; deterministic for a given `n`.
pub fn plane_basis(n: [f64; 3]) -> ([f64; 3], [f64; 3]) {
    let n = Vector3::from(n);
    // Start from the world axis least aligned with the normal.
    let a = if n[0].abs() <= n[1].abs() && n[0].abs() <= n[2].abs() {
        Vector3::x()
    } else if n[1].abs() <= n[2].abs() {
        Vector3::y()
    } else {
        Vector3::z()
    };
    let u = (a - n * n.dot(&a)).normalize();
    let v = n.cross(&u);
    ([u[0], u[1], u[2]], [v[0], v[1], v[2]])
}

/// The convex hull of 2-D points by Andrew's monotone chain: indices of the hull
/// vertices, counter-clockwise, starting at the lowest-x (then lowest-y) point, without
/// collinear points. Non-finite points are ignored; fewer than 3 vertices when the points
/// are all collinear (or fewer than 3).
pub fn convex_hull_2d(pts: &[[f64; 2]]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..pts.len())
        .filter(|&i| pts[i][0].is_finite() && pts[i][1].is_finite())
        .collect();
    order.sort_by(|&a, &b| {
        pts[a][0]
            .total_cmp(&pts[b][0])
            .then(pts[a][1].total_cmp(&pts[b][1]))
            .then(a.cmp(&b))
    });
    order.dedup_by(|a, b| pts[*a] == pts[*b]);
    if order.len() < 3 {
        return order;
    }
    let cross = |o: usize, a: usize, b: usize| {
        (pts[a][0] - pts[o][0]) * (pts[b][1] - pts[o][1])
            - (pts[a][1] - pts[o][1]) * (pts[b][0] - pts[o][0])
    };
    let mut hull: Vec<usize> = Vec::with_capacity(2 * order.len());
    // Lower chain, left to right.
    for &p in &order {
        while hull.len() >= 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(p);
    }
    // Upper chain, right to left; never pops into the lower chain.
    let floor = hull.len() + 1;
    for &p in order.iter().rev().skip(1) {
        while hull.len() >= floor && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(p);
    }
    // The last point closes the loop on the first.
    hull.pop();
    hull
}

/// True when `q` lies inside or on the boundary of the convex polygon `poly`
/// (counter-clockwise, as [`convex_hull_2d`] gives it); false for fewer than 3 vertices.
pub fn in_convex_polygon(poly: &[[f64; 2]], q: [f64; 2]) -> bool {
    if poly.len() < 3 {
        return false;
    }
    (0..poly.len()).all(|i| {
        let a = poly[i];
        let b = poly[(i + 1) % poly.len()];
        (b[0] - a[0]) * (q[1] - a[1]) - (b[1] - a[1]) * (q[0] - a[0]) >= 0.0
    })
}

/// The median distance of the finite points from the origin, over a deterministic sample
/// (every `⌈n / max_samples⌉`-th finite point); `None` without finite points. A unit check:
/// no sensor of ours has half its points beyond 100 m, so a larger value means millimetres.
pub fn median_range(points: &[[f32; 3]], max_samples: usize) -> Option<f64> {
    let finite: Vec<&[f32; 3]> = points
        .iter()
        .filter(|p| flow_core::cloud::is_finite(p))
        .collect();
    if finite.is_empty() || max_samples == 0 {
        return None;
    }
    let stride = finite.len().div_ceil(max_samples);
    let mut r: Vec<f64> = finite
        .iter()
        .step_by(stride)
        .map(|p| Vector3::from(to_f64(p)).norm())
        .collect();
    r.sort_by(f64::total_cmp);
    Some(r[r.len() / 2])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(n: usize, step: f32) -> Vec<[f32; 3]> {
        let mut v = Vec::new();
        for i in 0..n {
            for j in 0..n {
                v.push([i as f32 * step, j as f32 * step, 0.0]);
            }
        }
        v
    }

    #[test]
    fn radius_query_is_strict_and_maps_back_to_cloud_indices() {
        let mut pts = vec![[f32::NAN; 3]];
        pts.extend(grid(5, 1.0));
        let idx = SpatialIndex::new(&pts);
        assert_eq!(idx.len(), 25);
        let mut out = Vec::new();
        // Point 1 is (0,0,0); at radius 1 (strict) only itself.
        idx.within(&[0.0, 0.0, 0.0], 1.0, &mut out);
        assert_eq!(out, vec![1]);
        idx.within(&[0.0, 0.0, 0.0], 1.0001, &mut out);
        out.sort();
        assert_eq!(out, vec![1, 2, 6]);
        assert_eq!(idx.count_within(&[2.0, 2.0, 0.0], 1.5), 9);
    }

    #[test]
    fn knn_is_sorted_and_includes_the_query() {
        let pts = grid(4, 0.5);
        let idx = SpatialIndex::new(&pts);
        let mut out = Vec::new();
        idx.nearest(&pts[5], 3, &mut out);
        assert_eq!(out[0].index, 5);
        assert_eq!(out[0].distance, 0.0);
        assert!(out.windows(2).all(|w| w[0].distance <= w[1].distance));
        idx.nearest(&pts[5], 100, &mut out);
        assert_eq!(out.len(), 16);
    }

    #[test]
    fn empty_nan_and_identical_points_do_not_panic() {
        let mut out = Vec::new();
        let e = SpatialIndex::new(&[]);
        assert!(e.is_empty());
        e.within(&[0.0; 3], 1.0, &mut out);
        assert!(out.is_empty());
        let nan = SpatialIndex::new(&[[f32::NAN; 3]; 10]);
        assert!(nan.is_empty());
        let mut nn = Vec::new();
        nan.nearest(&[0.0; 3], 3, &mut nn);
        assert!(nn.is_empty());
        // More than 32 equal coordinates: kiddo's mutable tree would panic here.
        let same = SpatialIndex::new(&[[1.0, 2.0, 3.0]; 1000]);
        assert_eq!(same.count_within(&[1.0, 2.0, 3.0], 0.1), 1000);
        same.nearest(&[1.0, 2.0, 3.0], 5, &mut nn);
        assert_eq!(nn.len(), 5);
    }

    #[test]
    fn plane_fit_recovers_a_tilted_plane() {
        let pts: Vec<[f32; 3]> = grid(10, 0.1)
            .into_iter()
            .map(|[x, y, _]| [x, y, 0.5 * x + 0.2])
            .collect();
        let all: Vec<usize> = (0..pts.len()).collect();
        let [a, b, c, d] = fit_plane(&pts, &all).unwrap();
        let s = (1.0f64 + 0.25).sqrt();
        assert!((a + 0.5 / s).abs() < 1e-5 && b.abs() < 1e-5 && (c - 1.0 / s).abs() < 1e-5);
        assert!((d + 0.2 / s).abs() < 1e-5);
        assert!(fit_plane(&pts, &all[..2]).is_none());
    }

    #[test]
    fn the_radius_grid_answers_as_the_tree() {
        let pts: Vec<[f32; 3]> = (0..3000)
            .map(|i| {
                let t = i as f32 * 0.61;
                [t.sin() * 0.1, (t * 1.7).cos() * 0.1, (t * 0.3).sin() * 0.05]
            })
            .collect();
        let tree = SpatialIndex::new(&pts);
        let grid = SpatialIndex::for_radius(&pts, 0.02);
        assert!(grid.grid.is_some());
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for (i, p) in pts.iter().enumerate().step_by(7) {
            for r in [0.005, 0.02] {
                tree.within(p, r, &mut a);
                grid.within(p, r, &mut b);
                a.sort();
                b.sort();
                assert_eq!(a, b, "point {i} radius {r}");
                assert_eq!(grid.count_within(p, r), a.len());
                assert!(grid.has_within(p, r, a.len()) && !grid.has_within(p, r, a.len() + 1));
            }
        }
        // Nearest within a radius, for queries on, near and far from the points.
        let mut state = 12345u64;
        let mut next = || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1);
            (state >> 40) as f64 / (1u64 << 24) as f64
        };
        let (mut found, mut none) = (0, 0);
        for _ in 0..5000 {
            let q = [next() * 0.3 - 0.15, next() * 0.3 - 0.15, next() * 0.2 - 0.1];
            for r in [0.005, 0.02] {
                let want = tree
                    .nearest_one(&q)
                    .filter(|n| n.distance * n.distance < r * r);
                let got = grid.nearest_within(&q, r);
                assert_eq!(got.map(|n| n.index), want.map(|n| n.index), "{q:?} {r}");
                assert_eq!(got.map(|n| n.distance), want.map(|n| n.distance));
                assert_eq!(
                    tree.nearest_within(&q, r).map(|n| n.index),
                    want.map(|n| n.index)
                );
                if got.is_some() {
                    found += 1;
                } else {
                    none += 1;
                }
            }
        }
        assert!(found > 500 && none > 500, "{found} found, {none} not");
        assert!(grid.nearest_within(&[f64::NAN; 3], 0.02).is_none());
        assert!(grid.nearest_within(&[1e300, -1e300, 0.0], 0.02).is_none());
        // A sparse extent falls back to the tree.
        assert!(
            SpatialIndex::for_radius(&[[0.0; 3], [1e4; 3]], 0.01)
                .grid
                .is_none()
        );
    }

    #[test]
    fn the_knn_cells_answer_as_the_tree() {
        // A curved sheet, a dense blob, a lattice (many equal distances) and stragglers.
        let mut pts: Vec<[f32; 3]> = (0..2500)
            .map(|i| {
                let t = i as f32 * 0.37;
                [
                    t.sin() * 0.05,
                    (t * 0.13).cos() * 0.04,
                    (t * 0.021).sin() * 0.01,
                ]
            })
            .collect();
        pts.extend((0..300).map(|i| {
            let t = i as f32 * 1.3;
            [
                0.2 + t.sin() * 0.002,
                t.cos() * 0.002,
                (t * 0.7).sin() * 0.002,
            ]
        }));
        for i in 0..8 {
            for j in 0..8 {
                pts.push([-0.1 + i as f32 * 0.001, -0.1 + j as f32 * 0.001, 0.0]);
            }
        }
        pts.extend([[1.0, 1.0, 1.0], [f32::NAN; 3], [-1.0, 0.5, 0.2]]);
        let tree = SpatialIndex::new(&pts);
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for k in [1, 5, 30, 64, 3000] {
            let grid = SpatialIndex::for_knn(&pts, k);
            assert!(grid.knn.is_some());
            let queries = pts.iter().step_by(3).copied().chain([
                [5.0, -5.0, 0.0],
                [0.0, 0.0, 0.3],
                [-0.1005, -0.1, 0.0],
            ]);
            for q in queries {
                tree.nearest(&q, k, &mut a);
                grid.nearest(&q, k, &mut b);
                if !flow_core::cloud::is_finite(&q) {
                    assert!(b.is_empty());
                    continue;
                }
                // The same distances; the same points except among ties.
                let da: Vec<f64> = a.iter().map(|n| n.distance).collect();
                let db: Vec<f64> = b.iter().map(|n| n.distance).collect();
                assert_eq!(da, db, "k {k} query {q:?}");
                let last = db.last().copied().unwrap_or(0.0);
                let strict = |v: &[Neighbour]| {
                    let mut s: Vec<usize> = v
                        .iter()
                        .filter(|n| n.distance < last)
                        .map(|n| n.index)
                        .collect();
                    s.sort();
                    s
                };
                assert_eq!(strict(&a), strict(&b));
                // Ties in order of index.
                assert!(
                    b.windows(2)
                        .all(|w| (w[0].distance, w[0].index) < (w[1].distance, w[1].index))
                );
            }
        }
    }

    #[test]
    fn convex_hull_and_polygon_test() {
        // A square with interior, edge-midpoint and duplicate points.
        let pts = [
            [0.0, 0.0],
            [1.0, 0.0],
            [0.5, 0.5],
            [1.0, 1.0],
            [0.5, 0.0],
            [0.0, 1.0],
            [1.0, 1.0],
            [f64::NAN, 0.0],
        ];
        let hull = convex_hull_2d(&pts);
        assert_eq!(hull, vec![0, 1, 3, 5]);
        let poly: Vec<[f64; 2]> = hull.iter().map(|&i| pts[i]).collect();
        assert!(in_convex_polygon(&poly, [0.5, 0.5]));
        assert!(in_convex_polygon(&poly, [1.0, 0.5]));
        assert!(!in_convex_polygon(&poly, [1.01, 0.5]));
        assert!(!in_convex_polygon(&poly[..2], [0.5, 0.0]));
        // Collinear and tiny inputs give fewer than 3 vertices.
        assert_eq!(
            convex_hull_2d(&[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]).len(),
            2
        );
        assert!(convex_hull_2d(&[]).is_empty());
        assert_eq!(convex_hull_2d(&[[3.0, 3.0]; 4]).len(), 1);
    }

    #[test]
    fn plane_basis_is_orthonormal_and_right_handed() {
        for n in [
            [0.0, 0.0, 1.0],
            [1.0, 0.0, 0.0],
            [0.6, 0.0, -0.8],
            [0.48, 0.6, 0.64],
        ] {
            let (u, v) = plane_basis(n);
            let (u, v, n) = (Vector3::from(u), Vector3::from(v), Vector3::from(n));
            assert!(u.dot(&n).abs() < 1e-12 && v.dot(&n).abs() < 1e-12 && u.dot(&v).abs() < 1e-12);
            assert!((u.norm() - 1.0).abs() < 1e-12 && (v.norm() - 1.0).abs() < 1e-12);
            assert!((u.cross(&v) - n).norm() < 1e-12);
        }
    }

    #[test]
    fn components_k_distances_and_spacing() {
        let mut pts: Vec<[f32; 3]> = (0..5).map(|i| [i as f32 * 0.01, 0.0, 0.0]).collect();
        pts.push([f32::NAN; 3]);
        pts.extend((0..3).map(|i| [1.0 + i as f32 * 0.01, 0.0, 0.0]));
        let idx = SpatialIndex::for_radius(&pts, 0.015);
        assert_eq!(
            connected_components(&idx, &pts, 0.015),
            vec![vec![0, 1, 2, 3, 4], vec![6, 7, 8]]
        );
        let sub = SpatialIndex::for_radius_subset(&pts, &[0, 1, 3, 4], 0.015);
        assert_eq!(
            connected_components(&sub, &pts, 0.015),
            vec![vec![0, 1], vec![3, 4]]
        );
        let d = k_distances(&idx, &pts, 1, 100);
        assert_eq!(d.len(), 8);
        assert!(d.iter().all(|&v| (v - 0.01).abs() < 1e-6));
        assert!((median_spacing(&idx, &pts, 3).unwrap() - 0.01).abs() < 1e-6);
        // k larger than the cloud: no distances; one point: no spacing.
        assert!(k_distances(&idx, &pts, 8, 100).is_empty());
        assert!(median_spacing(&SpatialIndex::new(&[[0.0; 3]]), &[[0.0; 3]], 10).is_none());
        assert_eq!(
            median_range(&[[3.0, 4.0, 0.0], [f32::NAN; 3]], 10),
            Some(5.0)
        );
        assert_eq!(median_range(&[], 10), None);
    }
}
