//! The free system's multilevel solve (issue 28): conjugate gradients preconditioned by an aggregation
//! K-cycle (Notay), warm-started from the last iterate, for surfaces whose Cholesky factor would not fit in memory
//! (the factor's fill grows faster than n: 445 MB for 650,000 free nodes; this hierarchy is ~1.4× the matrix).
//!
//! Coarsening: two rounds of pairwise matching per level (each node with its strongest unmatched neighbour,
//! in node order), piecewise-constant prolongation P, coarse matrix Pᵀ A P (plain sums over aggregates).
//! Smoothing: one forward Gauss-Seidel sweep before the coarse correction and one backward sweep after; the
//! coarse correction is two Krylov steps on the next level (the K-cycle, whose convergence does not decay with
//! depth as a plain V-cycle's does with piecewise-constant prolongation). The coarsest level is factorised.
//! The finest level's rows are read from the surface's own neighbour table (no copy of the matrix).
//! Every step is sequential or split by rows, so the result is the same bits for any thread count.

use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{SparseColMat, SymbolicSparseColMat};
use faer::{Mat, Side};
use rayon::prelude::*;

type Vec3 = [f64; 3];

/// Levels are coarsened until at most this many nodes are left; that level is factorised.
const COARSEST: usize = 3_000;

/// A pair is only formed along a coupling at least this fraction of the node's strongest one.
const STRENGTH: f64 = 0.25;

/// Rows of a parallel matrix-vector product handled by one task (fixed: the split does not change a sum).
const CHUNK: usize = 4_096;

/// Rows of a symmetric matrix with positive diagonal and non-positive off-diagonal entries.
pub(crate) trait Rows: Sync {
    fn len(&self) -> usize;
    /// Calls `f(j, a_ij)` for the off-diagonal entries of row i, columns increasing, and returns a_ii.
    fn row(&self, i: usize, f: impl FnMut(usize, f64)) -> f64;
}

/// A coarse level's matrix, by rows.
pub(crate) struct Matrix {
    diag: Vec<f64>,
    start: Vec<u32>,
    col: Vec<u32>,
    /// The off-diagonal entries, in the order of `col`.
    val: Vec<f64>,
}

impl Rows for Matrix {
    fn len(&self) -> usize {
        self.diag.len()
    }

    fn row(&self, i: usize, mut f: impl FnMut(usize, f64)) -> f64 {
        let range = self.start[i] as usize..self.start[i + 1] as usize;
        for (&j, &a) in self.col[range.clone()].iter().zip(&self.val[range]) {
            f(j as usize, a);
        }
        self.diag[i]
    }
}

/// `out = A x`.
fn apply(a: &impl Rows, x: &[Vec3], out: &mut [Vec3]) {
    out.par_chunks_mut(CHUNK).enumerate().for_each(|(chunk, out)| {
        for (k, o) in out.iter_mut().enumerate() {
            let i = chunk * CHUNK + k;
            let mut s = [0.0; 3];
            let d = a.row(i, |j, v| {
                for c in 0..3 {
                    s[c] += v * x[j][c];
                }
            });
            *o = [0, 1, 2].map(|c| s[c] + d * x[i][c]);
        }
    });
}

/// One Gauss-Seidel update of row `i` of `A x = b`.
fn relax(a: &impl Rows, i: usize, b: &[Vec3], x: &mut [Vec3]) {
    let mut s = b[i];
    let d = a.row(i, |j, v| {
        for c in 0..3 {
            s[c] -= v * x[j][c];
        }
    });
    x[i] = s.map(|c| c / d);
}

/// Pᵀ A P for the aggregation `aggregate` (node → aggregate, `count` aggregates): plain sums.
fn coarsened(a: &impl Rows, aggregate: &[u32], count: usize) -> Matrix {
    let mut start = vec![0u32; count + 1];
    for &g in aggregate {
        start[g as usize + 1] += 1;
    }
    for k in 0..count {
        start[k + 1] += start[k];
    }
    let mut members = vec![0u32; a.len()];
    let mut fill = start.clone();
    for (i, &g) in aggregate.iter().enumerate() {
        members[fill[g as usize] as usize] = i as u32;
        fill[g as usize] += 1;
    }
    let mut m = Matrix { diag: Vec::with_capacity(count), start: vec![0], col: Vec::new(), val: Vec::new() };
    let mut row: Vec<(u32, f64)> = Vec::new();
    for big in 0..count {
        row.clear();
        let mut diag = 0.0;
        for &i in &members[start[big] as usize..start[big + 1] as usize] {
            diag += a.row(i as usize, |j, v| {
                let other = aggregate[j];
                if other as usize == big {
                    diag += v;
                } else {
                    match row.iter_mut().find(|(k, _)| *k == other) {
                        Some((_, s)) => *s += v,
                        None => row.push((other, v)),
                    }
                }
            });
        }
        row.sort_unstable_by_key(|&(k, _)| k);
        m.diag.push(diag);
        m.col.extend(row.iter().map(|&(k, _)| k));
        m.val.extend(row.iter().map(|&(_, v)| v));
        m.start.push(m.col.len() as u32);
    }
    m
}

