//! Rectangular linear assignment in `f64`, with a gate so that "unmatched" is allowed.
//!
//! [`solve`] finds, for a `rows × cols` cost matrix, a matching of `min(rows, cols)` pairs
//! of least total cost by shortest augmenting paths (the Jonker–Volgenant scheme as
//! Crouse describes it for rectangular problems): one row at a time, a Dijkstra search
//! over reduced costs `c[i][j] − u[i] − v[j]` finds the cheapest path to a free column;
//! the duals `u`, `v` are updated so that reduced costs stay non-negative, and the path
//! is flipped. `O(r² c)` for `r ≤ c` (the matrix is transposed otherwise).
//!
//! [`solve_gated`] lets pairs stay unmatched: it minimises `Σ_matched (c[i][j] − gate)`,
//! which is the total cost of the matched pairs plus `gate / 2` for every row and every
//! column left unmatched (up to a constant). A pair costing more than `gate` is never
//! matched; it is reduced to [`solve`] on `rows × (cols + rows)` with one private
//! "unmatched" column per row costing `gate`.
//!
//! Non-finite costs (infinite or NaN) mark forbidden pairs. Results are deterministic:
//! ties are broken by index, the same way on every run.

/// A dense `rows × cols` matrix of costs, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct CostMatrix {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

impl CostMatrix {
    /// A matrix from row-major `data`; an error when its length is not `rows × cols`.
    pub fn new(rows: usize, cols: usize, data: Vec<f64>) -> Result<CostMatrix, String> {
        if rows.checked_mul(cols) != Some(data.len()) {
            return Err(format!(
                "cost matrix of {rows} × {cols} needs {} values, got {}",
                rows.saturating_mul(cols),
                data.len()
            ));
        }
        Ok(CostMatrix { rows, cols, data })
    }

    /// A matrix whose entry `(i, j)` is `f(i, j)`.
    pub fn from_fn(rows: usize, cols: usize, mut f: impl FnMut(usize, usize) -> f64) -> CostMatrix {
        let mut data = Vec::with_capacity(rows * cols);
        for i in 0..rows {
            for j in 0..cols {
                data.push(f(i, j));
            }
        }
        CostMatrix { rows, cols, data }
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Number of columns.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// The cost of pair `(i, j)`; `+∞` outside the matrix.
    pub fn get(&self, i: usize, j: usize) -> f64 {
        if i < self.rows && j < self.cols {
            self.data[i * self.cols + j]
        } else {
            f64::INFINITY
        }
    }

    /// The transposed matrix.
    pub fn transposed(&self) -> CostMatrix {
        CostMatrix::from_fn(self.cols, self.rows, |i, j| self.get(j, i))
    }
}

/// A matching of rows to columns.
#[derive(Clone, Debug, PartialEq)]
pub struct Assignment {
    /// Per row: the column it is matched to.
    pub row_to_col: Vec<Option<usize>>,
    /// Per column: the row it is matched to.
    pub col_to_row: Vec<Option<usize>>,
    /// Total cost of the matched pairs.
    pub cost: f64,
}

impl Assignment {
    /// The matched `(row, column)` pairs, by row.
    pub fn pairs(&self) -> Vec<(usize, usize)> {
        self.row_to_col
            .iter()
            .enumerate()
            .filter_map(|(i, c)| c.map(|j| (i, j)))
            .collect()
    }

