//! Harmonic extension over a triangle mesh: values given at some vertices, spread to the others so that they
//! minimise the Dirichlet energy Σ_f A_f |∇u|² of the piecewise-linear field (cotangent Laplacian, Δu = 0 at
//! every free vertex). `nsdp deform --exact-handles` uses it to carry the network's residual at the handles
//! onto the rest of the mesh, so the handles land exactly and the correction fades smoothly between them.

use rayon::prelude::*;

use crate::mesh::{dot, norm};
use crate::{Mesh, Point3};

/// Relative residual at which the conjugate-gradient solve stops (per coordinate, ‖r‖ ≤ TOL·‖b‖): well
/// below f32 output precision on the meshes tried (within 1e-6 of igl's direct solve on 93k vertices).
const TOLERANCE: f64 = 1e-8;

/// Rows per parallel task, and per partial sum of a dot product (fixed, so sums do not depend on threads).
const CHUNK: usize = 4096;

type Vec3 = [f64; 3];

/// The result of [`harmonic_extension`].
#[derive(Debug, Clone)]
pub struct Extension {
    /// One value per mesh vertex: the given value at fixed vertices; the harmonic interpolant at free vertices
    /// of a connected component that holds a fixed vertex; zero elsewhere.
    pub values: Vec<Point3>,
    /// Conjugate-gradient iterations used (until the last of the three coordinates converged).
    pub iterations: usize,
    /// Whether every coordinate reached the tolerance within the iteration limit.
    pub converged: bool,
}

/// Harmonic extension of `fixed` (one entry per vertex, `Some` = prescribed) over `mesh`.
///
/// The system is the cotangent Laplacian restricted to the free vertices, solved by conjugate gradients in
/// f64 with a multigrid preconditioner; it is positive definite because only components with a fixed vertex take part.
/// Triangles of (numerically) zero area carry no energy and are skipped. Deterministic: serial sums in a
/// fixed order.
///
/// # Panics
/// If `fixed.len() != mesh.vertices.len()` (a caller bug, not an input error).
pub fn harmonic_extension(mesh: &Mesh, fixed: &[Option<Point3>]) -> Extension {
    let n = mesh.vertices.len();
    assert_eq!(fixed.len(), n, "one entry per vertex");
    let mut values: Vec<Point3> = fixed.iter().map(|f| f.unwrap_or([0.0; 3])).collect();
    let solve = free_vertices_to_solve(mesh, fixed);
    if solve.is_empty() {
        return Extension { values, iterations: 0, converged: true };
    }
    let mut unknown = vec![usize::MAX; n];
    for (k, &v) in solve.iter().enumerate() {
        unknown[v] = k;
    }
    let laplacian = Laplacian::new(mesh, &unknown, solve.len());
    // b_i = Σ_{j fixed} w_ij x_j (the fixed neighbours moved to the right-hand side).
    let mut b = vec![[0.0f64; 3]; solve.len()];
    for &(i, j, w) in &laplacian.to_fixed {
        let x = fixed[j].map_or([0.0; 3], |p| p.map(f64::from));
        for c in 0..3 {
            b[i][c] += w * x[c];
        }
    }
    let (x, iterations, converged) = laplacian.solve(&b);
    for (k, &v) in solve.iter().enumerate() {
        values[v] = x[k].map(|c| c as f32);
    }
    Extension { values, iterations, converged }
}

/// Free vertices (in index order) whose connected component (through faces) holds a fixed vertex.
fn free_vertices_to_solve(mesh: &Mesh, fixed: &[Option<Point3>]) -> Vec<usize> {
    let n = mesh.vertices.len();
    let mut parent: Vec<usize> = (0..n).collect();
    fn root(parent: &mut [usize], mut v: usize) -> usize {
        while parent[v] != v {
            parent[v] = parent[parent[v]];
            v = parent[v];
        }
        v
    }
    for f in &mesh.faces {
        for e in 0..3 {
            let (a, b) = (root(&mut parent, f[e] as usize), root(&mut parent, f[(e + 1) % 3] as usize));
            if a != b {
                parent[a.max(b)] = a.min(b);
            }
        }
    }
    let mut anchored = vec![false; n];
    for (v, f) in fixed.iter().enumerate() {
        if f.is_some() {
            let r = root(&mut parent, v);
            anchored[r] = true;
        }
    }
    let mut in_face = vec![false; n];
    for f in &mesh.faces {
        for &v in f {
            in_face[v as usize] = true;
        }
    }
    (0..n).filter(|&v| fixed[v].is_none() && in_face[v] && anchored[root(&mut parent, v)]).collect()
}

