//! A dense uniform grid of cubic cells over the finite points of a cloud: the points sorted
//! by cell, for radius queries up to the cell size ([`super::SpatialIndex`]'s radius grid)
//! and for algorithms that reason per cell (grid DBSCAN).

use super::{Neighbour, to_f64};

/// Points binned into cubic cells of one side; cell key `x + y·dx + z·dx·dy`.
pub struct Cells {
    side: f64,
    inv: f64,
    origin: [i64; 3],
    dims: [usize; 3],
    /// Start of each cell in `pts`, plus the end.
    starts: Vec<u32>,
    /// Points sorted by cell, ascending cloud index inside a cell.
    pts: Vec<[f64; 3]>,
    /// Cloud index of each sorted point.
    ids: Vec<usize>,
}

impl Cells {
    /// Bins the points of `points` at `indices` (all finite) into cells of `side`; `None`
    /// when that would take more than `max(4 n, 2^16)` cells (too sparse to pay), or when
    /// `side` is not a positive number.
    pub fn new(points: &[[f32; 3]], indices: &[usize], side: f64) -> Option<Cells> {
        if indices.is_empty()
            || !(side.is_finite() && side > 0.0)
            || indices.len() > u32::MAX as usize
        {
            return None;
        }
        let inv = 1.0 / side;
        let c = |p: &[f32; 3], a: usize| (p[a] as f64 * inv).floor();
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for &i in indices {
            for a in 0..3 {
                let v = c(&points[i], a);
                lo[a] = lo[a].min(v);
                hi[a] = hi[a].max(v);
            }
        }
        let limit = (4 * indices.len()).max(1 << 16) as f64;
        let span: Vec<f64> = (0..3).map(|a| hi[a] - lo[a] + 1.0).collect();
        if !(span.iter().all(|s| s.is_finite()) && span[0] * span[1] * span[2] <= limit) {
            return None;
        }
        let dims = [span[0] as usize, span[1] as usize, span[2] as usize];
        let origin = lo.map(|v| v as i64);
        let key = |p: &[f32; 3]| {
            let x = (c(p, 0) as i64 - origin[0]) as usize;
            let y = (c(p, 1) as i64 - origin[1]) as usize;
            let z = (c(p, 2) as i64 - origin[2]) as usize;
            x + dims[0] * (y + dims[1] * z)
        };
        let cells = dims[0] * dims[1] * dims[2];
        let mut starts = vec![0u32; cells + 1];
        let keys: Vec<usize> = indices.iter().map(|&i| key(&points[i])).collect();
        for &k in &keys {
            starts[k + 1] += 1;
        }
        for k in 0..cells {
            starts[k + 1] += starts[k];
        }
        let mut fill = starts.clone();
        let mut pts = vec![[0.0; 3]; indices.len()];
        let mut ids = vec![0; indices.len()];
        for (&i, &k) in indices.iter().zip(&keys) {
            let s = fill[k] as usize;
            fill[k] += 1;
            pts[s] = to_f64(&points[i]);
            ids[s] = i;
        }
        Some(Cells {
            side,
            inv,
            origin,
            dims,
            starts,
            pts,
            ids,
        })
    }

    /// Number of cells (empty ones included).
    pub fn len(&self) -> usize {
        self.starts.len() - 1
    }

    /// True when there are no cells (never, for a grid that was built).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Cells per axis.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// The positions and cloud indices of the points of cell `key`.
    #[inline]
    pub fn cell(&self, key: usize) -> (&[[f64; 3]], &[usize]) {
        let (s, e) = (self.starts[key] as usize, self.starts[key + 1] as usize);
        (&self.pts[s..e], &self.ids[s..e])
    }

    /// The range of sorted positions (as in [`Cells::sorted_ids`]) of cell `key`.
    #[inline]
    pub fn range(&self, key: usize) -> std::ops::Range<usize> {
        self.starts[key] as usize..self.starts[key + 1] as usize
    }

    /// The cloud index of every point, cell after cell.
    pub fn sorted_ids(&self) -> &[usize] {
        &self.ids
    }

