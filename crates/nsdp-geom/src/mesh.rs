//! Triangle meshes and Wavefront OBJ in and out.
//!
//! The OBJ reader is hand-written rather than tobj: tobj renumbers each object's vertices in order of first use
//! by a face and drops unreferenced ones, while nsdp must keep vertex order and face order exactly so that an
//! output line `v` N is the input's vertex N (SPEC 1: T' = (V + D(V), F)).

use std::path::Path;

use crate::{GeomError, Point3};

/// The bytes that separate OBJ tokens: ASCII whitespace with vertical tab (what `char::is_whitespace` says of
/// ASCII). Other Unicode spaces are part of a token, so a token is the same for the parser and the writer that
/// copies the file's bytes back ([`crate::formats`]).
pub(crate) fn is_obj_space(b: u8) -> bool {
    matches!(b, b' ' | b'\t' | b'\n' | b'\x0b' | b'\x0c' | b'\r')
}

/// The `vn` index of every triangle corner (`u32::MAX`: none) and every `vn` value (`None`: malformed).
pub(crate) type CornerNormals = (Vec<u32>, Vec<Option<Point3>>);

/// Line-by-line OBJ parser behind [`Mesh::parse_obj`] and [`Mesh::read_obj`].
#[derive(Default)]
pub(crate) struct ObjParser {
    vertices: Vec<Point3>,
    faces: Vec<[u32; 3]>,
    line_no: usize,
    polygon: Vec<i64>,
    /// Positive indices may point forward; those past the vertices seen so far are checked at the end.
    forward: Vec<(usize, u64)>,
    /// `vn` statements seen so far, and their values where they parse (kept only with `track_normals`).
    pub(crate) normals: usize,
    pub(crate) normal_values: Vec<Option<Point3>>,
    /// The `vn` index (0-based) of every triangle corner, `u32::MAX` where a corner names none; filled only
    /// when `track_normals` is set and the file has a `vn` (for writing an OBJ back, [`crate::formats`]).
    pub(crate) track_normals: bool,
    pub(crate) corner_normals: Vec<u32>,
    polygon_normals: Vec<u32>,
}

impl ObjParser {
    pub(crate) fn line(&mut self, raw: &str) -> Result<(), GeomError> {
        self.line_no += 1;
        let line_no = self.line_no;
        let err = |message: String| GeomError::Obj { path: None, line: line_no, message };
        let content = raw.split('#').next().unwrap_or("");
        let mut tokens = content.split(|c: char| c.is_ascii() && is_obj_space(c as u8)).filter(|t| !t.is_empty());
        match tokens.next() {
            Some("v") => {
                let mut p = [0.0f32; 3];
                for (axis, slot) in p.iter_mut().enumerate() {
                    let token = tokens.next().ok_or_else(|| err(format!("vertex has {axis} coordinates, 3 needed")))?;
                    let value: f32 =
                        token.parse().map_err(|_| err(format!("vertex coordinate `{token}` is not a number")))?;
                    if !value.is_finite() {
                        return Err(err(format!("vertex coordinate `{token}` is not finite")));
                    }
                    *slot = value;
                }
                self.vertices.push(p);
            }
            Some("vn") => {
                self.normals += 1;
                if self.track_normals {
                    let mut n = [0.0f32; 3];
                    let mut ok = true;
                    for slot in &mut n {
                        match tokens.next().map(str::parse::<f32>) {
                            Some(Ok(x)) if x.is_finite() => *slot = x,
                            _ => ok = false,
                        }
                    }
                    self.normal_values.push(ok.then_some(n));
                }
            }
            Some("f") => {
                self.polygon.clear();
                self.polygon_normals.clear();
                for token in tokens {
                    if self.track_normals && self.normals > 0 {
                        let n = self.normal_index(token.split('/').nth(2).unwrap_or(""));
                        self.polygon_normals.push(n);
                    }
                    let first = token.split('/').next().unwrap_or("");
                    let index: i64 =
                        first.parse().map_err(|_| err(format!("face index `{token}` is not an integer")))?;
                    let absolute = match index {
                        0 => return Err(err("face index 0 (OBJ indices start at 1)".to_string())),
                        i if i < 0 => {
                            let a = self.vertices.len() as i64 + i;
                            if a < 0 {
                                return Err(err(format!(
                                    "relative face index {i} points before the first vertex ({} defined so far)",
                                    self.vertices.len()
                                )));
                            }
                            a
                        }
                        i => i - 1,
                    };
                    if absolute >= self.vertices.len() as i64 {
                        self.forward.push((line_no, absolute as u64));
                    }
                    self.polygon.push(absolute);
                }
                if self.polygon.len() < 3 {
                    return Err(err(format!("face has {} vertices, at least 3 needed", self.polygon.len())));
                }
                for i in 1..self.polygon.len() - 1 {
                    // Range is checked in `finish`; clamp keeps the cast lossless meanwhile.
                    let idx = |j: usize| self.polygon[j].min(u32::MAX as i64) as u32;
                    self.faces.push([idx(0), idx(i), idx(i + 1)]);
                    // Corners are kept once the file has a `vn` (earlier faces' corners name none).
                    if self.track_normals && self.normals > 0 {
                        let n = &self.polygon_normals;
                        self.corner_normals.resize(3 * (self.faces.len() - 1), u32::MAX);
                        self.corner_normals.extend([n[0], n[i], n[i + 1]]);
                    }
                }
            }
            _ => {}
        }
        Ok(())
    }