/// The cotangent Laplacian restricted to the unknowns, plus the couplings to fixed vertices.
struct Laplacian {
    matrix: Csr,
    /// (unknown i, fixed vertex j, w_ij).
    to_fixed: Vec<(usize, usize, f64)>,
}

/// A symmetric matrix A = D − W: positive diagonal D, off-diagonal couplings W in CSR form (columns sorted).
struct Csr {
    diagonal: Vec<f64>,
    row_start: Vec<usize>,
    columns: Vec<usize>,
    weights: Vec<f64>,
}

impl Laplacian {
    fn new(mesh: &Mesh, unknown: &[usize], m: usize) -> Laplacian {
        let p = |v: u32| mesh.vertices[v as usize].map(f64::from);
        // Edge weights (cot α + cot β) / 2, accumulated per ordered pair of an unknown row.
        let mut entries: Vec<(usize, usize, f64)> = Vec::with_capacity(mesh.faces.len() * 6);
        let mut diagonal = vec![0.0f64; m];
        for f in &mesh.faces {
            let x = [p(f[0]), p(f[1]), p(f[2])];
            let double_area = norm(mesh.face_cross(f));
            let scale = dot(sub(x[1], x[0]), sub(x[1], x[0])) + dot(sub(x[2], x[0]), sub(x[2], x[0]));
            if double_area.is_nan() || double_area <= 1e-12 * scale {
                continue; // degenerate: no well-defined gradient, no energy
            }
            for k in 0..3 {
                // The angle at corner k is opposite the edge (k+1, k+2).
                let (i, j) = (f[(k + 1) % 3] as usize, f[(k + 2) % 3] as usize);
                let cot = dot(sub(x[(k + 1) % 3], x[k]), sub(x[(k + 2) % 3], x[k])) / double_area;
                let w = 0.5 * cot;
                for (a, b) in [(i, j), (j, i)] {
                    let row = unknown[a];
                    if row == usize::MAX {
                        continue;
                    }
                    diagonal[row] += w;
                    entries.push((row, b, w));
                }
            }
        }
        let (mut inner, mut to_fixed) = (Vec::with_capacity(entries.len()), Vec::new());
        for (row, col, w) in entries {
            match unknown[col] {
                usize::MAX => to_fixed.push((row, col, w)),
                c => inner.push((row, c, w)),
            }
        }
        Laplacian { matrix: Csr::from_entries(diagonal, inner), to_fixed }
    }

    /// Conjugate gradients preconditioned by one multigrid V-cycle, from zero, one independent recurrence
    /// per coordinate sharing each product with the matrix: (x, iterations, converged).
    fn solve(&self, b: &[Vec3]) -> (Vec<Vec3>, usize, bool) {
        let a = &self.matrix;
        let m = b.len();
        let multigrid = Multigrid::new(a);
        let mut x = vec![[0.0; 3]; m];
        let b_norm = dot3(b, b).map(f64::sqrt);
        let mut r = b.to_vec();
        let mut z = vec![[0.0; 3]; m];
        multigrid.precondition(&r, &mut z);
        let mut p = z.clone();
        let mut q = vec![[0.0; 3]; m];
        let mut rz = dot3(&r, &z);
        // A coordinate is done once its residual is below tolerance (or its right-hand side is zero); its
        // step sizes are then zero, so it no longer changes.
        let mut done = [0, 1, 2].map(|c| b_norm[c] == 0.0);
        let limit = 2 * m + 100;
        let mut iteration = 0;
        while !done.iter().all(|&d| d) {
            if iteration == limit {
                return (x, limit, false);
            }
            iteration += 1;
            a.apply(&p, &mut q);
            let pq = dot3(&p, &q);
            let mut alpha = [0.0; 3];
            for c in 0..3 {
                if !done[c] {
                    if pq[c].is_nan() || pq[c] <= 0.0 {
                        return (x, iteration, false);
                    }
                    alpha[c] = rz[c] / pq[c];
                }
            }
            x.par_iter_mut().zip(&mut r).zip(p.par_iter().zip(&q)).for_each(|((x, r), (p, q))| {
                for c in 0..3 {
                    x[c] += alpha[c] * p[c];
                    r[c] -= alpha[c] * q[c];
                }
            });
            let rr = dot3(&r, &r);
            for c in 0..3 {
                done[c] |= rr[c].sqrt() <= TOLERANCE * b_norm[c];
            }
            multigrid.precondition(&r, &mut z);
            let rz_next = dot3(&r, &z);
            let beta = [0, 1, 2].map(|c| if done[c] { 0.0 } else { rz_next[c] / rz[c] });
            let step = done.map(|d| if d { 0.0 } else { 1.0 });
            rz = rz_next;
            p.par_iter_mut().zip(&z).for_each(|(p, z)| {
                for c in 0..3 {
                    p[c] = step[c] * (z[c] + beta[c] * p[c]);
                }
            });
        }
        (x, iteration, true)
    }
}