    /// Number of matched pairs.
    pub fn matched(&self) -> usize {
        self.row_to_col.iter().flatten().count()
    }
}

const NONE: usize = usize::MAX;

/// A least-cost matching of `min(rows, cols)` pairs; `None` when forbidden (non-finite)
/// pairs leave no such matching. An empty matrix gives the empty matching.
pub fn solve(m: &CostMatrix) -> Option<Assignment> {
    if m.rows <= m.cols {
        let row_to_col = solve_wide(m)?;
        Some(assignment(m, row_to_col))
    } else {
        let t = m.transposed();
        let col_to_row = solve_wide(&t)?;
        let mut row_to_col = vec![NONE; m.rows];
        for (j, &i) in col_to_row.iter().enumerate() {
            row_to_col[i] = j;
        }
        Some(assignment(m, row_to_col))
    }
}

/// A least-cost matching where pairs may stay unmatched: minimises
/// `Σ_matched (c[i][j] − gate)`. Pairs costing more than `gate`, or non-finite, are never
/// matched; a pair costing exactly `gate` gains nothing and may go either way. An error
/// when `gate` is not finite.
pub fn solve_gated(m: &CostMatrix, gate: f64) -> Result<Assignment, String> {
    if !gate.is_finite() {
        return Err(format!("the gate must be a finite cost, got {gate}"));
    }
    // Shift by the gate so the unmatched columns cost 0 and costs stay moderate.
    let (rows, cols) = (m.rows, m.cols);
    let wide = CostMatrix::from_fn(rows, cols + rows, |i, j| {
        if j < cols {
            let c = m.get(i, j);
            if c.is_finite() && c <= gate {
                c - gate
            } else {
                f64::INFINITY
            }
        } else if j - cols == i {
            0.0
        } else {
            f64::INFINITY
        }
    });
    let row_to_col = solve_wide(&wide).ok_or("no gated assignment (cannot happen)")?;
    let row_to_col = row_to_col
        .into_iter()
        .map(|j| if j < cols { j } else { NONE })
        .collect();
    Ok(assignment(m, row_to_col))
}

fn assignment(m: &CostMatrix, row_to_col: Vec<usize>) -> Assignment {
    let mut col_to_row = vec![None; m.cols];
    let mut cost = 0.0;
    let row_to_col: Vec<Option<usize>> = row_to_col
        .into_iter()
        .enumerate()
        .map(|(i, j)| {
            (j != NONE).then(|| {
                col_to_row[j] = Some(i);
                cost += m.get(i, j);
                j
            })
        })
        .collect();
    Assignment {
        row_to_col,
        col_to_row,
        cost,
    }
}

/// Shortest augmenting paths for `rows ≤ cols`: the column of every row, or `None` when
/// no complete matching of the rows avoids the forbidden pairs.
fn solve_wide(m: &CostMatrix) -> Option<Vec<usize>> {
    let (nr, nc) = (m.rows, m.cols);
    debug_assert!(nr <= nc);
    let cost = |i: usize, j: usize| {
        let c = m.get(i, j);
        if c.is_finite() { c } else { f64::INFINITY }
    };
    let mut u = vec![0.0f64; nr];
    let mut v = vec![0.0f64; nc];
    let mut col4row = vec![NONE; nr];
    let mut row4col = vec![NONE; nc];
    let mut shortest = vec![f64::INFINITY; nc];
    let mut path = vec![NONE; nc];
    let mut in_rows = vec![false; nr];
    let mut in_cols = vec![false; nc];
    let mut remaining: Vec<usize> = Vec::with_capacity(nc);
    for cur in 0..nr {
        shortest.fill(f64::INFINITY);
        path.fill(NONE);
        in_rows.fill(false);
        in_cols.fill(false);
        remaining.clear();
        // Reversed so that, among equal distances, the lowest free column wins last.
        remaining.extend((0..nc).rev());
        let mut min_val = 0.0f64;
        let mut i = cur;
        let sink = loop {
            in_rows[i] = true;
            let mut lowest = f64::INFINITY;
            let mut pick = NONE;
            for (k, &j) in remaining.iter().enumerate() {
                let r = min_val + cost(i, j) - u[i] - v[j];
                if r < shortest[j] {
                    path[j] = i;
                    shortest[j] = r;
                }
                if shortest[j] < lowest || (shortest[j] == lowest && row4col[j] == NONE) {
                    lowest = shortest[j];
                    pick = k;
                }
            }
            if pick == NONE || !lowest.is_finite() {
                return None;
            }
            min_val = lowest;
            let j = remaining.swap_remove(pick);
            in_cols[j] = true;
            if row4col[j] == NONE {
                break j;
            }
            i = row4col[j];
        };
        // Dual update: keeps every reduced cost non-negative and the path tight.
        u[cur] += min_val;
        for r in 0..nr {
            if in_rows[r] && r != cur {
                u[r] += min_val - shortest[col4row[r]];
            }
        }
        for c in 0..nc {
            if in_cols[c] {
                v[c] -= min_val - shortest[c];
            }
        }
        // Flip the path back from the sink to `cur`.
        let mut j = sink;
        loop {
            let r = path[j];
            row4col[j] = r;
            std::mem::swap(&mut col4row[r], &mut j);
            if r == cur {
                break;
            }
        }
    }
    Some(col4row)
}

#[cfg(test)]
mod tests {
    use super::*;
    use pathfinding::prelude::{Matrix, kuhn_munkres_min};
    use proptest::prelude::*;