    /// The 0-based `vn` index a face corner names (`u32::MAX`: none, or one out of range, which only loses
    /// that corner's normal update; positions are what the parser checks).
    fn normal_index(&self, token: &str) -> u32 {
        match token.parse::<i64>() {
            Ok(i) if i > 0 && (i as u64) <= self.normals as u64 => (i - 1) as u32,
            Ok(i) if i < 0 && i.unsigned_abs() <= self.normals as u64 => (self.normals as i64 + i) as u32,
            _ => u32::MAX,
        }
    }

    pub(crate) fn finish(self) -> Result<Mesh, GeomError> {
        if self.faces.is_empty() {
            return Err(GeomError::NoFaces { path: None });
        }
        let n = self.vertices.len() as u64;
        if let Some(&(line, bad)) = self.forward.iter().find(|&&(_, i)| i >= n || i > u32::MAX as u64) {
            return Err(GeomError::Obj {
                path: None,
                line,
                message: format!("face index {} is out of range (the file has {} vertices)", bad + 1, n),
            });
        }
        Ok(Mesh { vertices: self.vertices, faces: self.faces })
    }

    /// [`ObjParser::finish`] that also gives every triangle corner's `vn` index and the `vn` values (see
    /// `track_normals`).
    pub(crate) fn finish_with_normals(mut self) -> Result<(Mesh, CornerNormals), GeomError> {
        let mut corners = std::mem::take(&mut self.corner_normals);
        let normals = std::mem::take(&mut self.normal_values);
        if !normals.is_empty() {
            corners.resize(3 * self.faces.len(), u32::MAX);
        }
        Ok((self.finish()?, (corners, normals)))
    }
}

/// A triangle mesh: vertices in file order, faces as 0-based vertex indices in file order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions, in file order.
    pub vertices: Vec<Point3>,
    /// Triangles as 0-based indices into `vertices`, in file order (polygons fan-triangulated).
    pub faces: Vec<[u32; 3]>,
}

impl Mesh {
    /// Read an OBJ file; see [`Mesh::parse_obj`] for what is accepted. Errors name the file and line. The file is
    /// parsed as it streams in, so memory holds the mesh, not its text.
    pub fn read_obj(path: &Path) -> Result<Mesh, GeomError> {
        crate::formats::obj::read(path).map(|(mesh, _)| mesh)
    }