impl Csr {
    /// From the diagonal and (row, column, w) couplings in any order; repeated pairs are summed in order.
    fn from_entries(diagonal: Vec<f64>, mut entries: Vec<(usize, usize, f64)>) -> Csr {
        let m = diagonal.len();
        entries.sort_by_key(|e| (e.0, e.1)); // stable: repeated pairs sum in a fixed order
        let mut row_start = vec![0usize; m + 1];
        let (mut columns, mut weights) = (Vec::new(), Vec::<f64>::new());
        let mut last = None;
        for (row, col, w) in entries {
            if last == Some((row, col)) {
                *weights.last_mut().expect("a previous entry") += w;
            } else {
                columns.push(col);
                weights.push(w);
                last = Some((row, col));
            }
            row_start[row + 1] = columns.len();
        }
        for r in 0..m {
            row_start[r + 1] = row_start[r + 1].max(row_start[r]);
        }
        Csr { diagonal, row_start, columns, weights }
    }

    fn len(&self) -> usize {
        self.diagonal.len()
    }

    /// y = A x, three coordinates per pass, row-parallel.
    fn apply(&self, x: &[Vec3], y: &mut [Vec3]) {
        y.par_chunks_mut(CHUNK).enumerate().for_each(|(chunk, rows)| {
            for (r, yi) in rows.iter_mut().enumerate() {
                *yi = self.row_product(chunk * CHUNK + r, x);
            }
        });
    }

    fn row_product(&self, i: usize, x: &[Vec3]) -> Vec3 {
        let d = self.diagonal[i];
        let mut s = [d * x[i][0], d * x[i][1], d * x[i][2]];
        for k in self.row_start[i]..self.row_start[i + 1] {
            let (w, xj) = (self.weights[k], x[self.columns[k]]);
            for c in 0..3 {
                s[c] -= w * xj[c];
            }
        }
        s
    }

    /// One Gauss-Seidel update of row i of A x = b, in place.
    fn relax(&self, i: usize, b: &[Vec3], x: &mut [Vec3]) {
        let mut s = b[i];
        for k in self.row_start[i]..self.row_start[i + 1] {
            let (w, xj) = (self.weights[k], x[self.columns[k]]);
            for c in 0..3 {
                s[c] += w * xj[c];
            }
        }
        x[i] = s.map(|v| v / self.diagonal[i]);
    }
}

/// Unknowns at which the coarsest level is solved directly (dense Cholesky).
const COARSEST: usize = 400;

/// An aggregation multigrid hierarchy: each level groups every unknown with its still-free neighbours
/// (greedy, in index order), the coarse matrix is the Galerkin product Pᵀ A P of the piecewise-constant
/// prolongation P. As a preconditioner: one symmetric V-cycle (forward Gauss-Seidel before the coarse
/// correction, backward after). On the fox upsampled to 93k / 373k vertices (shared 2-core machine): 184 /
/// 285 iterations and 1.6 / 11.6 s per deformation, against 2,570 / 5,208 iterations and 5.9 / 66.9 s with
/// Jacobi (whose iterations grow as √n); the network itself takes 0.8 s at 373k vertices.
struct Multigrid<'a> {
    fine: &'a Csr,
    /// Per coarser level: the fine-to-coarse map of the level above and the coarse matrix.
    coarse: Vec<(Vec<usize>, Csr)>,
    /// Lower-triangular Cholesky factor of the coarsest matrix, row-major.
    cholesky: Vec<f64>,
}

