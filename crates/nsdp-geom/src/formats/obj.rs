//! OBJ written back from an OBJ: every line as it was but the positions and the normals.
//!
//! `v` lines get the new coordinates (anything after the third, such as `w` or a colour, stays); `vn` lines get
//! the normals carried with the deformation ([`super::normals`], grouped by the corners that name each `vn`);
//! every other line (`vt`, `o`, `g`, `s`, `mtllib`, `usemtl`, polygons as written, comments, line endings) is
//! copied byte for byte. A coordinate whose value did not change keeps its original text, so an undeformed
//! mesh writes back as the identical file.

use std::fs;
use std::io::Write;
use std::path::Path;

use super::normals::carry_normals;
use crate::mesh::{is_obj_space, ObjParser};
use crate::{GeomError, Mesh, Point3};

/// The input OBJ's bytes, and the `vn` index of every triangle corner with the `vn` values.
#[derive(Debug, Clone)]
pub(crate) struct ObjSource {
    text: Vec<u8>,
    corner_normals: Vec<u32>,
    normals: Vec<Option<Point3>>,
}

pub(crate) fn read(path: &Path) -> Result<(Mesh, ObjSource), GeomError> {
    let text = fs::read(path).map_err(|source| GeomError::Io { path: path.to_path_buf(), source })?;
    parse(text).map_err(|e| e.with_path(path.to_path_buf()))
}

/// Parses OBJ bytes (as [`Mesh::parse_obj`] does) and keeps them for [`write_like`].
pub(crate) fn parse(text: Vec<u8>) -> Result<(Mesh, ObjSource), GeomError> {
    let mut parser = ObjParser::default();
    parser.track_normals = true;
    for raw in text.split_inclusive(|&b| b == b'\n') {
        // Names and comments may be in any 8-bit encoding; numbers are ASCII either way.
        let line = String::from_utf8_lossy(raw);
        parser.line(line.trim_end_matches(['\n', '\r']))?;
    }
    let (mesh, (corner_normals, normals)) = parser.finish_with_normals()?;
    Ok((mesh, ObjSource { text, corner_normals, normals }))
}

/// The source text with `vertices` as positions and the normals carried along (see the module documentation).
pub(crate) fn write_like(source: &ObjSource, rest: &Mesh, vertices: &[Point3]) -> Vec<u8> {
    let normals = if source.normals.is_empty() {
        Vec::new()
    } else {
        let values: Vec<Point3> = source.normals.iter().map(|n| n.unwrap_or([0.0; 3])).collect();
        let group_of: Vec<u32> = (0..values.len() as u32).collect();
        carry_normals(&rest.vertices, vertices, &rest.faces, &source.corner_normals, &group_of, &values)
    };
    let mut out = Vec::with_capacity(source.text.len() + source.text.len() / 8);
    let (mut v, mut vn) = (0usize, 0usize);
    for line in source.text.split_inclusive(|&b| b == b'\n') {
        match keyword(line) {
            b"v" => {
                // The parser accepted this line, so it has three coordinates and `vertices` has its entry.
                replace_numbers(line, vertices[v], &mut out);
                v += 1;
            }
            b"vn" => {
                match source.normals[vn] {
                    Some(_) => replace_numbers(line, normals[vn], &mut out),
                    None => out.extend_from_slice(line),
                }
                vn += 1;
            }
            _ => out.extend_from_slice(line),
        }
    }
    out
}

/// The first whitespace-separated token of a line (before any `#`).
fn keyword(line: &[u8]) -> &[u8] {
    spans(line).next().map_or(&[], |(a, b)| &line[a..b])
}

/// Byte ranges of the tokens of `line` before its comment.
fn spans(line: &[u8]) -> impl Iterator<Item = (usize, usize)> + '_ {
    let end = line.iter().position(|&b| b == b'#').unwrap_or(line.len());
    let mut i = 0;
    std::iter::from_fn(move || {
        while i < end && is_obj_space(line[i]) {
            i += 1;
        }
        if i >= end {
            return None;
        }
        let start = i;
        while i < end && !is_obj_space(line[i]) {
            i += 1;
        }
        Some((start, i))
    })
}

