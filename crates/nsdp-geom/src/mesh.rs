//! Triangle meshes: vertices and faces, face areas and normals, and the check that a mesh has a surface.
//!
//! A mesh knows no file format: [`crate::formats`] reads and writes them (OBJ, PLY, glTF).

use crate::{GeomError, Point3};

/// A triangle mesh: vertices in file order, faces as 0-based vertex indices in file order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions, in file order.
    pub vertices: Vec<Point3>,
    /// Triangles as 0-based indices into `vertices`, in file order (polygons fan-triangulated).
    pub faces: Vec<[u32; 3]>,
}

impl Mesh {
    /// Area of each face (half the cross-product norm), in mesh units squared.
    pub fn face_areas(&self) -> Vec<f32> {
        self.faces.iter().map(|f| (0.5 * norm(self.face_cross(f))) as f32).collect()
    }

    /// Unit normal of each face, right-handed in the vertex order; `[0, 0, 0]` for a degenerate face.
    pub fn face_normals(&self) -> Vec<Point3> {
        self.face_normals_f64().map(|n| n.map(|c| c as f32)).collect()
    }

    /// Unit face normals in f64 (metrics use these so |n · n| is 1 to 1e-15).
    pub(crate) fn face_normals_f64(&self) -> impl Iterator<Item = [f64; 3]> + '_ {
        self.faces.iter().map(|f| {
            let c = self.face_cross(f);
            let n = norm(c);
            if n > 0.0 && n.is_finite() {
                c.map(|x| x / n)
            } else {
                [0.0; 3]
            }
        })
    }

    /// Refuses a mesh without a surface (it has no model space, SPEC 4, and nothing to sample): every face
    /// degenerate, or the faces' total area below [`MIN_RELATIVE_AREA`] of their bounding box's squared
    /// diagonal. A face is degenerate when its area is within what rounding its corners to f32 could make of
    /// a segment or a point ([`is_degenerate_face`]), so partly degenerate meshes, and a mesh whose one real
    /// triangle is far smaller than its other, degenerate faces, pass.
    pub fn check_surface(&self) -> Result<(), GeomError> {
        let no_surface = |why: String| Err(GeomError::NoSurface { path: None, why });
        let mut area = 0.0f64;
        let mut proper = 0usize;
        for f in &self.faces {
            let [a, b, c] = f.map(|i| self.vertices[i as usize]);
            if !is_degenerate_face(a, b, c) {
                proper += 1;
                area += 0.5 * norm(triangle_cross(a, b, c));
            }
        }
        if proper == 0 {
            let n = self.faces.len();
            return no_surface(format!(
                "{}: collinear or coincident corners",
                if n == 1 { "its one face is degenerate".to_string() } else { format!("all {n} faces are degenerate") }
            ));
        }
        let corners: Vec<Point3> = self.faces.iter().flatten().map(|&i| self.vertices[i as usize]).collect();
        let (min, max) = bounding_box(&corners);
        let diagonal2: f64 = (0..3).map(|k| (max[k] as f64 - min[k] as f64).powi(2)).sum();
        if area.is_nan() || area <= MIN_RELATIVE_AREA * diagonal2 {
            return no_surface(format!(
                "its faces total an area of {area:.3e}, negligible for a bounding box of diagonal {:.3e}",
                diagonal2.sqrt()
            ));
        }
        Ok(())
    }

    /// (b − a) × (c − a) in f64.
    pub(crate) fn face_cross(&self, f: &[u32; 3]) -> [f64; 3] {
        triangle_cross(self.vertices[f[0] as usize], self.vertices[f[1] as usize], self.vertices[f[2] as usize])
    }
}

/// Total area, relative to the squared bounding-box diagonal of the faces, below which a mesh has no surface
/// ([`Mesh::check_surface`]): a square of side 10⁻⁶ of the mesh's size.
pub const MIN_RELATIVE_AREA: f64 = 1e-12;

/// Whether the triangle (a, b, c) is degenerate: its doubled area |(b − a) × (c − a)| is at most what moving
/// each corner by the f32 rounding of its largest coordinate could give a segment or a point (8 ε · M · the
/// two edge lengths, M the corners' largest |coordinate|). Coincident and collinear corners read from text
/// are degenerate wherever the mesh lies; a small well-shaped triangle is not.
pub(crate) fn is_degenerate_face(a: Point3, b: Point3, c: Point3) -> bool {
    let cross = norm(triangle_cross(a, b, c));
    let edge = |p: Point3| norm([0, 1, 2].map(|k| p[k] as f64 - a[k] as f64));
    let largest = [a, b, c].iter().flatten().fold(0.0f64, |m, &x| m.max((x as f64).abs()));
    let rounding = 8.0 * f32::EPSILON as f64 * largest * (edge(b) + edge(c));
    cross.is_nan() || cross <= rounding
}