impl<'a> Multigrid<'a> {
    fn new(fine: &'a Csr) -> Multigrid<'a> {
        let mut coarse: Vec<(Vec<usize>, Csr)> = Vec::new();
        loop {
            let top = coarse.last().map_or(fine, |(_, a)| a);
            if top.len() <= COARSEST {
                break;
            }
            let (map, n) = aggregate(top);
            if n * 10 > top.len() * 9 {
                break; // no longer coarsening (a dense little graph): solve this level directly
            }
            let next = galerkin(top, &map, n);
            coarse.push((map, next));
        }
        let last = coarse.last().map_or(fine, |(_, a)| a);
        let cholesky = if last.len() <= 4 * COARSEST { dense_cholesky(last) } else { Vec::new() };
        Multigrid { fine, coarse, cholesky }
    }

    fn precondition(&self, r: &[Vec3], z: &mut [Vec3]) {
        self.cycle(0, r, z);
    }

    /// z ≈ A_level⁻¹ r.
    fn cycle(&self, level: usize, r: &[Vec3], z: &mut [Vec3]) {
        let a = if level == 0 { self.fine } else { &self.coarse[level - 1].1 };
        z.iter_mut().for_each(|v| *v = [0.0; 3]);
        if level == self.coarse.len() && !self.cholesky.is_empty() {
            cholesky_solve(&self.cholesky, r, z);
            return;
        }
        let n = a.len();
        for i in 0..n {
            a.relax(i, r, z);
        }
        if level < self.coarse.len() {
            let (map, coarse) = &self.coarse[level];
            let mut rc = vec![[0.0; 3]; coarse.len()];
            for i in 0..n {
                let res = a.row_product(i, z);
                for c in 0..3 {
                    rc[map[i]][c] += r[i][c] - res[c];
                }
            }
            let mut zc = vec![[0.0; 3]; coarse.len()];
            self.cycle(level + 1, &rc, &mut zc);
            for i in 0..n {
                for c in 0..3 {
                    z[i][c] += zc[map[i]][c];
                }
            }
        }
        for i in (0..n).rev() {
            a.relax(i, r, z);
        }
    }
}

/// Greedy aggregation: (fine → aggregate map, number of aggregates).
fn aggregate(a: &Csr) -> (Vec<usize>, usize) {
    let n = a.len();
    let mut map = vec![usize::MAX; n];
    let mut count = 0;
    for i in 0..n {
        if map[i] != usize::MAX {
            continue;
        }
        let neighbours = &a.columns[a.row_start[i]..a.row_start[i + 1]];
        if neighbours.iter().all(|&j| map[j] != usize::MAX) && !neighbours.is_empty() {
            continue; // every neighbour is taken: joins one of them below
        }
        map[i] = count;
        for &j in neighbours {
            if map[j] == usize::MAX {
                map[j] = count;
            }
        }
        count += 1;
    }
    for i in 0..n {
        if map[i] == usize::MAX {
            map[i] = map[a.columns[a.row_start[i]]];
        }
    }
    (map, count)
}

/// Pᵀ A P for the piecewise-constant P of `map`, as diagonal + couplings.
fn galerkin(a: &Csr, map: &[usize], n: usize) -> Csr {
    let mut diagonal = vec![0.0; n];
    let mut entries = Vec::new();
    for i in 0..a.len() {
        let ci = map[i];
        diagonal[ci] += a.diagonal[i];
        for k in a.row_start[i]..a.row_start[i + 1] {
            let cj = map[a.columns[k]];
            if cj == ci {
                diagonal[ci] -= a.weights[k];
            } else {
                entries.push((ci, cj, a.weights[k]));
            }
        }
    }
    Csr::from_entries(diagonal, entries)
}

fn dense_cholesky(a: &Csr) -> Vec<f64> {
    let n = a.len();
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        l[i * n + i] = a.diagonal[i];
        for k in a.row_start[i]..a.row_start[i + 1] {
            l[i * n + a.columns[k]] -= a.weights[k];
        }
    }
    for j in 0..n {
        let mut d = l[j * n + j];
        for k in 0..j {
            d -= l[j * n + k] * l[j * n + k];
        }
        if d.is_nan() || d <= 0.0 {
            return Vec::new(); // not positive definite in floating point: fall back to relaxation
        }
        let d = d.sqrt();
        l[j * n + j] = d;
        for i in j + 1..n {
            let mut s = l[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            l[i * n + j] = s / d;
        }
    }
    l
}

fn cholesky_solve(l: &[f64], b: &[Vec3], x: &mut [Vec3]) {
    let n = b.len();
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            for c in 0..3 {
                s[c] -= l[i * n + k] * x[k][c];
            }
        }
        x[i] = s.map(|v| v / l[i * n + i]);
    }
    for i in (0..n).rev() {
        let mut s = x[i];
        for k in i + 1..n {
            for c in 0..3 {
                s[c] -= l[k * n + i] * x[k][c];
            }
        }
        x[i] = s.map(|v| v / l[i * n + i]);
    }
}

