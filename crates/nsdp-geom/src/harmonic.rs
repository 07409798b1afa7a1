//! Harmonic extension over a triangle mesh: values given at some vertices, spread to the others so that they
//! minimise the Dirichlet energy Σ_f A_f |∇u|² of the piecewise-linear field (cotangent Laplacian, Δu = 0 at
//! every free vertex). `nsdp deform --exact-handles` uses it to carry the network's residual at the handles
//! onto the rest of the mesh, so the handles land exactly and the correction fades smoothly between them.

use crate::{Mesh, Point3};

/// Relative residual at which the conjugate-gradient solve stops (per coordinate, ‖r‖ ≤ TOL·‖b‖).
const TOLERANCE: f64 = 1e-10;

/// The result of [`harmonic_extension`].
#[derive(Debug, Clone)]
pub struct Extension {
    /// One value per mesh vertex: the given value at fixed vertices; the harmonic interpolant at free vertices
    /// of a connected component that holds a fixed vertex; zero elsewhere.
    pub values: Vec<Point3>,
    /// Conjugate-gradient iterations used (the largest over the three coordinates).
    pub iterations: usize,
    /// Whether every coordinate reached the tolerance within the iteration limit.
    pub converged: bool,
}

/// Harmonic extension of `fixed` (one entry per vertex, `Some` = prescribed) over `mesh`.
///
/// The system is the cotangent Laplacian restricted to the free vertices, solved by Jacobi-preconditioned
/// conjugate gradients in f64; it is positive definite because only components with a fixed vertex take part.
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
    let mut iterations = 0;
    let mut converged = true;
    for c in 0..3 {
        // b_i = Σ_{j fixed} w_ij x_j (the fixed neighbours moved to the right-hand side).
        let mut b = vec![0.0f64; solve.len()];
        for &(i, j, w) in &laplacian.to_fixed {
            b[i] += w * fixed[j].map_or(0.0, |p| p[c] as f64);
        }
        let (x, iters, ok) = laplacian.solve(&b);
        iterations = iterations.max(iters);
        converged &= ok;
        for (k, &v) in solve.iter().enumerate() {
            values[v][c] = x[k] as f32;
        }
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

/// The cotangent Laplacian restricted to the unknowns, in CSR form, plus the couplings to fixed vertices.
struct Laplacian {
    diagonal: Vec<f64>,
    row_start: Vec<usize>,
    columns: Vec<usize>,
    weights: Vec<f64>,
    /// (unknown i, fixed vertex j, w_ij).
    to_fixed: Vec<(usize, usize, f64)>,
}

impl Laplacian {
    fn new(mesh: &Mesh, unknown: &[usize], m: usize) -> Laplacian {
        let p = |v: u32| mesh.vertices[v as usize].map(f64::from);
        // Edge weights (cot α + cot β) / 2, accumulated per ordered pair of an unknown row.
        let mut entries: Vec<(usize, usize, f64)> = Vec::with_capacity(mesh.faces.len() * 6);
        let mut diagonal = vec![0.0f64; m];
        for f in &mesh.faces {
            let x = [p(f[0]), p(f[1]), p(f[2])];
            let double_area = norm(cross(sub(x[1], x[0]), sub(x[2], x[0])));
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
        entries.sort_by_key(|e| (e.0, e.1));
        let mut row_start = vec![0usize; m + 1];
        let (mut columns, mut weights, mut to_fixed) = (Vec::new(), Vec::new(), Vec::new());
        let mut k = 0;
        while k < entries.len() {
            let (row, col) = (entries[k].0, entries[k].1);
            let mut w = 0.0;
            while k < entries.len() && entries[k].0 == row && entries[k].1 == col {
                w += entries[k].2;
                k += 1;
            }
            match unknown[col] {
                usize::MAX => to_fixed.push((row, col, w)),
                c => {
                    columns.push(c);
                    weights.push(w);
                    row_start[row + 1] = columns.len();
                }
            }
        }
        for r in 0..m {
            row_start[r + 1] = row_start[r + 1].max(row_start[r]);
        }
        Laplacian { diagonal, row_start, columns, weights, to_fixed }
    }

    /// y = L x over the unknowns (L_ii = Σ_j w_ij, L_ij = −w_ij).
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        for (i, yi) in y.iter_mut().enumerate() {
            let mut s = self.diagonal[i] * x[i];
            for k in self.row_start[i]..self.row_start[i + 1] {
                s -= self.weights[k] * x[self.columns[k]];
            }
            *yi = s;
        }
    }

    /// Jacobi-preconditioned conjugate gradients from zero: (x, iterations, converged).
    fn solve(&self, b: &[f64]) -> (Vec<f64>, usize, bool) {
        let m = b.len();
        let mut x = vec![0.0; m];
        let b_norm = dot_n(b, b).sqrt();
        if b_norm == 0.0 {
            return (x, 0, true);
        }
        let inverse_diagonal: Vec<f64> = self.diagonal.iter().map(|&d| if d > 0.0 { 1.0 / d } else { 1.0 }).collect();
        let mut r = b.to_vec();
        let mut z: Vec<f64> = r.iter().zip(&inverse_diagonal).map(|(a, d)| a * d).collect();
        let mut p = z.clone();
        let mut q = vec![0.0; m];
        let mut rz = dot_n(&r, &z);
        let limit = 2 * m + 100;
        for iteration in 1..=limit {
            self.apply(&p, &mut q);
            let pq = dot_n(&p, &q);
            if pq.is_nan() || pq <= 0.0 {
                return (x, iteration, false);
            }
            let alpha = rz / pq;
            for k in 0..m {
                x[k] += alpha * p[k];
                r[k] -= alpha * q[k];
            }
            if dot_n(&r, &r).sqrt() <= TOLERANCE * b_norm {
                return (x, iteration, true);
            }
            for k in 0..m {
                z[k] = r[k] * inverse_diagonal[k];
            }
            let rz_next = dot_n(&r, &z);
            let beta = rz_next / rz;
            rz = rz_next;
            for k in 0..m {
                p[k] = z[k] + beta * p[k];
            }
        }
        (x, limit, false)
    }
}

fn dot_n(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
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
        // A linear function is harmonic, so fixing it on the boundary reproduces it inside.
        let n = 8;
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
                assert!((v[c] - want[c]).abs() < 1e-5, "{p:?}: {v:?} vs {want:?}");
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