/// The axis-aligned bounding box (min, max) of `points`; (+∞, −∞) for none.
pub fn bounding_box(points: &[Point3]) -> (Point3, Point3) {
    let mut min = [f32::INFINITY; 3];
    let mut max = [f32::NEG_INFINITY; 3];
    for p in points {
        for k in 0..3 {
            min[k] = min[k].min(p[k]);
            max[k] = max[k].max(p[k]);
        }
    }
    (min, max)
}

/// (b − a) × (c − a), evaluated in f64.
pub(crate) fn triangle_cross(a: Point3, b: Point3, c: Point3) -> [f64; 3] {
    let u = [b[0] as f64 - a[0] as f64, b[1] as f64 - a[1] as f64, b[2] as f64 - a[2] as f64];
    let v = [c[0] as f64 - a[0] as f64, c[1] as f64 - a[1] as f64, c[2] as f64 - a[2] as f64];
    cross(u, v)
}

/// a × b.
pub fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub(crate) fn norm(v: [f64; 3]) -> f64 {
    dot(v, v).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn face_areas_and_normals_of_a_right_triangle() {
        let m = Mesh {
            vertices: vec![[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 3.0, 0.0], [1.0, 1.0, 1.0]],
            faces: vec![[0, 1, 2], [0, 2, 1], [3, 3, 3]],
        };
        assert_eq!(m.face_areas(), vec![3.0, 3.0, 0.0]);
        assert_eq!(m.face_normals(), vec![[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [0.0, 0.0, 0.0]]);
    }

    fn no_surface(mesh: &Mesh) -> String {
        match mesh.check_surface() {
            Err(GeomError::NoSurface { why, .. }) => why,
            other => panic!("expected NoSurface, got {other:?}"),
        }
    }

    #[test]
    fn meshes_without_area_have_no_surface() {
        // Ten faces at one point, one collinear triangle, and collinear corners off the axes far from the origin.
        let point = Mesh { vertices: vec![[1.0, 2.0, 3.0]], faces: vec![[0, 0, 0]; 10] };
        assert!(no_surface(&point).contains("all 10 faces are degenerate"), "{}", no_surface(&point));
        let line = Mesh { vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]], faces: vec![[0, 1, 2]] };
        assert!(no_surface(&line).contains("its one face is degenerate"));
        let p = |t: f32| [1000.1 + t, 20.3 + 2.0 * t, -3.7 + 3.0 * t];
        let far = Mesh { vertices: vec![p(0.0), p(0.1), p(0.3)], faces: vec![[0, 1, 2], [2, 1, 0]] };
        assert!(no_surface(&far).contains("all 2 faces"));
        let e = GeomError::NoSurface { path: None, why: no_surface(&line) }.with_path("a.obj".into()).to_string();
        assert!(e.starts_with("a.obj: the mesh has no surface (its one face") && !e.contains('\n'), "{e}");
    }

    #[test]
    fn partly_degenerate_meshes_and_one_tiny_triangle_have_a_surface() {
        let mut mesh = Mesh {
            vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [2.0, 0.0, 0.0]],
            faces: vec![[0, 1, 2], [0, 1, 3], [2, 2, 2]],
        };
        mesh.check_surface().unwrap();
        // One real triangle beside degenerate faces 100 long: 10⁻⁴ across is 5·10⁻¹³ of the box's diagonal²
        // (refused), 10⁻² across 5·10⁻⁹ (a surface).
        mesh.vertices = vec![[0.0, 0.0, 0.0], [1e-4, 0.0, 0.0], [0.0, 1e-4, 0.0], [100.0, 0.0, 0.0], [50.0, 0.0, 0.0]];
        mesh.faces = vec![[0, 3, 4], [3, 3, 3], [0, 1, 2]];
        assert!(mesh.check_surface().is_err(), "below MIN_RELATIVE_AREA");
        mesh.vertices[1] = [1e-2, 0.0, 0.0];
        mesh.vertices[2] = [0.0, 1e-2, 0.0];
        mesh.check_surface().unwrap();
    }
}