    /// Least total over every matching of `min(rows, cols)` pairs, by enumeration.
    fn brute_full(m: &CostMatrix) -> Option<f64> {
        fn go(
            m: &CostMatrix,
            i: usize,
            used: &mut Vec<bool>,
            need: usize,
            acc: f64,
            best: &mut Option<f64>,
        ) {
            if need == 0 {
                if best.is_none_or(|b| acc < b) {
                    *best = Some(acc);
                }
                return;
            }
            if i == m.rows() || m.rows() - i < need {
                return;
            }
            // Row i matched to a free column, or (when rows > cols) skipped.
            for j in 0..m.cols() {
                let c = m.get(i, j);
                if !used[j] && c.is_finite() {
                    used[j] = true;
                    go(m, i + 1, used, need - 1, acc + c, best);
                    used[j] = false;
                }
            }
            go(m, i + 1, used, need, acc, best);
        }
        let mut best = None;
        let need = m.rows().min(m.cols());
        go(m, 0, &mut vec![false; m.cols()], need, 0.0, &mut best);
        best
    }

    /// Least `Σ (c − gate)` over every partial matching of allowed pairs.
    fn brute_gated(m: &CostMatrix, gate: f64) -> f64 {
        fn go(m: &CostMatrix, i: usize, used: &mut Vec<bool>, gate: f64, acc: f64, best: &mut f64) {
            if i == m.rows() {
                *best = best.min(acc);
                return;
            }
            go(m, i + 1, used, gate, acc, best);
            for j in 0..m.cols() {
                let c = m.get(i, j);
                if !used[j] && c.is_finite() && c <= gate {
                    used[j] = true;
                    go(m, i + 1, used, gate, acc + c - gate, best);
                    used[j] = false;
                }
            }
        }
        let mut best = 0.0;
        go(m, 0, &mut vec![false; m.cols()], gate, 0.0, &mut best);
        best
    }

    /// Checks that `a` is a valid matching of `m` and its recorded cost is its own.
    fn check_consistent(m: &CostMatrix, a: &Assignment) {
        assert_eq!(a.row_to_col.len(), m.rows());
        assert_eq!(a.col_to_row.len(), m.cols());
        let mut total = 0.0;
        for (i, j) in a.pairs() {
            assert_eq!(a.col_to_row[j], Some(i));
            total += m.get(i, j);
        }
        assert_eq!(a.col_to_row.iter().flatten().count(), a.matched());
        assert!((total - a.cost).abs() < 1e-9);
    }

    fn gated_value(m: &CostMatrix, a: &Assignment, gate: f64) -> f64 {
        a.pairs().iter().map(|&(i, j)| m.get(i, j) - gate).sum()
    }

    #[test]
    fn a_hand_made_square_problem() {
        // The classic 3 × 3: the optimum 1 + 2 + 2 = 5 is not the row-wise greedy choice.
        let m = CostMatrix::new(3, 3, vec![4.0, 1.0, 3.0, 2.0, 0.0, 5.0, 3.0, 2.0, 2.0]).unwrap();
        let a = solve(&m).unwrap();
        assert_eq!(a.row_to_col, vec![Some(1), Some(0), Some(2)]);
        assert_eq!(a.cost, 5.0);
        check_consistent(&m, &a);
    }

