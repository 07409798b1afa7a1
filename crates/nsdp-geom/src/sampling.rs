//! Area-weighted surface sampling that records where each sample lies (face + barycentric weights), so the
//! same samples can be re-evaluated on a deformed copy of the mesh (SPEC 5 transfer, SPEC 7 Chamfer distance).

use crate::mesh::norm;
use crate::{Mesh, Point3, Rng};

/// A point on a mesh surface: the face it lies on and its barycentric weights (summing to 1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceSample {
    /// Index of the face the sample lies on.
    pub face: u32,
    /// Barycentric weights of the face's three vertices.
    pub bary: [f32; 3],
}

/// `n` samples, faces chosen with probability proportional to area, positions uniform inside the face
/// (`s = √r₁`, weights `(1 − s, s(1 − r₂), s r₂)`). The stream is a function of `seed` alone: sequential,
/// f64 cumulative areas, no threads, so every platform and thread count gives the same samples.
/// Zero-area faces are never chosen; a mesh whose total area is zero falls back to uniform face choice.
/// A mesh without faces gives no samples.
pub fn sample_surface(mesh: &Mesh, n: usize, seed: u64) -> Vec<SurfaceSample> {
    if mesh.faces.is_empty() {
        return Vec::new();
    }
    let mut cumulative = Vec::with_capacity(mesh.faces.len());
    let mut total = 0.0f64;
    for f in &mesh.faces {
        let area = 0.5 * norm(mesh.face_cross(f));
        total += if area.is_finite() { area } else { 0.0 };
        cumulative.push(total);
    }
    let uniform_faces = total <= 0.0 || total.is_nan();
    let mut rng = Rng::new(seed);
    (0..n)
        .map(|_| {
            let face = if uniform_faces {
                ((rng.next_f64() * mesh.faces.len() as f64) as usize).min(mesh.faces.len() - 1)
            } else {
                let u = rng.next_f64() * total;
                // First face whose cumulative area exceeds u: skips zero-area faces.
                cumulative.partition_point(|&c| c <= u).min(mesh.faces.len() - 1)
            };
            let s = rng.next_f32().sqrt();
            let r2 = rng.next_f32();
            SurfaceSample { face: face as u32, bary: [1.0 - s, s * (1.0 - r2), s * r2] }
        })
        .collect()
}

/// Positions of `samples` on the mesh (`vertices`, `faces`): `(w₀a + w₁b) + w₂c` per coordinate. Works for
/// any vertex array sharing the faces, e.g. the deformed mesh.
pub fn interpolate(vertices: &[Point3], faces: &[[u32; 3]], samples: &[SurfaceSample]) -> Vec<Point3> {
    samples
        .iter()
        .map(|s| {
            let f = faces[s.face as usize];
            let (a, b, c) = (vertices[f[0] as usize], vertices[f[1] as usize], vertices[f[2] as usize]);
            let w = s.bary;
            [0, 1, 2].map(|k| (w[0] * a[k] + w[1] * b[k]) + w[2] * c[k])
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Four triangles with areas 1 : 2 : 3 : 6 (and one degenerate face that must never be hit).
    fn unequal_mesh() -> Mesh {
        let mut vertices = Vec::new();
        let mut faces = Vec::new();
        for (i, &w) in [1.0f32, 2.0, 3.0, 6.0].iter().enumerate() {
            let x = 10.0 * i as f32;
            let base = vertices.len() as u32;
            vertices.extend([[x, 0.0, 0.0], [x + 2.0 * w, 0.0, 0.0], [x, 1.0, 0.0]]);
            faces.push([base, base + 1, base + 2]);
        }
        vertices.extend([[0.0, 0.0, 5.0], [1.0, 1.0, 5.0], [2.0, 2.0, 5.0]]);
        faces.insert(2, [12, 13, 14]);
        Mesh { vertices, faces }
    }

    #[test]
    fn sampling_is_area_uniform_across_faces() {
        let mesh = unequal_mesh();
        let n = 120_000;
        let samples = sample_surface(&mesh, n, 42);
        let mut counts = [0usize; 5];
        for s in &samples {
            counts[s.face as usize] += 1;
        }
        assert_eq!(counts[2], 0, "degenerate face was sampled");
        let expected = [1.0, 2.0, 0.0, 3.0, 6.0].map(|a| a / 12.0 * n as f64);
        let chi2: f64 = [0, 1, 3, 4].iter().map(|&i| (counts[i] as f64 - expected[i]).powi(2) / expected[i]).sum();
        // 3 degrees of freedom: P(chi² > 16.27) = 0.001.
        assert!(chi2 < 16.27, "chi² = {chi2}, counts {counts:?}");
    }

    #[test]
    fn sampling_is_uniform_inside_a_face() {
        // The midpoints cut the triangle into 4 congruent ones: a uniform sampler puts a quarter in each.
        let mesh = Mesh { vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], faces: vec![[0, 1, 2]] };
        let n = 80_000;
        let pts = interpolate(&mesh.vertices, &mesh.faces, &sample_surface(&mesh, n, 3));
        let mut counts = [0usize; 4];
        for p in &pts {
            assert!(p[0] >= 0.0 && p[1] >= 0.0 && p[0] + p[1] <= 1.0 + 1e-6);
            let cell = if p[0] > 0.5 {
                0
            } else if p[1] > 0.5 {
                1
            } else if p[0] + p[1] < 0.5 {
                2
            } else {
                3
            };
            counts[cell] += 1;
        }
        let e = n as f64 / 4.0;
        let chi2: f64 = counts.iter().map(|&c| (c as f64 - e).powi(2) / e).sum();
        assert!(chi2 < 16.27, "chi² = {chi2}, counts {counts:?}");
    }

    #[test]
    fn sampling_is_deterministic_for_a_seed() {
        let mesh = unequal_mesh();
        let a = sample_surface(&mesh, 1000, 9);
        assert_eq!(a, sample_surface(&mesh, 1000, 9));
        assert_ne!(a, sample_surface(&mesh, 1000, 10));
        // A prefix property: the first samples do not depend on how many are asked for.
        assert_eq!(&a[..100], &sample_surface(&mesh, 100, 9)[..]);
        for s in &a {
            let sum = s.bary[0] + s.bary[1] + s.bary[2];
            assert!((sum - 1.0).abs() < 1e-6 && s.bary.iter().all(|&w| (0.0..=1.0).contains(&w)));
        }
    }

    #[test]
    fn sampling_survives_degenerate_meshes() {
        let flat = Mesh { vertices: vec![[0.0; 3], [0.0; 3], [0.0; 3]], faces: vec![[0, 1, 2], [2, 1, 0]] };
        let s = sample_surface(&flat, 10, 1);
        assert_eq!(s.len(), 10);
        assert!(s.iter().all(|s| s.face < 2));
        assert!(sample_surface(&Mesh::default(), 10, 1).is_empty());
    }

    #[test]
    fn interpolate_evaluates_barycentric_combination() {
        let v = vec![[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [0.0, 8.0, 2.0]];
        let s = [SurfaceSample { face: 0, bary: [0.5, 0.25, 0.25] }];
        assert_eq!(interpolate(&v, &[[0, 1, 2]], &s), vec![[1.0, 2.0, 0.5]]);
    }
}
