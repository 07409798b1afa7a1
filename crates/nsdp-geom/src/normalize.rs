//! Model space (SPEC 4): translate by the surface centroid μ, scale by 0.35/σ₁ (σ₁² the largest eigenvalue
//! of the surface covariance), and map the input's axis convention to z-up, facing −y, left +x.

use crate::{Mesh, Point3};

/// Half-extent target of model space: σ₁ maps to this length.
pub const MODEL_SPACE_EXTENT: f64 = 0.35;

/// The input's axis convention.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UpAxis {
    /// Already z-up, facing −y, left +x: axes are kept.
    Z,
    /// y-up, facing +z (glTF and most OBJ exports): `(x, y, z) ↦ (x, −z, y)`, a rotation by +90° about x, so
    /// up (+y) becomes +z, forward (+z) becomes −y and left (+x) stays +x.
    Y,
}

impl UpAxis {
    /// `(perm, sign)` with `out[i] = sign[i] · in[perm[i]]`.
    fn axes(self) -> ([usize; 3], [f64; 3]) {
        match self {
            UpAxis::Z => ([0, 1, 2], [1.0, 1.0, 1.0]),
            UpAxis::Y => ([0, 2, 1], [1.0, -1.0, 1.0]),
        }
    }
}

/// `x_model = scale · R (x − center)` with R an axis permutation with signs (a rotation). Arithmetic in f64,
/// rounded once to f32, so `inverse(apply(p))` is within an ulp or two of `p`.
#[derive(Clone, Debug, PartialEq)]
pub struct Similarity {
    center: [f64; 3],
    scale: f64,
    perm: [usize; 3],
    sign: [f64; 3],
}

impl Similarity {
    /// The transform with the given centre (input units), uniform scale and axis convention.
    pub fn new(center: [f64; 3], scale: f64, up: UpAxis) -> Self {
        let (perm, sign) = up.axes();
        Similarity { center, scale, perm, sign }
    }

    /// The identity (`--normalize none`: the mesh is already in model space).
    pub fn identity() -> Self {
        Similarity::new([0.0; 3], 1.0, UpAxis::Z)
    }

    /// Map a point into model space.
    #[inline]
    pub fn apply(&self, p: Point3) -> Point3 {
        let d = [0, 1, 2].map(|k| p[k] as f64 - self.center[k]);
        [0, 1, 2].map(|i| (self.sign[i] * d[self.perm[i]] * self.scale) as f32)
    }

    /// Map a displacement (no translation) into model space.
    #[inline]
    pub fn apply_vector(&self, v: Point3) -> Point3 {
        [0, 1, 2].map(|i| (self.sign[i] * v[self.perm[i]] as f64 * self.scale) as f32)
    }

    /// Map a model-space point back to input units.
    #[inline]
    pub fn inverse(&self, x: Point3) -> Point3 {
        let mut d = [0.0f64; 3];
        for i in 0..3 {
            d[self.perm[i]] = self.sign[i] * x[i] as f64 / self.scale;
        }
        [0, 1, 2].map(|k| (d[k] + self.center[k]) as f32)
    }

    /// [`apply`](Self::apply) to every point.
    pub fn apply_all(&self, points: &[Point3]) -> Vec<Point3> {
        points.iter().map(|&p| self.apply(p)).collect()
    }

    /// [`inverse`](Self::inverse) of every point.
    pub fn inverse_all(&self, points: &[Point3]) -> Vec<Point3> {
        points.iter().map(|&p| self.inverse(p)).collect()
    }

    /// The uniform scale factor (model units per input unit).
    pub fn scale(&self) -> f32 {
        self.scale as f32
    }

    /// The centre, in input units.
    pub fn center(&self) -> [f64; 3] {
        self.center
    }
}

/// Area-weighted surface centroid μ and covariance, exact over the triangles (SPEC 4), f64 accumulation.
/// A mesh of zero total area falls back to the moments of its vertices.
pub fn surface_moments(mesh: &Mesh) -> (Point3, [[f64; 3]; 3]) {
    let (mu, cov) = moments_f64(mesh);
    (mu.map(|c| c as f32), cov)
}

/// The model-space transform of `mesh` (SPEC 4): centre μ, scale 0.35/σ₁, axes mapped from `up`. A mesh with
/// σ₁ = 0 (a point) keeps scale 1.
pub fn model_space(mesh: &Mesh, up: UpAxis) -> Similarity {
    let (mu, cov) = moments_f64(mesh);
    let sigma1 = largest_eigenvalue(&cov).max(0.0).sqrt();
    let scale = if sigma1 > 0.0 && sigma1.is_finite() { MODEL_SPACE_EXTENT / sigma1 } else { 1.0 };
    Similarity::new(mu, scale, up)
}

