//! The free system's multilevel solve (issue 28): conjugate gradients preconditioned by an aggregation
//! K-cycle (Notay), warm-started from the last iterate, for surfaces whose Cholesky factor would not fit in memory
//! (the factor's fill grows faster than n: 445 MB for 650,000 free nodes; this hierarchy is ~1.4× the matrix).
//!
//! Coarsening: two rounds of pairwise matching per level (each node with its strongest unmatched neighbour,
//! in node order), piecewise-constant prolongation P, coarse matrix Pᵀ A P (plain sums over aggregates).
//! Smoothing: one forward Gauss-Seidel sweep before the coarse correction and one backward sweep after; the
//! coarse correction is two Krylov steps on the next level (the K-cycle, whose convergence does not decay with
//! depth as a plain V-cycle's does with piecewise-constant prolongation). The coarsest level is factorised.
//! The finest level's rows are read from the surface's own neighbour table (no copy of the matrix). The levels
//! below hold their off-diagonal entries and vectors as f32 (computed in f64): the preconditioner only has to
//! be a good approximation, the conjugate gradients around it stay in f64; each entry is rounded toward zero,
//! so every coarse matrix stays diagonally dominant (positive definite) as the exact one is.
//!
//! Parallel, and the same bits for any thread count: rows are cut into fixed chunks of [`CHUNK`]; a
//! Gauss-Seidel sweep runs the chunks colour by colour (chunks of one colour share no coupling, so they are
//! relaxed at once, each in row order: block-coloured Gauss-Seidel), the restriction sums each aggregate over
//! its members in node order, and every dot product sums per-chunk partial sums in chunk order.

use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{SparseColMat, SymbolicSparseColMat};
use faer::{Mat, Side};
use rayon::prelude::*;

type Vec3 = [f64; 3];

/// How a level's vectors are stored: f64 on the finest level, f32 below.
pub(crate) trait Real: Copy + Default + Send + Sync + 'static {
    fn get(self) -> f64;
    fn put(v: f64) -> Self;
}

impl Real for f64 {
    fn get(self) -> f64 {
        self
    }
    fn put(v: f64) -> f64 {
        v
    }
}

impl Real for f32 {
    fn get(self) -> f64 {
        self as f64
    }
    fn put(v: f64) -> f32 {
        v as f32
    }
}

fn load<T: Real>(v: [T; 3]) -> Vec3 {
    v.map(T::get)
}

fn store<T: Real>(v: Vec3) -> [T; 3] {
    v.map(T::put)
}

/// `v` as f32, its magnitude rounded down (a coarse matrix's off-diagonal entry: the rows stay diagonally
/// dominant).
fn toward_zero(v: f64) -> f32 {
    let f = v as f32;
    if (f as f64).abs() > v.abs() {
        f32::from_bits(f.to_bits() - 1)
    } else {
        f
    }
}

/// Levels are coarsened until at most this many nodes are left; that level is factorised.
const COARSEST: usize = 3_000;

/// A pair is only formed along a coupling at least this fraction of the node's strongest one.
const STRENGTH: f64 = 0.25;

/// Rows of one parallel task (fixed: the split does not change a sum or a sweep's order).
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
    /// The off-diagonal entries, in the order of `col` (f32, rounded toward zero).
    val: Vec<f32>,
}

impl Rows for Matrix {
    fn len(&self) -> usize {
        self.diag.len()
    }

    fn row(&self, i: usize, mut f: impl FnMut(usize, f64)) -> f64 {
        let range = self.start[i] as usize..self.start[i + 1] as usize;
        for (&j, &a) in self.col[range.clone()].iter().zip(&self.val[range]) {
            f(j as usize, a as f64);
        }
        self.diag[i]
    }
}

/// `out = A x`; returns xᵀ A x per column (per-chunk sums added in chunk order), which the conjugate-gradient
/// steps need next (one pass less over both vectors).
fn apply<T: Real>(a: &impl Rows, x: &[[T; 3]], out: &mut [[T; 3]]) -> Vec3 {
    let partial: Vec<Vec3> = out
        .par_chunks_mut(CHUNK)
        .enumerate()
        .map(|(chunk, out)| {
            let mut dot = [0.0; 3];
            for (k, o) in out.iter_mut().enumerate() {
                let i = chunk * CHUNK + k;
                let mut s = [0.0; 3];
                let d = a.row(i, |j, v| {
                    let xj = load(x[j]);
                    for c in 0..3 {
                        s[c] += v * xj[c];
                    }
                });
                let xi = load(x[i]);
                let ax: Vec3 = [0, 1, 2].map(|c| s[c] + d * xi[c]);
                *o = store(ax);
                let stored = load(*o);
                for c in 0..3 {
                    dot[c] += xi[c] * stored[c];
                }
            }
            dot
        })
        .collect();
    add_up(&partial)
}