/// Pairwise matching: each unmatched node, in order, with its strongest unmatched neighbour (if that coupling
/// is at least [`STRENGTH`] of the node's strongest), else alone.
fn pairs(a: &impl Rows) -> (Vec<u32>, usize) {
    let mut aggregate = vec![u32::MAX; a.len()];
    let mut count = 0u32;
    for i in 0..a.len() {
        if aggregate[i] != u32::MAX {
            continue;
        }
        let mut strongest = 0.0f64;
        a.row(i, |_, v| strongest = strongest.max(-v));
        let mut best: Option<(usize, f64)> = None;
        a.row(i, |j, v| {
            if aggregate[j] == u32::MAX && j != i && -v >= STRENGTH * strongest && best.is_none_or(|(_, s)| -v > s) {
                best = Some((j, -v));
            }
        });
        aggregate[i] = count;
        if let Some((j, _)) = best {
            aggregate[j] = count;
        }
        count += 1;
    }
    (aggregate, count as usize)
}

/// Two rounds of [`pairs`]: each node's aggregate and the coarse matrix.
fn coarsen(a: &impl Rows) -> (Vec<u32>, Matrix) {
    let (first, count) = pairs(a);
    let half = coarsened(a, &first, count);
    let (second, count) = pairs(&half);
    drop(half);
    let aggregate: Vec<u32> = first.iter().map(|&g| second[g as usize]).collect();
    let coarse = coarsened(a, &aggregate, count);
    (aggregate, coarse)
}

/// The exact Cholesky factor of a (coarsest) matrix.
fn factor(m: &Matrix) -> Result<Llt<u32, f64>, String> {
    let n = m.len();
    let (mut col_ptr, mut row_idx, mut values) = (vec![0u32], Vec::new(), Vec::new());
    for i in 0..n {
        row_idx.push(i as u32);
        values.push(m.diag[i]);
        m.row(i, |j, v| {
            if j > i {
                row_idx.push(j as u32);
                values.push(v);
            }
        });
        col_ptr.push(row_idx.len() as u32);
    }
    let matrix = SparseColMat::new(SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx), values);
    let symbolic = SymbolicLlt::try_new(matrix.symbolic(), Side::Lower)
        .map_err(|e| format!("analysing the coarsest level: {e:?}"))?;
    Llt::try_new_with_symbolic(symbolic, matrix.as_ref(), Side::Lower)
        .map_err(|e| format!("factorising the coarsest level (not positive definite): {e:?}"))
}

/// A level below the finest: its matrix and (but on the coarsest) each node's aggregate on the next.
struct Level {
    matrix: Matrix,
    aggregate: Vec<u32>,
}

/// The hierarchy below a finest level (whose rows the caller passes to [`Multilevel::solve`]).
pub(crate) struct Multilevel {
    /// Each finest node's aggregate on level 1.
    aggregate: Vec<u32>,
    /// Levels 1, 2, …; the last is factorised.
    levels: Vec<Level>,
    coarsest: Llt<u32, f64>,
    /// Conjugate-gradient iterations of the solves so far (for reports and tests).
    iterations: std::sync::atomic::AtomicUsize,
}

/// The solve stops once ‖b − A x‖ ≤ TOLERANCE · ‖b‖ (three columns together; on the million-vertex mesh
/// 1e-6 left the output within 4e-6 of the direct solve's, model units), or after [`MAX_ITERATIONS`] (each
/// iteration lowers the global step's energy, so that iterate is still a descent step).
pub(crate) const TOLERANCE: f64 = 1e-6;

/// Most conjugate-gradient iterations of one solve.
pub(crate) const MAX_ITERATIONS: usize = 200;