fn moments_f64(mesh: &Mesh) -> ([f64; 3], [[f64; 3]; 3]) {
    // Moments are taken about a vertex of the mesh and shifted back: same formulas, less cancellation for
    // meshes far from the origin.
    let origin = mesh.vertices.first().map(|p| p.map(|c| c as f64)).unwrap_or([0.0; 3]);
    let rel = |i: u32| {
        let p = mesh.vertices[i as usize];
        [0, 1, 2].map(|k| p[k] as f64 - origin[k])
    };
    let mut area_sum = 0.0f64;
    let mut first = [0.0f64; 3];
    let mut second = [[0.0f64; 3]; 3];
    for f in &mesh.faces {
        let area = 0.5 * crate::mesh::norm(mesh.face_cross(f));
        if !(area > 0.0 && area.is_finite()) {
            continue;
        }
        let (a, b, c) = (rel(f[0]), rel(f[1]), rel(f[2]));
        let s = [0, 1, 2].map(|k| a[k] + b[k] + c[k]);
        area_sum += area;
        for i in 0..3 {
            first[i] += area * s[i] / 3.0;
            for j in 0..3 {
                second[i][j] += area * (a[i] * a[j] + b[i] * b[j] + c[i] * c[j] + s[i] * s[j]) / 12.0;
            }
        }
    }
    if area_sum == 0.0 {
        // Degenerate surface: the moments of the vertex set.
        area_sum = mesh.vertices.len().max(1) as f64;
        for i in 0..mesh.vertices.len() as u32 {
            let p = rel(i);
            for a in 0..3 {
                first[a] += p[a];
                for b in 0..3 {
                    second[a][b] += p[a] * p[b];
                }
            }
        }
    }
    let mu_rel = first.map(|v| v / area_sum);
    let mut cov = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            cov[i][j] = second[i][j] / area_sum - mu_rel[i] * mu_rel[j];
        }
    }
    ([0, 1, 2].map(|k| mu_rel[k] + origin[k]), cov)
}