/// A colouring of a level's row chunks (chunk k = rows k·CHUNK..): two chunks of one colour share no
/// coupling, so a Gauss-Seidel sweep may relax them at once.
struct Colouring {
    /// Chunks of each colour, increasing.
    chunks: Vec<Vec<u32>>,
    colour: Vec<u32>,
}

impl Colouring {
    /// Greedy, in chunk order: each chunk takes the first colour none of its coupled chunks has. A level in
    /// banded order (a mesh numbered ring by ring) needs two or three colours; one numbered at random would get
    /// a colour per chunk (a sequential sweep).
    fn new(a: &impl Rows) -> Colouring {
        let count = a.len().div_ceil(CHUNK);
        let coupled: Vec<Vec<u32>> = (0..count)
            .into_par_iter()
            .map(|k| {
                let (mut other, mut seen) = (Vec::new(), vec![false; count]);
                for i in k * CHUNK..((k + 1) * CHUNK).min(a.len()) {
                    a.row(i, |j, _| {
                        let c = j / CHUNK;
                        if c != k && !seen[c] {
                            seen[c] = true;
                            other.push(c as u32);
                        }
                    });
                }
                other
            })
            .collect();
        let mut colour = vec![u32::MAX; count];
        let mut chunks: Vec<Vec<u32>> = Vec::new();
        for k in 0..count {
            let c = (0u32..).find(|c| coupled[k].iter().all(|&o| colour[o as usize] != *c)).expect("a free colour");
            if c as usize == chunks.len() {
                chunks.push(Vec::new());
            }
            chunks[c as usize].push(k as u32);
            colour[k] = c;
        }
        Colouring { chunks, colour }
    }
}

/// `x` shared by the tasks of one colour: each writes only its own chunk's rows and reads rows of its own chunk
/// or of chunks of other colours, which no task writes meanwhile ([`sweep`] checks each read's chunk).
struct Shared<T>(*mut [T; 3]);

impl<T> Clone for Shared<T> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<T> Copy for Shared<T> {}

// SAFETY: see `sweep`: within one colour no row is written by one task and read or written by another.
unsafe impl<T: Real> Sync for Shared<T> {}
unsafe impl<T: Real> Send for Shared<T> {}

impl<T: Real> Shared<T> {
    /// # Safety
    /// `i` is in bounds and no other task writes row i meanwhile.
    unsafe fn read(self, i: usize) -> Vec3 {
        load(unsafe { self.0.add(i).read() })
    }

    /// # Safety
    /// `i` is in bounds and no other task reads or writes row i meanwhile.
    unsafe fn write(self, i: usize, v: Vec3) {
        unsafe { self.0.add(i).write(store(v)) }
    }
}

/// One Gauss-Seidel sweep over `A x = b`, forward (rows increasing) or backward (the exact reverse order:
/// colours and rows decreasing, so forward then backward is a symmetric smoother).
fn sweep<T: Real>(a: &impl Rows, colouring: &Colouring, b: &[[T; 3]], x: &mut [[T; 3]], backward: bool) {
    let n = a.len();
    assert!(b.len() == n && x.len() == n && colouring.colour.len() == n.div_ceil(CHUNK));
    let shared = Shared(x.as_mut_ptr());
    let colours: Vec<&Vec<u32>> = match backward {
        false => colouring.chunks.iter().collect(),
        true => colouring.chunks.iter().rev().collect(),
    };
    for chunks in colours {
        chunks.par_iter().for_each(|&k| {
            let k = k as usize;
            let mine = colouring.colour[k];
            let rows = k * CHUNK..((k + 1) * CHUNK).min(n);
            let relax = |i: usize| {
                let mut s = load(b[i]);
                let d = a.row(i, |j, v| {
                    let other = j / CHUNK;
                    assert!(
                        j < n && (other == k || colouring.colour[other] != mine),
                        "row {i} couples a chunk of its colour"
                    );
                    // SAFETY: j < n, and row j is this task's own or in a chunk of another colour, which no task
                    // writes during this colour's pass.
                    let xj = unsafe { shared.read(j) };
                    for c in 0..3 {
                        s[c] -= v * xj[c];
                    }
                });
                // SAFETY: i is in this task's chunk (i < n); no other task reads or writes it in this pass.
                unsafe { shared.write(i, s.map(|c| c / d)) };
            };
            match backward {
                false => rows.for_each(relax),
                true => rows.rev().for_each(relax),
            }
        });
    }
}