impl Multilevel {
    pub(crate) fn new(fine: &impl Rows) -> Result<Multilevel, String> {
        let (aggregate, mut matrix) = coarsen(fine);
        let mut levels = Vec::new();
        while matrix.len() > COARSEST {
            let (next_aggregate, coarse) = coarsen(&matrix);
            let stalled = 10 * coarse.len() > 8 * matrix.len();
            levels.push(Level { matrix, aggregate: next_aggregate });
            matrix = coarse;
            if stalled {
                break;
            }
        }
        let coarsest = factor(&matrix)?;
        levels.push(Level { matrix, aggregate: Vec::new() });
        Ok(Multilevel { aggregate, levels, coarsest, iterations: 0.into() })
    }

    /// Number of levels, the finest included.
    pub(crate) fn depth(&self) -> usize {
        self.levels.len() + 1
    }

    /// Conjugate-gradient iterations of the solves so far.
    pub(crate) fn iterations(&self) -> usize {
        self.iterations.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Solves A x = b (`a` the finest level) by preconditioned conjugate gradients from the start `x`, three
    /// columns at once; `b` is overwritten (it holds the residual). Three vectors besides x and b: the search
    /// direction, and A p and the preconditioned residual sharing one (A p is spent before the cycle runs).
    pub(crate) fn solve(&self, a: &impl Rows, b: &mut [Vec3], x: &mut [Vec3]) {
        let n = a.len();
        let limit = TOLERANCE * TOLERANCE * squared_norm(b);
        let mut q = vec![[0.0; 3]; n];
        apply(a, x, &mut q);
        let r = b;
        for (r, q) in r.iter_mut().zip(&q) {
            *r = [r[0] - q[0], r[1] - q[1], r[2] - q[2]];
        }
        if squared_norm(r) <= limit {
            return;
        }
        let mut scratch = Scratch::new(self);
        self.cycle_on(a, &self.aggregate, 0, r, &mut q, &mut scratch);
        let mut p = q.clone();
        let mut rz = dots(r, &q);
        let mut done = 0;
        for _ in 0..MAX_ITERATIONS {
            done += 1;
            apply(a, &p, &mut q);
            let pq = dots(&p, &q);
            let alpha = [0, 1, 2].map(|c| if pq[c] > 0.0 { rz[c] / pq[c] } else { 0.0 });
            for i in 0..n {
                for c in 0..3 {
                    x[i][c] += alpha[c] * p[i][c];
                    r[i][c] -= alpha[c] * q[i][c];
                }
            }
            if squared_norm(r) <= limit {
                break;
            }
            let z = &mut q;
            self.cycle_on(a, &self.aggregate, 0, r, z, &mut scratch);
            let next = dots(r, z);
            let beta = [0, 1, 2].map(|c| if rz[c] > 0.0 { next[c] / rz[c] } else { 0.0 });
            rz = next;
            for i in 0..n {
                for c in 0..3 {
                    p[i][c] = z[i][c] + beta[c] * p[i][c];
                }
            }
        }
        self.iterations.fetch_add(done, std::sync::atomic::Ordering::Relaxed);
    }

    /// One cycle on level l ≥ 1: x ≈ A_l⁻¹ b.
    fn cycle(&self, l: usize, b: &[Vec3], x: &mut [Vec3], scratch: &mut Scratch) {
        let level = &self.levels[l - 1];
        if l == self.levels.len() {
            let mut m = Mat::<f64>::from_fn(b.len(), 3, |r, c| b[r][c]);
            self.coarsest.solve_in_place(m.as_mut());
            for (i, x) in x.iter_mut().enumerate() {
                *x = [m[(i, 0)], m[(i, 1)], m[(i, 2)]];
            }
        } else {
            self.cycle_on(&level.matrix, &level.aggregate, l, b, x, scratch);
        }
    }

    /// One cycle on level `l` (matrix `a`, aggregates `aggregate` on level l + 1) from x = 0: forward
    /// Gauss-Seidel, the coarse correction (exact on the coarsest level, else the K-cycle's two Krylov steps),
    /// backward Gauss-Seidel.
    fn cycle_on(&self, a: &impl Rows, aggregate: &[u32], l: usize, b: &[Vec3], x: &mut [Vec3], scratch: &mut Scratch) {
        x.fill([0.0; 3]);
        for i in 0..a.len() {
            relax(a, i, b, x);
        }
        let mut next = std::mem::take(&mut scratch.work[l + 1]);
        next.b.fill([0.0; 3]);
        // Restrict the residual b − A x row by row (no buffer for it).
        for (i, &g) in aggregate.iter().enumerate() {
            let mut r = b[i];
            let d = a.row(i, |j, v| {
                for c in 0..3 {
                    r[c] -= v * x[j][c];
                }
            });
            let r = [0, 1, 2].map(|c| r[c] - d * x[i][c]);
            let slot = &mut next.b[g as usize];
            for c in 0..3 {
                slot[c] += r[c];
            }
        }
        if l + 1 == self.levels.len() {
            self.cycle(l + 1, &next.b, &mut next.x, scratch);
        } else {
            self.krylov(l + 1, &mut next, scratch);
        }
        for (i, &g) in aggregate.iter().enumerate() {
            let d = next.x[g as usize];
            for c in 0..3 {
                x[i][c] += d[c];
            }
        }
        scratch.work[l + 1] = next;
        for i in (0..a.len()).rev() {
            relax(a, i, b, x);
        }
    }

    /// Two flexible conjugate-gradient steps on A_l x = b (`work.b`, overwritten) from 0, each preconditioned
    /// by a cycle on level l, into `work.x`; one when that already reduces the residual to a quarter.
    fn krylov(&self, l: usize, work: &mut LevelScratch, scratch: &mut Scratch) {
        let a = &self.levels[l - 1].matrix;
        let LevelScratch { b, x, c, v } = work;
        self.cycle(l, b, c, scratch);
        apply(a, c, v);
        let (rho1, alpha1) = (dots(c, v), dots(c, b));
        let s1 = [0, 1, 2].map(|k| if rho1[k] > 0.0 { alpha1[k] / rho1[k] } else { 0.0 });
        let start = squared_norm(b);
        for (bi, vi) in b.iter_mut().zip(v.iter()) {
            for k in 0..3 {
                bi[k] -= s1[k] * vi[k];
            }
        }
        if squared_norm(b) <= 0.0625 * start {
            for (xi, ci) in x.iter_mut().zip(c.iter()) {
                *xi = [0, 1, 2].map(|k| s1[k] * ci[k]);
            }
            return;
        }
        // The second direction d in x's buffer (x is only written at the end, from c and d).
        let d = x;
        self.cycle(l, b, d, scratch);
        let (gamma, alpha2) = (dots(d, v), dots(d, b));
        // A d into v's buffer (v is spent).
        apply(a, d, v);
        let beta = dots(d, v);
        for k in 0..3 {
            let rho2 = if rho1[k] > 0.0 { beta[k] - gamma[k] * gamma[k] / rho1[k] } else { 0.0 };
            let (ca, cb) = if rho2 > 0.0 {
                (s1[k] - gamma[k] * alpha2[k] / (rho1[k] * rho2), alpha2[k] / rho2)
            } else {
                (s1[k], 0.0)
            };
            for i in 0..d.len() {
                d[i][k] = ca * c[i][k] + cb * d[i][k];
            }
        }
    }
}

/// Per level below the finest: its coarse problem's right-hand side and solution and the K-cycle's
/// directions.
struct Scratch {
    work: Vec<LevelScratch>,
}

#[derive(Default)]
struct LevelScratch {
    b: Vec<Vec3>,
    x: Vec<Vec3>,
    c: Vec<Vec3>,
    v: Vec<Vec3>,
}

impl Scratch {
    fn new(m: &Multilevel) -> Scratch {
        let zeros = |n, wanted: bool| if wanted { vec![[0.0; 3]; n] } else { Vec::new() };
        let depth = m.levels.len();
        let mut work = vec![LevelScratch::default()];
        for (k, level) in m.levels.iter().enumerate() {
            let (n, krylov) = (level.matrix.len(), k + 1 < depth);
            work.push(LevelScratch { b: zeros(n, true), x: zeros(n, true), c: zeros(n, krylov), v: zeros(n, krylov) });
        }
        Scratch { work }
    }
}

fn dots(a: &[Vec3], b: &[Vec3]) -> Vec3 {
    let mut s = [0.0; 3];
    for (a, b) in a.iter().zip(b) {
        for c in 0..3 {
            s[c] += a[c] * b[c];
        }
    }
    s
}

fn squared_norm(a: &[Vec3]) -> f64 {
    let d = dots(a, a);
    d[0] + d[1] + d[2]
}
