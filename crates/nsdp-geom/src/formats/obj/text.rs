//! OBJ text and the triangle mesh: the line parser behind every OBJ read ([`Mesh::parse_obj`], and
//! [`super::read`] / [`super::parse`] that keep the file for writing it back) and the plain OBJ writer.
//!
//! The OBJ reader is hand-written rather than tobj: tobj renumbers each object's vertices in order of first use
//! by a face and drops unreferenced ones, while nsdp must keep vertex order and face order exactly so that an
//! output line `v` N is the input's vertex N (SPEC 1: T' = (V + D(V), F)).

use std::path::Path;

use crate::formats::atomic::write_atomic_with;
use crate::{GeomError, Mesh, Point3};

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
    /// Vertices of the file before this parser's first line (a piece of a file parsed in parallel,
    /// [`ObjParser::piece`]); `vertices` holds only this parser's own.
    vertices_before: usize,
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
    /// A parser for a piece of a file that starts after `lines` lines holding `vertices` `v` and `normals` `vn`
    /// statements: it parses the piece's lines as one parser of the whole file would (line numbers, relative
    /// indices, corners' normals), and [`ObjParser::append`] adds its result to the parser of the lines before.
    pub(crate) fn piece(&self, lines: usize, vertices: usize, normals: usize) -> ObjParser {
        ObjParser {
            vertices_before: vertices,
            line_no: lines,
            normals,
            track_normals: self.track_normals,
            ..ObjParser::default()
        }
    }

    /// Adds what `piece` parsed, the lines right after this parser's ([`ObjParser::piece`] made with this
    /// parser's counts).
    pub(crate) fn append(&mut self, mut piece: ObjParser) {
        debug_assert_eq!(piece.vertices_before, self.vertex_count());
        if !piece.corner_normals.is_empty() {
            self.corner_normals.resize(3 * self.faces.len(), u32::MAX);
            self.corner_normals.append(&mut piece.corner_normals);
        }
        self.vertices.append(&mut piece.vertices);
        self.faces.append(&mut piece.faces);
        self.forward.append(&mut piece.forward);
        self.normal_values.append(&mut piece.normal_values);
        self.line_no = piece.line_no;
        self.normals = piece.normals;
    }

    /// `v` statements so far, in the whole file.
    pub(crate) fn vertex_count(&self) -> usize {
        self.vertices_before + self.vertices.len()
    }

    /// Lines so far, in the whole file.
    pub(crate) fn lines(&self) -> usize {
        self.line_no
    }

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
                            let a = self.vertex_count() as i64 + i;
                            if a < 0 {
                                return Err(err(format!(
                                    "relative face index {i} points before the first vertex ({} defined so far)",
                                    self.vertex_count()
                                )));
                            }
                            a
                        }
                        i => i - 1,
                    };
                    if absolute >= self.vertex_count() as i64 {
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

/// OBJ in and out of a [`Mesh`] (the type itself knows no format).
impl Mesh {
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
}

/// Writes `vertices` and `faces` as an OBJ file, atomically (see [`Mesh::write_obj`]), streaming the text: the
/// same bytes as [`Mesh::to_obj_string`].
pub fn write_obj(path: &Path, vertices: &[Point3], faces: &[[u32; 3]]) -> Result<(), GeomError> {
    write_atomic_with(path, |writer| {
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
}