/// Members of each aggregate, in node order (CSR).
struct Members {
    start: Vec<u32>,
    node: Vec<u32>,
}

impl Members {
    fn new(aggregate: &[u32], count: usize) -> Members {
        let mut start = vec![0u32; count + 1];
        for &g in aggregate {
            start[g as usize + 1] += 1;
        }
        for k in 0..count {
            start[k + 1] += start[k];
        }
        let mut node = vec![0u32; aggregate.len()];
        let mut fill = start.clone();
        for (i, &g) in aggregate.iter().enumerate() {
            node[fill[g as usize] as usize] = i as u32;
            fill[g as usize] += 1;
        }
        Members { start, node }
    }

    fn of(&self, g: usize) -> &[u32] {
        &self.node[self.start[g] as usize..self.start[g + 1] as usize]
    }
}

/// The restriction of the residual b − A x: each aggregate's sum over its members, in node order (no fine
/// buffer for the residual).
fn restrict<S: Real>(a: &impl Rows, members: &Members, b: &[[S; 3]], x: &[[S; 3]], out: &mut [[f32; 3]]) {
    out.par_chunks_mut(CHUNK).enumerate().for_each(|(chunk, out)| {
        for (k, o) in out.iter_mut().enumerate() {
            let mut sum = [0.0; 3];
            for &i in members.of(chunk * CHUNK + k) {
                let i = i as usize;
                let mut r = load(b[i]);
                let d = a.row(i, |j, v| {
                    let xj = load(x[j]);
                    for c in 0..3 {
                        r[c] -= v * xj[c];
                    }
                });
                let xi = load(x[i]);
                for c in 0..3 {
                    sum[c] += r[c] - d * xi[c];
                }
            }
            *o = store(sum);
        }
    });
}