/// Largest eigenvalue of a symmetric 3×3 matrix (closed form, Smith 1961).
fn largest_eigenvalue(a: &[[f64; 3]; 3]) -> f64 {
    let p1 = a[0][1] * a[0][1] + a[0][2] * a[0][2] + a[1][2] * a[1][2];
    let q = (a[0][0] + a[1][1] + a[2][2]) / 3.0;
    if p1 == 0.0 {
        return a[0][0].max(a[1][1]).max(a[2][2]);
    }
    let p2 = (a[0][0] - q).powi(2) + (a[1][1] - q).powi(2) + (a[2][2] - q).powi(2) + 2.0 * p1;
    let p = (p2 / 6.0).sqrt();
    let b = |i: usize, j: usize| (a[i][j] - if i == j { q } else { 0.0 }) / p;
    let det = b(0, 0) * (b(1, 1) * b(2, 2) - b(1, 2) * b(2, 1)) - b(0, 1) * (b(1, 0) * b(2, 2) - b(1, 2) * b(2, 0))
        + b(0, 2) * (b(1, 0) * b(2, 1) - b(1, 1) * b(2, 0));
    let phi = (det / 2.0).clamp(-1.0, 1.0).acos() / 3.0;
    q + 2.0 * p * phi.cos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{interpolate, sample_surface};

    /// A closed, lopsided box (a polyhedron with unequal faces) away from the origin.
    fn test_mesh() -> Mesh {
        let (sx, sy, sz) = (3.0f32, 1.0f32, 0.5f32);
        let o = [10.0f32, -4.0, 2.0];
        let mut vertices = Vec::new();
        for i in 0..8u32 {
            let p = [(i & 1) as f32 * sx, ((i >> 1) & 1) as f32 * sy, ((i >> 2) & 1) as f32 * sz];
            vertices.push([p[0] + o[0], p[1] + o[1], p[2] + o[2] + 0.3 * p[0] * p[1]]);
        }
        let quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
        let faces = quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
        Mesh { vertices, faces }
    }

    #[test]
    fn moments_match_dense_sampling_estimate() {
        let mesh = test_mesh();
        let (mu, cov) = surface_moments(&mesh);
        let n = 400_000;
        let pts = interpolate(&mesh.vertices, &mesh.faces, &sample_surface(&mesh, n, 5));
        let mut m = [0.0f64; 3];
        for p in &pts {
            for k in 0..3 {
                m[k] += p[k] as f64 / n as f64;
            }
        }
        let mut c = [[0.0f64; 3]; 3];
        for p in &pts {
            for i in 0..3 {
                for j in 0..3 {
                    c[i][j] += (p[i] as f64 - m[i]) * (p[j] as f64 - m[j]) / n as f64;
                }
            }
        }
        for k in 0..3 {
            assert!((mu[k] as f64 - m[k]).abs() < 5e-3, "mu {mu:?} vs {m:?}");
            for j in 0..3 {
                assert!((cov[k][j] - c[k][j]).abs() < 1e-2, "cov {cov:?} vs {c:?}");
            }
        }
    }

    #[test]
    fn moments_are_exact_on_a_single_triangle() {
        // Closed form for a uniform triangle: Σ = (aaᵀ + bbᵀ + ccᵀ − 3 m mᵀ) / 12, m the centroid.
        let mesh = Mesh { vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], faces: vec![[0, 1, 2]] };
        let (mu, cov) = surface_moments(&mesh);
        assert_eq!(mu, [1.0 / 3.0, 1.0 / 3.0, 0.0]);
        let third = 1.0 / 3.0f64;
        let expect_xx = (1.0 - 3.0 * third * third) / 12.0;
        let expect_xy = (0.0 - 3.0 * third * third) / 12.0;
        assert!((cov[0][0] - expect_xx).abs() < 1e-15 && (cov[1][1] - expect_xx).abs() < 1e-15);
        assert!((cov[0][1] - expect_xy).abs() < 1e-15 && cov[2][2].abs() < 1e-15);
    }

    #[test]
    fn model_space_has_unit_extent_and_zero_centroid() {
        let mesh = test_mesh();
        for up in [UpAxis::Z, UpAxis::Y] {
            let sim = model_space(&mesh, up);
            let mapped = Mesh { vertices: sim.apply_all(&mesh.vertices), faces: mesh.faces.clone() };
            let (mu, cov) = surface_moments(&mapped);
            assert!(mu.iter().all(|c| c.abs() < 1e-6), "{mu:?}");
            let l = largest_eigenvalue(&cov).sqrt();
            assert!((l - 0.35).abs() < 1e-6, "sigma1 = {l}");
        }
    }

    #[test]
    fn normalisation_round_trips() {
        let mesh = test_mesh();
        for up in [UpAxis::Z, UpAxis::Y] {
            let sim = model_space(&mesh, up);
            for (&p, &back) in mesh.vertices.iter().zip(&sim.inverse_all(&sim.apply_all(&mesh.vertices))) {
                for k in 0..3 {
                    assert!((back[k] - p[k]).abs() <= 2.0 * f32::EPSILON * p[k].abs().max(1.0), "{p:?} -> {back:?}");
                }
            }
            let v = [0.1, -0.2, 0.3];
            let a = sim.apply([1.0, 2.0, 3.0]);
            let b = sim.apply([1.1, 1.8, 3.3]);
            let dv = sim.apply_vector(v);
            for k in 0..3 {
                assert!((b[k] - a[k] - dv[k]).abs() < 1e-5);
            }
        }
        let id = Similarity::identity();
        assert_eq!(id.apply([1.5, -2.0, 3.25]), [1.5, -2.0, 3.25]);
        assert_eq!(id.scale(), 1.0);
    }

    #[test]
    fn y_up_maps_to_z_up_facing_minus_y() {
        let sim = Similarity::new([0.0; 3], 2.0, UpAxis::Y);
        assert_eq!(sim.apply([0.0, 1.0, 0.0]), [0.0, 0.0, 2.0]); // up → +z
        assert_eq!(sim.apply([0.0, 0.0, 1.0]), [0.0, -2.0, 0.0]); // forward (+z) → −y
        assert_eq!(sim.apply([1.0, 0.0, 0.0]), [2.0, 0.0, 0.0]); // left stays +x
        assert_eq!(sim.inverse([0.0, -2.0, 0.0]), [0.0, 0.0, 1.0]);
    }

    #[test]
    fn largest_eigenvalue_of_known_matrices() {
        assert_eq!(largest_eigenvalue(&[[2.0, 0.0, 0.0], [0.0, 5.0, 0.0], [0.0, 0.0, 1.0]]), 5.0);
        // [[2,1,0],[1,2,0],[0,0,1]]: eigenvalues 3, 1, 1.
        let l = largest_eigenvalue(&[[2.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 1.0]]);
        assert!((l - 3.0).abs() < 1e-12);
        let l = largest_eigenvalue(&[[1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [1.0, 1.0, 1.0]]);
        assert!((l - 3.0).abs() < 1e-12);
    }

    #[test]
    fn degenerate_meshes_get_a_usable_transform() {
        let point = Mesh { vertices: vec![[1.0, 2.0, 3.0]; 3], faces: vec![[0, 1, 2]] };
        let sim = model_space(&point, UpAxis::Z);
        assert_eq!(sim.scale(), 1.0);
        assert_eq!(sim.apply([1.0, 2.0, 3.0]), [0.0, 0.0, 0.0]);
        let line = Mesh { vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]], faces: vec![[0, 1, 2]] };
        let sim = model_space(&line, UpAxis::Z);
        assert!(sim.scale().is_finite() && sim.scale() > 0.0);
    }
}
