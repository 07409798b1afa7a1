//! Evaluation metrics of SPEC 7: l2 vertex error, Chamfer distance, face normal consistency.

use crate::mesh::dot;
use crate::{
    interpolate, knn, model_space, sample_surface, squared_distance, GeomError, Mesh, Point3, UpAxis, Welding,
};

/// Surface samples per mesh for the Chamfer distance (SPEC 7).
pub const CD_SAMPLES: usize = 30_000;

/// The three metrics, unscaled (the paper reports l2 ×10⁻³, CD ×10⁻², FNC ×10⁻²).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Metrics {
    /// Mean over vertices of ‖v − v'‖².
    pub l2: f64,
    /// 0.5 · (mean NN distance T'→T + mean NN distance T→T'), Euclidean, over 30,000 paired samples.
    pub cd: f64,
    /// Mean over faces of |n · n'| (a degenerate face has a zero normal and contributes 0).
    pub fnc: f64,
}

/// Compare a prediction with the ground truth, both mapped into the ground truth's model space
/// (`model_space(gt, Z)`). The meshes must share connectivity. CD samples come from `pred` with `seed`; the
/// same faces and barycentric weights are evaluated on `gt`.
pub fn metrics(pred: &Mesh, gt: &Mesh, seed: u64) -> Result<Metrics, GeomError> {
    if pred.vertices.len() != gt.vertices.len() {
        return Err(GeomError::ConnectivityMismatch {
            message: format!("prediction has {} vertices, ground truth {}", pred.vertices.len(), gt.vertices.len()),
        });
    }
    if pred.faces.len() != gt.faces.len() {
        return Err(GeomError::ConnectivityMismatch {
            message: format!("prediction has {} faces, ground truth {}", pred.faces.len(), gt.faces.len()),
        });
    }
    if let Some(i) = pred.faces.iter().zip(&gt.faces).position(|(a, b)| a != b) {
        return Err(GeomError::ConnectivityMismatch {
            message: format!("face {} differs: {:?} vs {:?} (0-based)", i, pred.faces[i], gt.faces[i]),
        });
    }
    if gt.faces.is_empty() {
        return Err(GeomError::NoFaces { path: None });
    }
    let sim = model_space(gt, UpAxis::Z);
    let map = |m: &Mesh| Mesh { vertices: sim.apply_all(&m.vertices), faces: m.faces.clone() };
    let (p, g) = (map(pred), map(gt));

    // Over the welded surface: copies of a seam vertex share one vertex's weight (a welded mesh: plain mean).
    let welding = Welding::new(&gt.vertices);
    let l2 = if welding.is_trivial() {
        p.vertices.iter().zip(&g.vertices).map(|(a, b)| squared_distance_f64(*a, *b)).sum::<f64>()
            / p.vertices.len() as f64
    } else {
        let weight = |v: usize| 1.0 / welding.copies(v).len() as f64;
        let sum: f64 = p
            .vertices
            .iter()
            .zip(&g.vertices)
            .enumerate()
            .map(|(v, (a, b))| weight(v) * squared_distance_f64(*a, *b))
            .sum();
        sum / welding.node_count() as f64
    };

    let samples = sample_surface(&p, CD_SAMPLES, seed);
    let ps = interpolate(&p.vertices, &p.faces, &samples);
    let gs = interpolate(&g.vertices, &g.faces, &samples);
    let cd = 0.5 * (mean_nn_distance(&ps, &gs) + mean_nn_distance(&gs, &ps));

    let fnc = p.face_normals_f64().zip(g.face_normals_f64()).map(|(a, b)| dot(a, b).abs()).sum::<f64>()
        / p.faces.len() as f64;
    Ok(Metrics { l2, cd, fnc })
}

/// Mean over `from` of the Euclidean distance to the nearest point of `to`.
fn mean_nn_distance(from: &[Point3], to: &[Point3]) -> f64 {
    let nn = knn(to, from, 1);
    from.iter().zip(&nn).map(|(q, &j)| (squared_distance(*q, to[j as usize]) as f64).sqrt()).sum::<f64>()
        / from.len() as f64
}

fn squared_distance_f64(a: Point3, b: Point3) -> f64 {
    (0..3).map(|k| (a[k] as f64 - b[k] as f64).powi(2)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A bumpy open grid surface, 20×20 vertices.
    fn surface() -> Mesh {
        let n = 20u32;
        let mut vertices = Vec::new();
        for i in 0..n {
            for j in 0..n {
                let (x, y) = (i as f32 / (n - 1) as f32, j as f32 / (n - 1) as f32);
                vertices.push([x * 2.0, y, 0.2 * (3.0 * x).sin() * (2.0 * y).cos()]);
            }
        }
        let mut faces = Vec::new();
        for i in 0..n - 1 {
            for j in 0..n - 1 {
                let v = i * n + j;
                faces.push([v, v + n, v + 1]);
                faces.push([v + 1, v + n, v + n + 1]);
            }
        }
        Mesh { vertices, faces }
    }

    #[test]
    fn identical_meshes_score_zero_zero_one() {
        let m = surface();
        let r = metrics(&m, &m, 1).unwrap();
        assert_eq!(r.l2, 0.0);
        assert_eq!(r.cd, 0.0);
        assert!((r.fnc - 1.0).abs() < 1e-12, "{}", r.fnc);
    }

    #[test]
    fn translated_copy_has_known_l2() {
        let gt = surface();
        let t = [0.03f32, -0.04, 0.0];
        let pred = Mesh {
            vertices: gt.vertices.iter().map(|p| [p[0] + t[0], p[1] + t[1], p[2] + t[2]]).collect(),
            faces: gt.faces.clone(),
        };
        let r = metrics(&pred, &gt, 1).unwrap();
        let s = model_space(&gt, UpAxis::Z).scale() as f64;
        let expected = (0.05 * s).powi(2);
        assert!((r.l2 - expected).abs() < 1e-5 * expected, "{} vs {expected}", r.l2);
        assert!((r.fnc - 1.0).abs() < 1e-6);
        assert!(r.cd > 0.0 && r.cd <= 0.05 * s * 1.0001, "cd {} > shift {}", r.cd, 0.05 * s);
    }

    #[test]
    fn flipped_face_lowers_fnc() {
        let gt = surface();
        let mut pred = gt.clone();
        // Fold one vertex far through the surface: its faces' normals turn over.
        pred.vertices[210][2] -= 5.0;
        let r = metrics(&pred, &gt, 1).unwrap();
        assert!(r.fnc < 0.995 && r.fnc > 0.9, "{}", r.fnc);
        assert!(r.l2 > 0.0 && r.cd > 0.0);
    }

    #[test]
    fn cd_is_deterministic_for_a_seed() {
        let gt = surface();
        let mut pred = gt.clone();
        for v in &mut pred.vertices {
            v[2] *= 1.5;
        }
        assert_eq!(metrics(&pred, &gt, 4).unwrap(), metrics(&pred, &gt, 4).unwrap());
    }

    #[test]
    fn mismatched_connectivity_is_an_error() {
        let gt = surface();
        let mut fewer = gt.clone();
        fewer.vertices.pop();
        assert!(metrics(&fewer, &gt, 1).unwrap_err().to_string().contains("vertices"));
        let mut other = gt.clone();
        other.faces[3] = [0, 1, 2];
        assert!(metrics(&other, &gt, 1).unwrap_err().to_string().contains("face 3 differs"));
        let mut short = gt.clone();
        short.faces.pop();
        assert!(metrics(&short, &gt, 1).unwrap_err().to_string().contains("faces"));
    }
}