    /// The cell coordinates of key `key`.
    #[inline]
    pub fn coords(&self, key: usize) -> [usize; 3] {
        let [dx, dy, _] = self.dims;
        [key % dx, (key / dx) % dy, key / (dx * dy)]
    }

    /// Calls `f` with the key of every cell at most `reach` cells away from cell `at` on
    /// each axis (a cube of up to `(2 reach + 1)³` cells, `at` included), in key order.
    #[inline]
    pub fn for_each_cell_near(&self, at: [usize; 3], reach: usize, mut f: impl FnMut(usize)) {
        let [dx, dy, dz] = self.dims;
        let span = |c: usize, d: usize| (c.saturating_sub(reach), (c + reach).min(d - 1));
        let ((x0, x1), (y0, y1), (z0, z1)) = (span(at[0], dx), span(at[1], dy), span(at[2], dz));
        for z in z0..=z1 {
            for y in y0..=y1 {
                let row = (y + dy * z) * dx;
                for x in x0..=x1 {
                    f(row + x);
                }
            }
        }
    }

    /// Calls `f` with every point of the 3 × 3 × 3 cells around position `q` and its cloud
    /// index, until `f` returns false. Every point within the cell side of `q` is among
    /// them (up to rounding in `q / side`).
    #[inline]
    pub fn for_each_point_near(&self, q: &[f64; 3], mut f: impl FnMut(&[f64; 3], usize) -> bool) {
        let d = self.dims.map(|v| v as i64);
        let span = |a: usize| {
            let c = ((q[a] * self.inv).floor() as i64).saturating_sub(self.origin[a]);
            (
                c.saturating_sub(1).max(0),
                c.saturating_add(1).min(d[a] - 1),
            )
        };
        let ((x0, x1), (y0, y1), (z0, z1)) = (span(0), span(1), span(2));
        if x0 > x1 {
            return;
        }
        for z in z0..=z1 {
            for y in y0..=y1 {
                // A row of cells is one run of sorted points.
                let row = (y + d[1] * z) * d[0];
                let s = self.starts[(row + x0) as usize] as usize;
                let e = self.starts[(row + x1) as usize + 1] as usize;
                for (p, &id) in self.pts[s..e].iter().zip(&self.ids[s..e]) {
                    if !f(p, id) {
                        return;
                    }
                }
            }
        }
    }

    /// The `k` points nearest to `q`, ascending by distance then cloud index (so ties
    /// resolve the same whatever the scan order), into `out`.
    ///
    /// Scans shells of cells around `q`'s cell, outwards. After each shell the `k` best so
    /// far are selected (`select_nth_unstable`), and the scan stops once the `k`-th distance
    /// is below the distance from `q` to the scanned cube's nearest open face: no unscanned
    /// point can be closer. A later shell only offers points no farther than that `k`-th.
    /// Selecting per shell in place of keeping a sorted buffer of `k` measured 3× faster
    /// (k = 30): most scanned points are rejected by one comparison, none is shifted.
    pub fn nearest(&self, q: &[f64; 3], k: usize, out: &mut Vec<Neighbour>) {
        self.nearest_set(q, k, out);
        out.sort_unstable_by(|a, b| {
            (a.distance.to_bits(), a.index).cmp(&(b.distance.to_bits(), b.index))
        });
    }