    #[test]
    fn rectangular_both_ways_and_empty() {
        let m = CostMatrix::new(2, 3, vec![5.0, 1.0, 9.0, 1.0, 2.0, 9.0]).unwrap();
        let a = solve(&m).unwrap();
        assert_eq!(a.row_to_col, vec![Some(1), Some(0)]);
        assert_eq!(a.col_to_row, vec![Some(1), Some(0), None]);
        let t = solve(&m.transposed()).unwrap();
        assert_eq!(t.row_to_col, vec![Some(1), Some(0), None]);
        assert_eq!(t.cost, 2.0);
        let e = solve(&CostMatrix::new(0, 4, vec![]).unwrap()).unwrap();
        assert_eq!(e.matched(), 0);
        let e = solve(&CostMatrix::new(3, 0, vec![]).unwrap()).unwrap();
        assert_eq!(e.row_to_col, vec![None; 3]);
        assert!(CostMatrix::new(2, 2, vec![1.0]).is_err());
    }

    #[test]
    fn forbidden_pairs_and_infeasible_problems() {
        let inf = f64::INFINITY;
        let m = CostMatrix::new(2, 2, vec![1.0, inf, f64::NAN, 3.0]).unwrap();
        assert_eq!(solve(&m).unwrap().row_to_col, vec![Some(0), Some(1)]);
        let m = CostMatrix::new(2, 2, vec![1.0, inf, 2.0, inf]).unwrap();
        assert!(solve(&m).is_none(), "both rows can only take column 0");
        let m = CostMatrix::new(2, 2, vec![inf; 4]).unwrap();
        assert!(solve(&m).is_none());
        // Gated: the same problems leave pairs unmatched instead.
        let g = solve_gated(
            &CostMatrix::new(2, 2, vec![1.0, inf, 2.0, inf]).unwrap(),
            10.0,
        )
        .unwrap();
        assert_eq!(g.row_to_col, vec![Some(0), None]);
        let g = solve_gated(&CostMatrix::new(2, 2, vec![inf; 4]).unwrap(), 10.0).unwrap();
        assert_eq!(g.matched(), 0);
        assert_eq!(g.cost, 0.0);
        assert!(solve_gated(&m, f64::INFINITY).is_err());
        assert!(solve_gated(&m, f64::NAN).is_err());
    }

    #[test]
    fn the_gate_trades_a_match_against_two_unmatched() {
        // Row 0 – col 0 costs 1; row 1 – col 0 costs 0.5 and row 1 – col 1 costs 8.
        let m = CostMatrix::new(2, 2, vec![1.0, 20.0, 0.5, 8.0]).unwrap();
        // A loose gate keeps both matches (1 + 8 − 2·10 < 0.5 − 10).
        assert_eq!(
            solve_gated(&m, 10.0).unwrap().row_to_col,
            vec![Some(0), Some(1)]
        );
        // Under gate 6 the pair costing 8 is forbidden: row 1 takes its cheapest column.
        assert_eq!(
            solve_gated(&m, 6.0).unwrap().row_to_col,
            vec![None, Some(0)]
        );
        // Under gate 0.8 only the pair costing 0.5 remains.
        assert_eq!(
            solve_gated(&m, 0.8).unwrap().row_to_col,
            vec![None, Some(0)]
        );
        // Under gate 0.1 nothing is matched.
        assert_eq!(solve_gated(&m, 0.1).unwrap().matched(), 0);
    }

    #[test]
    fn negative_costs_are_fine() {
        let m = CostMatrix::new(2, 2, vec![-5.0, -1.0, -2.0, -7.0]).unwrap();
        let a = solve(&m).unwrap();
        assert_eq!(a.cost, -12.0);
        let g = solve_gated(&m, -3.0).unwrap();
        assert_eq!(g.row_to_col, vec![Some(0), Some(1)]);
    }