    /// Parse OBJ text. `v` lines give vertices (extra values such as `w` or colours are ignored), `f` lines give
    /// polygons (`i`, `i/t`, `i//n`, `i/t/n`, negative = relative), fan-triangulated as (0, i, i+1). Other
    /// statements (vt, vn, o, g, s, usemtl, mtllib, l, p, ...) are ignored. Errors: a malformed or non-finite
    /// number, a face index of 0 or out of range, a face with fewer than 3 vertices, no face at all.
    pub fn parse_obj(text: &str) -> Result<Mesh, GeomError> {
        let mut parser = ObjParser::default();
        for raw in text.lines() {
            parser.line(raw)?;
        }
        parser.finish()
    }

    /// Serialise as OBJ text: `v x y z` lines (Rust's shortest round-trip float formatting, so reading the
    /// text back gives bit-identical f32s) followed by `f a b c` lines, 1-based.
    pub fn to_obj_string(&self) -> String {
        let mut out = String::with_capacity(self.vertices.len() * 36 + self.faces.len() * 20);
        use std::fmt::Write as _;
        for v in &self.vertices {
            let _ = writeln!(out, "v {} {} {}", v[0], v[1], v[2]);
        }
        for f in &self.faces {
            let _ = writeln!(out, "f {} {} {}", f[0] as u64 + 1, f[1] as u64 + 1, f[2] as u64 + 1);
        }
        out
    }

    /// Write an OBJ file atomically: the text goes to a temporary file in the same directory, which is then
    /// renamed over `path`, so a reader never sees a partial file and a failure leaves no output.
    pub fn write_obj(&self, path: &Path) -> Result<(), GeomError> {
        write_obj(path, &self.vertices, &self.faces)
    }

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
        if !(area > MIN_RELATIVE_AREA * diagonal2) {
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
    !(cross > rounding)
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
    [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]]
}

pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub(crate) fn norm(v: [f64; 3]) -> f64 {
    dot(v, v).sqrt()
}