/// `line` with its 2nd–4th tokens replaced by `values` (a token whose value is unchanged keeps its text).
fn replace_numbers(line: &[u8], values: Point3, out: &mut Vec<u8>) {
    let mut last = 0;
    for (k, (a, b)) in spans(line).skip(1).take(3).enumerate() {
        out.extend_from_slice(&line[last..a]);
        let token = &line[a..b];
        let old = std::str::from_utf8(token).ok().and_then(|t| t.parse::<f32>().ok());
        if old.map(f32::to_bits) == Some(values[k].to_bits()) {
            out.extend_from_slice(token);
        } else {
            let _ = write!(out, "{}", values[k]);
        }
        last = b;
    }
    out.extend_from_slice(&line[last..]);
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXTURED: &str = "# a quad and a triangle\r\nmtllib fox.mtl\r\no body\r\nv 0 0 0\r\nv 1.0 0 0 # x\r\n\
v 1 1 0 0.5 0.25 0.125\r\nv 0 1 0\r\nv 0.5 0.5 1\r\nvt 0 0\r\nvt 1 0\r\nvt 1 1\r\nvn 0 0 1\r\nvn 0 0 1\r\n\
g back\r\nusemtl fur\r\ns 1\r\nf 1/1/1 2/2/1 3/3/1 4/1/1\r\ns off\r\nf 3/3/2 4/1/2 5/2/2\r\n";

    fn parsed() -> (Mesh, ObjSource) {
        parse(TEXTURED.as_bytes().to_vec()).unwrap()
    }

    #[test]
    fn an_undeformed_obj_writes_back_identically() {
        let (mesh, source) = parsed();
        assert_eq!(mesh.faces, vec![[0, 1, 2], [0, 2, 3], [2, 3, 4]]);
        assert_eq!(source.corner_normals, vec![0, 0, 0, 0, 0, 0, 1, 1, 1]);
        let out = write_like(&source, &mesh, &mesh.vertices);
        assert_eq!(String::from_utf8(out).unwrap(), TEXTURED);
    }

    #[test]
    fn only_positions_and_normals_change() {
        let (mesh, source) = parsed();
        // Rotate 90° about x: (x, y, z) ↦ (x, −z, y).
        let moved: Vec<Point3> = mesh.vertices.iter().map(|p| [p[0], 0.0 - p[2], p[1]]).collect();
        let out = String::from_utf8(write_like(&source, &mesh, &moved)).unwrap();
        let lines: Vec<&str> = out.split_inclusive('\n').collect();
        let input: Vec<&str> = TEXTURED.split_inclusive('\n').collect();
        assert_eq!(lines.len(), input.len());
        for (got, was) in lines.iter().zip(&input) {
            if !(was.starts_with("v ") || was.starts_with("vn ")) {
                assert_eq!(got, was);
            }
        }
        assert_eq!(lines[4], "v 1.0 0 0 # x\r\n");
        assert_eq!(lines[5], "v 1 0 1 0.5 0.25 0.125\r\n");
        assert_eq!(lines[7], "v 0.5 -1 0.5\r\n");
        assert_eq!(lines[11], "vn 0 -1 0\r\n");
        let back = parse(out.into_bytes()).unwrap().0;
        assert_eq!(back.vertices, moved);
        assert_eq!(back.faces, mesh.faces);
    }

    #[test]
    fn malformed_normals_are_kept_as_written() {
        let text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 x\nf 1//1 2//1 3//1\n";
        let (mesh, source) = parse(text.as_bytes().to_vec()).unwrap();
        let moved: Vec<Point3> = mesh.vertices.iter().map(|p| [p[0], 0.0 - p[2], p[1]]).collect();
        let out = String::from_utf8(write_like(&source, &mesh, &moved)).unwrap();
        assert!(out.contains("vn 0 0 x\n"), "{out}");
    }
}