    fn int_matrix() -> impl Strategy<Value = (usize, usize, Vec<i64>)> {
        (1usize..7, 1usize..7).prop_flat_map(|(r, c)| {
            (
                Just(r),
                Just(c),
                proptest::collection::vec(0i64..1000, r * c),
            )
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]

        /// Integer-scaled costs: the same optimum as pathfinding's Kuhn–Munkres.
        #[test]
        fn matches_kuhn_munkres((r, c, w) in int_matrix()) {
            let m = CostMatrix::new(r, c, w.iter().map(|&x| x as f64 / 100.0).collect()).unwrap();
            let a = solve(&m).unwrap();
            check_consistent(&m, &a);
            prop_assert_eq!(a.matched(), r.min(c));
            // pathfinding wants rows ≤ columns.
            let km = if r <= c {
                Matrix::from_vec(r, c, w.clone()).unwrap()
            } else {
                Matrix::from_vec(r, c, w.clone()).unwrap().transposed()
            };
            let (total, _) = kuhn_munkres_min(&km);
            prop_assert!((a.cost - total as f64 / 100.0).abs() < 1e-9, "{} vs {}", a.cost, total);
        }

        /// Gated problems as pathfinding sees them: a square matrix with one "unmatched"
        /// partner per row and per column at half the gate, forbidden pairs costing a lot.
        #[test]
        fn gated_matches_kuhn_munkres_on_the_augmented_matrix(
            (r, c, w) in int_matrix(), gate in 1i64..1000, holes in proptest::collection::vec(any::<bool>(), 36),
        ) {
            const BIG: i64 = 1_000_000;
            let forbidden = |i: usize, j: usize| holes[(i * 6 + j) % 36] && (i + j).is_multiple_of(3);
            let m = CostMatrix::from_fn(r, c, |i, j| {
                if forbidden(i, j) { f64::INFINITY } else { w[i * c + j] as f64 }
            });
            let a = solve_gated(&m, gate as f64).unwrap();
            check_consistent(&m, &a);
            prop_assert!(a.pairs().iter().all(|&(i, j)| m.get(i, j) <= gate as f64));
            // Doubled so that half the gate stays an integer.
            let n = r + c;
            let mut aug = Matrix::new(n, n, BIG);
            for i in 0..n {
                for j in 0..n {
                    let v = if i < r && j < c {
                        let x = w[i * c + j];
                        if forbidden(i, j) || x > gate { BIG } else { 2 * x }
                    } else if i < r {
                        if j - c == i { gate } else { BIG }
                    } else if j < c {
                        if i - r == j { gate } else { BIG }
                    } else {
                        0
                    };
                    aug[(i, j)] = v;
                }
            }
            let (total, _) = kuhn_munkres_min(&aug);
            // total = Σ 2c + gate × (unmatched rows + columns) = 2 Σ (c − gate) + gate (r + c).
            let ours = 2.0 * gated_value(&m, &a, gate as f64) + gate as f64 * n as f64;
            prop_assert!((ours - total as f64).abs() < 1e-6, "{} vs {}", ours, total);
        }

        /// Small real-valued problems against enumeration, square, rectangular and gated.
        #[test]
        fn matches_brute_force(
            r in 1usize..5, c in 1usize..5,
            w in proptest::collection::vec(-10.0f64..10.0, 16),
            holes in proptest::collection::vec(0u8..5, 16),
            gate in -5.0f64..12.0,
        ) {
            let m = CostMatrix::from_fn(r, c, |i, j| {
                if holes[i * 4 + j] == 0 { f64::INFINITY } else { w[i * 4 + j] }
            });
            match (solve(&m), brute_full(&m)) {
                (Some(a), Some(b)) => {
                    check_consistent(&m, &a);
                    prop_assert!((a.cost - b).abs() < 1e-9, "{} vs {}", a.cost, b);
                }
                (None, None) => {}
                (a, b) => prop_assert!(false, "solver {:?} vs brute force {:?}", a, b),
            }
            let g = solve_gated(&m, gate).unwrap();
            check_consistent(&m, &g);
            let best = brute_gated(&m, gate);
            prop_assert!((gated_value(&m, &g, gate) - best).abs() < 1e-9);
        }
    }
}