/// Writes `vertices` and `faces` as an OBJ file, atomically (see [`Mesh::write_obj`]), streaming the text: the
/// same bytes as [`Mesh::to_obj_string`].
pub fn write_obj(path: &Path, vertices: &[Point3], faces: &[[u32; 3]]) -> Result<(), GeomError> {
    crate::formats::write_atomic_with(path, |writer| {
        for v in vertices {
            writeln!(writer, "v {} {} {}", v[0], v[1], v[2])?;
        }
        for f in faces {
            writeln!(writer, "f {} {} {}", f[0] as u64 + 1, f[1] as u64 + 1, f[2] as u64 + 1)?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs;

    #[test]
    fn obj_round_trip_is_bit_exact() {
        let mut vertices =
            vec![[0.1f32, -0.0, 1e-30], [f32::MAX, f32::MIN_POSITIVE, -3.4028e-38], [1.0 / 3.0, 2.0f32.sqrt(), -7.25]];
        let mut s = 12345u64;
        for _ in 0..300 {
            s = crate::splitmix64(s);
            let bits = (s as u32) & 0xBFFF_FFFF; // exponent < 255: finite
            vertices.push([
                f32::from_bits(bits),
                f32::from_bits((s >> 32) as u32 & 0xBFFF_FFFF),
                (s % 1000) as f32 * 0.001,
            ]);
        }
        let faces = (0..vertices.len() as u32 - 2).map(|i| [i, i + 1, i + 2]).collect();
        let mesh = Mesh { vertices, faces };
        let back = Mesh::parse_obj(&mesh.to_obj_string()).unwrap();
        assert_eq!(back.faces, mesh.faces);
        for (a, b) in back.vertices.iter().zip(&mesh.vertices) {
            for k in 0..3 {
                assert_eq!(a[k].to_bits(), b[k].to_bits(), "{} vs {}", a[k], b[k]);
            }
        }
    }

    #[test]
    fn write_obj_is_atomic_and_reads_back() {
        let dir = std::env::temp_dir().join(format!("nsdp-geom-write-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let path = dir.join("m.obj");
        let mesh = Mesh { vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.5, 0.0]], faces: vec![[0, 1, 2]] };
        mesh.write_obj(&path).unwrap();
        assert_eq!(Mesh::read_obj(&path).unwrap(), mesh);
        let leftovers: Vec<_> = fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(leftovers.len(), 1, "temporary file left behind: {leftovers:?}");
        let bad = dir.join("no-such-dir").join("m.obj");
        assert!(matches!(mesh.write_obj(&bad), Err(GeomError::Io { .. })));
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn polygons_are_fan_triangulated_in_order() {
        let text = "# quad and pentagon\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0.5 2 0\nf 1/1/1 2/2/2 3/3/3 4/4/4\nf 1//1 2//1 3//1 5//1 4//1\n";
        let m = Mesh::parse_obj(text).unwrap();
        assert_eq!(m.faces, vec![[0, 1, 2], [0, 2, 3], [0, 1, 2], [0, 2, 4], [0, 4, 3]]);
    }

    #[test]
    fn vertex_order_is_kept_and_unreferenced_vertices_stay() {
        let text = "o a\nv 9 9 9\nv 0 0 0\nv 1 0 0\no b\nv 0 1 0\nv 7 7 7\nf 4 3 2\n";
        let m = Mesh::parse_obj(text).unwrap();
        assert_eq!(m.vertices.len(), 5);
        assert_eq!(m.vertices[0], [9.0, 9.0, 9.0]);
        assert_eq!(m.vertices[4], [7.0, 7.0, 7.0]);
        assert_eq!(m.faces, vec![[3, 2, 1]]);
    }

    #[test]
    fn negative_indices_are_relative_and_extra_vertex_values_ignored() {
        let text = "v 0 0 0 1\nv 1 0 0 0.5 0.5 0.5\nv 0 1 0\nf -3 -2 -1\n";
        let m = Mesh::parse_obj(text).unwrap();
        assert_eq!(m.faces, vec![[0, 1, 2]]);
        assert_eq!(m.vertices[1], [1.0, 0.0, 0.0]);
    }

    fn obj_error(text: &str) -> String {
        Mesh::parse_obj(text).unwrap_err().to_string()
    }

    #[test]
    fn malformed_obj_is_an_error_naming_the_line() {
        assert!(obj_error("v 0 0\nf 1 1 1\n").contains("line 1"));
        assert!(obj_error("v 0 0 x\n").contains("`x` is not a number"));
        assert!(obj_error("v 0 0 nan\nv 0 0 0\nv 1 1 1\nf 1 2 3\n").contains("not finite"));
        assert!(obj_error("v 0 0 inf\n").contains("not finite"));
        assert!(obj_error("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n").contains("line 4: face index 4 is out of range"));
        assert!(obj_error("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n").contains("index 0"));
        assert!(obj_error("v 0 0 0\nv 1 0 0\nf 1 2\n").contains("at least 3"));
        assert!(obj_error("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 a\n").contains("not an integer"));
        assert!(obj_error("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -4 -2 -1\n").contains("before the first vertex"));
        assert!(obj_error("v 0 0 0\nv 1 0 0\nv 0 1 0\n").contains("no faces"));
        assert!(obj_error("").contains("no faces"));
    }

    #[test]
    fn read_obj_errors_name_the_file() {
        let missing = Path::new("/nonexistent/nsdp/mesh.obj");
        let e = Mesh::read_obj(missing).unwrap_err().to_string();
        assert!(e.contains("/nonexistent/nsdp/mesh.obj"), "{e}");
        let dir = std::env::temp_dir().join(format!("nsdp-geom-read-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bad.obj");
        fs::write(&path, "v 0 0 0\nf 1 2 3\n").unwrap();
        let e = Mesh::read_obj(&path).unwrap_err().to_string();
        assert!(e.starts_with(&path.display().to_string()) && e.contains("line 2"), "{e}");
        fs::remove_dir_all(&dir).unwrap();
    }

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