/// Pᵀ A P for the aggregation `aggregate` (node → aggregate, `count` aggregates): plain sums.
fn coarsened(a: &impl Rows, aggregate: &[u32], members: &Members) -> Matrix {
    let count = members.start.len() - 1;
    let mut m = Matrix { diag: Vec::with_capacity(count), start: vec![0], col: Vec::new(), val: Vec::new() };
    let mut row: Vec<(u32, f64)> = Vec::new();
    for big in 0..count {
        row.clear();
        let mut diag = 0.0;
        for &i in members.of(big) {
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
        m.val.extend(row.iter().map(|&(_, v)| toward_zero(v)));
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

/// Two rounds of [`pairs`]: each node's aggregate, the aggregates' members and the coarse matrix.
fn coarsen(a: &impl Rows) -> (Vec<u32>, Members, Matrix) {
    let (first, count) = pairs(a);
    let half = coarsened(a, &first, &Members::new(&first, count));
    let (second, count) = pairs(&half);
    drop(half);
    let aggregate: Vec<u32> = first.iter().map(|&g| second[g as usize]).collect();
    let members = Members::new(&aggregate, count);
    let coarse = coarsened(a, &aggregate, &members);
    (aggregate, members, coarse)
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

/// How a level passes to the next: each node's aggregate, each aggregate's members, the chunk colouring of
/// the level's own rows for its sweeps.
struct Transfer {
    aggregate: Vec<u32>,
    members: Members,
    colouring: Colouring,
}

/// A level below the finest: its matrix and (but on the coarsest) its transfer to the next.
struct Level {
    matrix: Matrix,
    transfer: Option<Transfer>,
}

/// The hierarchy below a finest level (whose rows the caller passes to [`Multilevel::solve`]).
pub(crate) struct Multilevel {
    /// From the finest level to level 1.
    transfer: Transfer,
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
        let (aggregate, members, mut matrix) = coarsen(fine);
        let transfer = Transfer { aggregate, members, colouring: Colouring::new(fine) };
        let mut levels = Vec::new();
        while matrix.len() > COARSEST {
            let (aggregate, members, coarse) = coarsen(&matrix);
            let stalled = 10 * coarse.len() > 8 * matrix.len();
            let colouring = Colouring::new(&matrix);
            levels.push(Level { matrix, transfer: Some(Transfer { aggregate, members, colouring }) });
            matrix = coarse;
            if stalled {
                break;
            }
        }
        let coarsest = factor(&matrix)?;
        levels.push(Level { matrix, transfer: None });
        Ok(Multilevel { transfer, levels, coarsest, iterations: 0.into() })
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
        let limit = TOLERANCE * TOLERANCE * squared_norm(b);
        let mut q = vec![[0.0; 3]; a.len()];
        apply(a, x, &mut q);
        let r = b;
        axpy(r, [-1.0; 3], &q);
        if squared_norm(r) <= limit {
            return;
        }
        let mut scratch = Scratch::new(self);
        self.cycle_on(a, &self.transfer, 0, r, &mut q, &mut scratch);
        let mut p = q.clone();
        let mut rz = dots(r, &q);
        let mut done = 0;
        for _ in 0..MAX_ITERATIONS {
            done += 1;
            let pq = apply(a, &p, &mut q);
            let alpha = [0, 1, 2].map(|c| if pq[c] > 0.0 { rz[c] / pq[c] } else { 0.0 });
            // x += α p and r −= α q, with ‖r‖² in the same pass.
            let partial: Vec<f64> = x
                .par_chunks_mut(CHUNK)
                .zip(r.par_chunks_mut(CHUNK))
                .zip(p.par_chunks(CHUNK).zip(q.par_chunks(CHUNK)))
                .map(|((x, r), (p, q))| {
                    let mut s = 0.0;
                    for i in 0..x.len() {
                        for c in 0..3 {
                            x[i][c] += alpha[c] * p[i][c];
                            r[i][c] -= alpha[c] * q[i][c];
                            s += r[i][c] * r[i][c];
                        }
                    }
                    s
                })
                .collect();
            if partial.iter().sum::<f64>() <= limit {
                break;
            }
            let z = &mut q;
            self.cycle_on(a, &self.transfer, 0, r, z, &mut scratch);
            let next = dots(r, z);
            let beta = [0, 1, 2].map(|c| if rz[c] > 0.0 { next[c] / rz[c] } else { 0.0 });
            rz = next;
            p.par_chunks_mut(CHUNK).zip(z.par_chunks(CHUNK)).for_each(|(p, z)| {
                for (p, z) in p.iter_mut().zip(z) {
                    *p = [0, 1, 2].map(|c| z[c] + beta[c] * p[c]);
                }
            });
        }
        self.iterations.fetch_add(done, std::sync::atomic::Ordering::Relaxed);
    }

    /// One cycle on level l ≥ 1: x ≈ A_l⁻¹ b.
    fn cycle(&self, l: usize, b: &[[f32; 3]], x: &mut [[f32; 3]], scratch: &mut Scratch) {
        let level = &self.levels[l - 1];
        match &level.transfer {
            None => {
                let mut m = Mat::<f64>::from_fn(b.len(), 3, |r, c| b[r][c] as f64);
                self.coarsest.solve_in_place(m.as_mut());
                for (i, x) in x.iter_mut().enumerate() {
                    *x = store([m[(i, 0)], m[(i, 1)], m[(i, 2)]]);
                }
            }
            Some(transfer) => self.cycle_on(&level.matrix, transfer, l, b, x, scratch),
        }
    }

    /// One cycle on level `l` (matrix `a`, `transfer` to level l + 1) from x = 0: forward Gauss-Seidel, the
    /// coarse correction (exact on the coarsest level, else the K-cycle's two Krylov steps), backward
    /// Gauss-Seidel.
    fn cycle_on<S: Real>(
        &self,
        a: &impl Rows,
        transfer: &Transfer,
        l: usize,
        b: &[[S; 3]],
        x: &mut [[S; 3]],
        scratch: &mut Scratch,
    ) {
        x.par_iter_mut().for_each(|x| *x = Default::default());
        sweep(a, &transfer.colouring, b, x, false);
        let mut next = std::mem::take(&mut scratch.work[l + 1]);
        restrict(a, &transfer.members, b, x, &mut next.b);
        if l + 1 == self.levels.len() {
            self.cycle(l + 1, &next.b, &mut next.x, scratch);
        } else {
            self.krylov(l + 1, &mut next, scratch);
        }
        let correction = &next.x;
        x.par_chunks_mut(CHUNK).zip(transfer.aggregate.par_chunks(CHUNK)).for_each(|(x, aggregate)| {
            for (x, &g) in x.iter_mut().zip(aggregate) {
                let (d, v) = (load(correction[g as usize]), load(*x));
                *x = store([0, 1, 2].map(|c| v[c] + d[c]));
            }
        });
        scratch.work[l + 1] = next;
        sweep(a, &transfer.colouring, b, x, true);
    }

    /// Two flexible conjugate-gradient steps on A_l x = b (`work.b`, overwritten) from 0, each preconditioned
    /// by a cycle on level l, into `work.x`; one when that already reduces the residual to a quarter.
    fn krylov(&self, l: usize, work: &mut LevelScratch, scratch: &mut Scratch) {
        let a = &self.levels[l - 1].matrix;
        let LevelScratch { b, x, c, v } = work;
        self.cycle(l, b, c, scratch);
        let (rho1, alpha1) = (apply(a, c, v), dots(c, b));
        let s1 = [0, 1, 2].map(|k| if rho1[k] > 0.0 { alpha1[k] / rho1[k] } else { 0.0 });
        let start = squared_norm(b);
        axpy(b, s1.map(|s| -s), v);
        if squared_norm(b) <= 0.0625 * start {
            x.par_chunks_mut(CHUNK).zip(c.par_chunks(CHUNK)).for_each(|(x, c)| {
                for (x, c) in x.iter_mut().zip(c) {
                    *x = store([0, 1, 2].map(|k| s1[k] * c[k] as f64));
                }
            });
            return;
        }
        // The second direction d in x's buffer (x is only written at the end, from c and d).
        let d = x;
        self.cycle(l, b, d, scratch);
        let (gamma, alpha2) = (dots(d, v), dots(d, b));
        // A d into v's buffer (v is spent).
        let beta = apply(a, d, v);
        let (mut ca, mut cb) = ([0.0; 3], [0.0; 3]);
        for k in 0..3 {
            let rho2 = if rho1[k] > 0.0 { beta[k] - gamma[k] * gamma[k] / rho1[k] } else { 0.0 };
            (ca[k], cb[k]) = if rho2 > 0.0 {
                (s1[k] - gamma[k] * alpha2[k] / (rho1[k] * rho2), alpha2[k] / rho2)
            } else {
                (s1[k], 0.0)
            };
        }
        d.par_chunks_mut(CHUNK).zip(c.par_chunks(CHUNK)).for_each(|(d, c)| {
            for (d, c) in d.iter_mut().zip(c) {
                *d = store([0, 1, 2].map(|k| ca[k] * c[k] as f64 + cb[k] * d[k] as f64));
            }
        });
    }
}

/// Per level below the finest: its coarse problem's right-hand side and solution and the K-cycle's
/// directions.
struct Scratch {
    work: Vec<LevelScratch>,
}

#[derive(Default)]
struct LevelScratch {
    b: Vec<[f32; 3]>,
    x: Vec<[f32; 3]>,
    c: Vec<[f32; 3]>,
    v: Vec<[f32; 3]>,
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

/// `y += s x` (per column).
fn axpy<T: Real>(y: &mut [[T; 3]], s: Vec3, x: &[[T; 3]]) {
    y.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK)).for_each(|(y, x)| {
        for (y, x) in y.iter_mut().zip(x) {
            let (v, u) = (load(*y), load(*x));
            *y = store([0, 1, 2].map(|c| v[c] + s[c] * u[c]));
        }
    });
}

/// Per column Σ a_i b_i: per-chunk sums, added in chunk order.
fn dots<T: Real>(a: &[[T; 3]], b: &[[T; 3]]) -> Vec3 {
    let partial: Vec<Vec3> = a
        .par_chunks(CHUNK)
        .zip(b.par_chunks(CHUNK))
        .map(|(a, b)| {
            let mut s = [0.0; 3];
            for (a, b) in a.iter().zip(b) {
                let (a, b) = (load(*a), load(*b));
                for c in 0..3 {
                    s[c] += a[c] * b[c];
                }
            }
            s
        })
        .collect();
    add_up(&partial)
}

/// Per-chunk partial sums added in chunk order.
fn add_up(partial: &[Vec3]) -> Vec3 {
    partial.iter().fold([0.0; 3], |s, p| [s[0] + p[0], s[1] + p[1], s[2] + p[2]])
}

fn squared_norm<T: Real>(a: &[[T; 3]]) -> f64 {
    let d = dots(a, a);
    d[0] + d[1] + d[2]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The 5-point Laplacian of a `side` × `side` grid with the nodes outside it held at 0 (diagonal 4 everywhere),
    /// node k of the grid numbered `order(k)`.
    fn grid(side: usize, order: impl Fn(usize) -> usize) -> Matrix {
        let n = side * side;
        let mut inverse = vec![0; n];
        for k in 0..n {
            inverse[order(k)] = k;
        }
        let mut m = Matrix { diag: vec![4.0; n], start: vec![0], col: Vec::new(), val: Vec::new() };
        for &k in &inverse {
            let (r, c) = (k / side, k % side);
            let mut row: Vec<u32> =
                [(r > 0, k.wrapping_sub(side)), (r + 1 < side, k + side), (c > 0, k.wrapping_sub(1))]
                    .into_iter()
                    .chain([(c + 1 < side, k + 1)])
                    .filter(|&(inside, _)| inside)
                    .map(|(_, j)| order(j) as u32)
                    .collect();
            row.sort_unstable();
            m.val.extend(row.iter().map(|_| -1.0f32));
            m.col.extend(row);
            m.start.push(m.col.len() as u32);
        }
        m
    }

    /// A numbering of `n` nodes that scatters neighbours over the whole range.
    fn scrambled(n: usize) -> impl Fn(usize) -> usize {
        move |k| (k * 7_919) % n
    }

    #[test]
    fn coloured_chunks_share_no_coupling() {
        let side = 130; // 16,900 nodes: five chunks
        for (m, banded) in [(grid(side, |k| k), true), (grid(side, scrambled(side * side)), false)] {
            let colouring = Colouring::new(&m);
            for i in 0..m.len() {
                m.row(i, |j, _| {
                    let (a, b) = (i / CHUNK, j / CHUNK);
                    assert!(a == b || colouring.colour[a] != colouring.colour[b], "rows {i} and {j}");
                });
            }
            let chunks = m.len().div_ceil(CHUNK);
            assert_eq!(colouring.chunks.iter().map(Vec::len).sum::<usize>(), chunks);
            // Row order: neighbours are at most a grid row apart, so chunks alternate between two colours;
            // scrambled, every chunk couples every other one.
            assert_eq!(colouring.chunks.len(), if banded { 2 } else { chunks });
        }
    }

    #[test]
    fn solves_to_the_tolerance_with_the_same_bits_for_any_thread_count() {
        let side = 150;
        for m in [grid(side, |k| k), grid(side, scrambled(side * side))] {
            let hierarchy = Multilevel::new(&m).unwrap();
            assert!(hierarchy.depth() >= 3);
            let b: Vec<Vec3> =
                (0..m.len()).map(|i| [1.0, (i % 7) as f64 - 3.0, ((i * 31) % 101) as f64 / 50.0 - 1.0]).collect();
            let solve = |threads: usize| {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                let (mut rhs, mut x) = (b.clone(), vec![[0.0; 3]; m.len()]);
                pool.install(|| hierarchy.solve(&m, &mut rhs, &mut x));
                x
            };
            let x = solve(1);
            assert!(x.iter().zip(&solve(2)).all(|(a, b)| a.map(f64::to_bits) == b.map(f64::to_bits)));
            let mut ax = vec![[0.0; 3]; m.len()];
            apply(&m, &x, &mut ax);
            let residual: f64 =
                ax.iter().zip(&b).map(|(a, b)| (0..3).map(|c| (a[c] - b[c]).powi(2)).sum::<f64>()).sum();
            assert!(residual <= TOLERANCE * TOLERANCE * squared_norm(&b), "{residual}");
        }
    }

    #[test]
    fn coarse_entries_round_toward_zero() {
        for v in [-1.0, -0.1, -1.0 / 3.0, -2.0f64.sqrt(), -1e-30, 0.0, 1e-3 / 7.0] {
            let f = toward_zero(v) as f64;
            assert!(f.abs() <= v.abs() && (f - v).abs() <= v.abs() * 1.2e-7, "{v} → {f}");
        }
    }
}