    /// [`Cells::nearest`] in no particular order (the same points; the sort left out).
    pub fn nearest_set(&self, q: &[f64; 3], k: usize, out: &mut Vec<Neighbour>) {
        out.clear();
        if k == 0 || !q.iter().all(|v| v.is_finite()) {
            return;
        }
        let d = self.dims.map(|v| v as i64);
        // Clamped far from i64's limits (a query that far out finds the same points).
        let c = [0, 1, 2]
            .map(|a| ((q[a] * self.inv).floor().clamp(-1e15, 1e15) as i64) - self.origin[a]);
        // Rounding in `p / side` can move a point across a face by an ulp.
        let margin = self.side * 1e-6;
        // `distance` holds the squared distance until the end.
        // Non-negative doubles order as their bits: integer comparisons.
        let order = |a: &Neighbour, b: &Neighbour| {
            (a.distance.to_bits(), a.index).cmp(&(b.distance.to_bits(), b.index))
        };
        let mut kth = f64::INFINITY;
        let scan_row = |out: &mut Vec<Neighbour>, kth: f64, y: i64, z: i64, x0: i64, x1: i64| {
            let (x0, x1) = (x0.max(0), x1.min(d[0] - 1));
            if x0 > x1 {
                return;
            }
            let row = (y + d[1] * z) * d[0];
            let s = self.starts[(row + x0) as usize] as usize;
            let e = self.starts[(row + x1) as usize + 1] as usize;
            for (p, &index) in self.pts[s..e].iter().zip(&self.ids[s..e]) {
                let distance = super::squared_distance(p, q);
                if distance <= kth {
                    out.push(Neighbour { index, distance });
                }
            }
        };
        // Shells nearer than the grid's own cells are empty: start at the first one in it.
        let r0 = (0..3)
            .map(|a| (-c[a]).max(c[a] - (d[a] - 1)).max(0))
            .max()
            .unwrap_or(0);
        for r in r0.. {
            // The shell at Chebyshev distance r: whole rows on its top and bottom faces and
            // its front and back faces, the two end cells of the rows in between.
            for z in (c[2] - r).max(0)..=(c[2] + r).min(d[2] - 1) {
                for y in (c[1] - r).max(0)..=(c[1] + r).min(d[1] - 1) {
                    if (z - c[2]).abs() == r || (y - c[1]).abs() == r {
                        scan_row(out, kth, y, z, c[0] - r, c[0] + r);
                    } else {
                        scan_row(out, kth, y, z, c[0] - r, c[0] - r);
                        if r > 0 {
                            scan_row(out, kth, y, z, c[0] + r, c[0] + r);
                        }
                    }
                }
            }
            // Distance to the nearest face of the scanned cube with cells beyond it.
            let mut bound = f64::INFINITY;
            for a in 0..3 {
                if c[a] - r > 0 {
                    let face = (self.origin[a] + c[a] - r) as f64 * self.side;
                    bound = bound.min(q[a] - face);
                }
                if c[a] + r < d[a] - 1 {
                    let face = (self.origin[a] + c[a] + r + 1) as f64 * self.side;
                    bound = bound.min(face - q[a]);
                }
            }
            if out.len() >= k {
                out.select_nth_unstable_by(k - 1, order);
                out.truncate(k);
                kth = out[k - 1].distance;
            }
            let bound = bound - margin;
            let done = bound == f64::INFINITY || (bound > 0.0 && kth < bound * bound);
            if done {
                break;
            }
        }
        for n in out.iter_mut() {
            n.distance = n.distance.sqrt();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_sorted_by_cell_and_neighbour_cells() {
        let pts = [
            [0.15, 0.05, 0.05],
            [0.05, 0.05, 0.05],
            [0.05, 0.15, 0.25],
            [0.06, 0.05, 0.05],
            [f32::NAN; 3],
        ];
        let c = Cells::new(&pts, &[0, 1, 2, 3], 0.1).unwrap();
        assert_eq!(c.dims(), [2, 2, 3]);
        assert_eq!(c.len(), 12);
        assert_eq!(c.cell(0).1, &[1, 3]);
        assert_eq!(c.cell(1).1, &[0]);
        let top = 2 * 4 + 2;
        assert_eq!(c.coords(top), [0, 1, 2]);
        assert_eq!(c.cell(top).1, &[2]);
        assert_eq!(c.sorted_ids(), &[1, 3, 0, 2]);
        assert_eq!(c.range(0), 0..2);
        let mut near = Vec::new();
        c.for_each_cell_near([0, 0, 0], 1, |k| near.push(k));
        assert_eq!(near, vec![0, 1, 2, 3, 4, 5, 6, 7]);
        near.clear();
        c.for_each_cell_near([1, 1, 2], 0, |k| near.push(k));
        assert_eq!(near, vec![11]);
        assert!(Cells::new(&pts, &[0, 1], 0.0).is_none());
        assert!(Cells::new(&[[0.0; 3], [1e4; 3]], &[0, 1], 0.01).is_none());
    }
}