/// Per coordinate Σ_i a_i·b_i, summed in fixed chunks (then in chunk order), so the result does not depend
/// on the thread count.
fn dot3(a: &[Vec3], b: &[Vec3]) -> Vec3 {
    let partial: Vec<Vec3> = a
        .par_chunks(CHUNK)
        .zip(b.par_chunks(CHUNK))
        .map(|(a, b)| {
            let mut s = [0.0; 3];
            for (a, b) in a.iter().zip(b) {
                for c in 0..3 {
                    s[c] += a[c] * b[c];
                }
            }
            s
        })
        .collect();
    partial.iter().fold([0.0; 3], |s, p| [s[0] + p[0], s[1] + p[1], s[2] + p[2]])
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A flat (n+1)×(n+1) grid of unit squares in the xy-plane, two triangles each.
    fn grid(n: usize) -> Mesh {
        let mut vertices = Vec::new();
        for j in 0..=n {
            for i in 0..=n {
                vertices.push([i as f32, j as f32, 0.0]);
            }
        }
        let id = |i: usize, j: usize| (j * (n + 1) + i) as u32;
        let mut faces = Vec::new();
        for j in 0..n {
            for i in 0..n {
                faces.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                faces.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        Mesh { vertices, faces }
    }

    #[test]
    fn linear_boundary_values_extend_to_the_same_linear_field() {
        // A linear function is harmonic, so fixing it on the boundary reproduces it inside: directly (the
        // coarsest level) on the small grid, through the multigrid hierarchy on the large one.
        for n in [8, 90] {
            linear_field_is_reproduced(n);
        }
    }

    fn linear_field_is_reproduced(n: usize) {
        let mesh = grid(n);
        let f = |p: Point3| [2.0 * p[0] - p[1] + 1.0, 0.5 * p[1], -p[0]];
        let fixed: Vec<Option<Point3>> = mesh
            .vertices
            .iter()
            .map(|&p| {
                let boundary = p[0] == 0.0 || p[1] == 0.0 || p[0] == n as f32 || p[1] == n as f32;
                boundary.then(|| f(p))
            })
            .collect();
        let ext = harmonic_extension(&mesh, &fixed);
        assert!(ext.converged);
        for (p, v) in mesh.vertices.iter().zip(&ext.values) {
            let want = f(*p);
            for c in 0..3 {
                assert!((v[c] - want[c]).abs() < 1e-4, "n {n}, {p:?}: {v:?} vs {want:?}");
            }
        }
    }

    #[test]
    fn fixed_vertices_keep_their_values_and_free_values_stay_within_their_range() {
        let mesh = grid(6);
        let mut fixed = vec![None; mesh.vertices.len()];
        fixed[0] = Some([1.0, 0.0, 0.0]);
        fixed[48] = Some([0.0, 0.0, 3.0]);
        let ext = harmonic_extension(&mesh, &fixed);
        assert_eq!(ext.values[0], [1.0, 0.0, 0.0]);
        assert_eq!(ext.values[48], [0.0, 0.0, 3.0]);
        for v in &ext.values {
            assert!((-1e-5..=1.0 + 1e-5).contains(&v[0]) && (-1e-5..=3.0 + 1e-5).contains(&v[2]), "{v:?}");
        }
    }

    #[test]
    fn components_without_a_fixed_vertex_get_zero() {
        let a = grid(2);
        let mut mesh = a.clone();
        let offset = a.vertices.len() as u32;
        mesh.vertices.extend(a.vertices.iter().map(|p| [p[0] + 10.0, p[1], p[2]]));
        mesh.faces.extend(a.faces.iter().map(|f| f.map(|v| v + offset)));
        mesh.vertices.push([50.0, 0.0, 0.0]); // in no face
        let mut fixed = vec![None; mesh.vertices.len()];
        fixed[0] = Some([1.0, 1.0, 1.0]);
        let ext = harmonic_extension(&mesh, &fixed);
        assert!(ext.values[..a.vertices.len()].iter().all(|v| (v[0] - 1.0).abs() < 1e-5));
        assert!(ext.values[a.vertices.len()..].iter().all(|v| *v == [0.0; 3]));
    }
}
