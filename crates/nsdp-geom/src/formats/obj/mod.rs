//! OBJ written back from an OBJ: every line as it was but the positions and the normals.
//!
//! `v` lines get the new coordinates (anything after the third, such as `w` or a colour, stays); `vn` lines get
//! the normals carried with the deformation ([`super::normals`], grouped by the corners that name each `vn`);
//! every other line (`vt`, `o`, `g`, `s`, `mtllib`, `usemtl`, polygons as written, comments, line endings) is
//! copied byte for byte. A coordinate whose value did not change keeps its original text, so an undeformed
//! mesh writes back as the identical file.

use std::fs;
use std::io::{self, BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

mod text;

pub use text::write_obj;
use text::{is_obj_space, ObjParser};

use super::normals::carry_normals;
use crate::{GeomError, Mesh, Point3};

/// The input OBJ (its bytes, or where to read them again), the `vn` index of every triangle corner and the
/// `vn` values.
#[derive(Debug, Clone)]
pub(crate) struct ObjSource {
    text: Text,
    corner_normals: Vec<u32>,
    normals: Vec<Option<Point3>>,
}

/// A file read from disk is not kept in memory (a million-vertex OBJ is ~80 MB of text): the writer reads it
/// again, line by line, and refuses it if its length or FNV-1a hash changed meanwhile.
#[derive(Debug, Clone)]
enum Text {
    Kept(Vec<u8>),
    File { path: PathBuf, len: u64, hash: u64 },
}

pub(crate) fn read(path: &Path) -> Result<(Mesh, ObjSource), GeomError> {
    let mut parser = ObjParser::default();
    parser.track_normals = true;
    let io_err = |source| GeomError::Io { path: path.to_path_buf(), source };
    let (len, hash) =
        stream_lines(path, io_err, |raw| parse_line(&mut parser, raw).map_err(|e| e.with_path(path.to_path_buf())))?;
    let (mesh, (corner_normals, normals)) =
        parser.finish_with_normals().map_err(|e| e.with_path(path.to_path_buf()))?;
    let text = Text::File { path: path.to_path_buf(), len, hash };
    Ok((mesh, ObjSource { text, corner_normals, normals }))
}

impl Mesh {
    /// Read an OBJ file; see [`Mesh::parse_obj`] for what is accepted. Errors name the file and line. The file is
    /// parsed as it streams in, so memory holds the mesh, not its text.
    pub fn read_obj(path: &Path) -> Result<Mesh, GeomError> {
        read(path).map(|(mesh, _)| mesh)
    }
}

/// Streams the file at `path` into `each` a line at a time (each with its `\n`, so memory holds one line), and
/// returns the file's length and FNV-1a hash; `io` turns a read error into the caller's error.
fn stream_lines<E>(
    path: &Path,
    io: impl Fn(io::Error) -> E,
    mut each: impl FnMut(&[u8]) -> Result<(), E>,
) -> Result<(u64, u64), E> {
    let mut reader = BufReader::with_capacity(1 << 16, fs::File::open(path).map_err(&io)?);
    let (mut raw, mut len, mut hash) = (Vec::new(), 0u64, Fnv::new());
    loop {
        raw.clear();
        if reader.read_until(b'\n', &mut raw).map_err(&io)? == 0 {
            return Ok((len, hash.0));
        }
        len += raw.len() as u64;
        hash.update(&raw);
        each(&raw)?;
    }
}

/// Parses OBJ bytes (as [`Mesh::parse_obj`] does) and keeps them for [`write_like`].
pub(crate) fn parse(text: Vec<u8>) -> Result<(Mesh, ObjSource), GeomError> {
    let mut parser = ObjParser::default();
    parser.track_normals = true;
    for raw in text.split_inclusive(|&b| b == b'\n') {
        parse_line(&mut parser, raw)?;
    }
    let (mesh, (corner_normals, normals)) = parser.finish_with_normals()?;
    Ok((mesh, ObjSource { text: Text::Kept(text), corner_normals, normals }))
}

fn parse_line(parser: &mut ObjParser, raw: &[u8]) -> Result<(), GeomError> {
    // Names and comments may be in any 8-bit encoding; numbers are ASCII either way.
    let line = String::from_utf8_lossy(raw);
    parser.line(line.trim_end_matches(['\n', '\r']))
}

/// The source text with `vertices` as positions and the normals carried along (see the module documentation),
/// streamed into `out`.
pub(crate) fn write_like(source: &ObjSource, rest: &Mesh, vertices: &[Point3], out: &mut dyn Write) -> io::Result<()> {
    let normals = if source.normals.is_empty() {
        Vec::new()
    } else {
        let values: Vec<Point3> = source.normals.iter().map(|n| n.unwrap_or([0.0; 3])).collect();
        let group_of: Vec<u32> = (0..values.len() as u32).collect();
        carry_normals(&rest.vertices, vertices, &rest.faces, &source.corner_normals, &group_of, &values)
    };
    let (mut v, mut vn) = (0usize, 0usize);
    let mut scratch = Vec::new();
    let mut emit = |line: &[u8], out: &mut dyn Write| -> io::Result<()> {
        match keyword(line) {
            // The parser accepted this file, so a `v` line has three coordinates and `vertices` its entry.
            b"v" if v < vertices.len() => {
                scratch.clear();
                replace_numbers(line, vertices[v], &mut scratch);
                v += 1;
                out.write_all(&scratch)
            }
            b"vn" if vn < source.normals.len() => {
                vn += 1;
                match source.normals[vn - 1] {
                    Some(_) => {
                        scratch.clear();
                        replace_numbers(line, normals[vn - 1], &mut scratch);
                        out.write_all(&scratch)
                    }
                    None => out.write_all(line),
                }
            }
            _ => out.write_all(line),
        }
    };
    match &source.text {
        Text::Kept(text) => {
            for line in text.split_inclusive(|&b| b == b'\n') {
                emit(line, out)?;
            }
        }
        Text::File { path, len, hash } => {
            let seen = stream_lines(path, |e| e, |raw| emit(raw, &mut *out))?;
            if seen != (*len, *hash) {
                return Err(io::Error::other(format!(
                    "the input {} changed while nsdp worked on it (write another format, or run again)",
                    path.display()
                )));
            }
        }
    }
    Ok(())
}

/// FNV-1a, 64 bit: a cheap fingerprint of the input file.
struct Fnv(u64);

impl Fnv {
    fn new() -> Fnv {
        Fnv(0xcbf2_9ce4_8422_2325)
    }

    fn update(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ b as u64).wrapping_mul(0x0100_0000_01b3);
        }
    }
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

    fn like(source: &ObjSource, rest: &Mesh, vertices: &[Point3]) -> Vec<u8> {
        let mut out = Vec::new();
        write_like(source, rest, vertices, &mut out).unwrap();
        out
    }

    fn parsed() -> (Mesh, ObjSource) {
        parse(TEXTURED.as_bytes().to_vec()).unwrap()
    }

    #[test]
    fn an_undeformed_obj_writes_back_identically() {
        let (mesh, source) = parsed();
        assert_eq!(mesh.faces, vec![[0, 1, 2], [0, 2, 3], [2, 3, 4]]);
        assert_eq!(source.corner_normals, vec![0, 0, 0, 0, 0, 0, 1, 1, 1]);
        let out = like(&source, &mesh, &mesh.vertices);
        assert_eq!(String::from_utf8(out).unwrap(), TEXTURED);
    }

    #[test]
    fn only_positions_and_normals_change() {
        let (mesh, source) = parsed();
        // Rotate 90° about x: (x, y, z) ↦ (x, −z, y).
        let moved: Vec<Point3> = mesh.vertices.iter().map(|p| [p[0], 0.0 - p[2], p[1]]).collect();
        let out = String::from_utf8(like(&source, &mesh, &moved)).unwrap();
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
    fn a_file_is_read_again_when_written_and_refused_if_it_changed() {
        let dir = std::env::temp_dir().join(format!("nsdp-geom-obj-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let path = dir.join("in.obj");
        fs::write(&path, TEXTURED).unwrap();
        let (mesh, source) = read(&path).unwrap();
        assert!(matches!(source.text, Text::File { .. }), "a file is not kept in memory");
        assert_eq!(like(&source, &mesh, &mesh.vertices), TEXTURED.as_bytes());
        fs::write(&path, TEXTURED.replace("usemtl fur", "usemtl fox")).unwrap();
        let mut out = Vec::new();
        let e = write_like(&source, &mesh, &mesh.vertices, &mut out).unwrap_err().to_string();
        assert!(e.contains("changed while nsdp worked on it"), "{e}");
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn malformed_normals_are_kept_as_written() {
        let text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 x\nf 1//1 2//1 3//1\n";
        let (mesh, source) = parse(text.as_bytes().to_vec()).unwrap();
        let moved: Vec<Point3> = mesh.vertices.iter().map(|p| [p[0], 0.0 - p[2], p[1]]).collect();
        let out = String::from_utf8(like(&source, &mesh, &moved)).unwrap();
        assert!(out.contains("vn 0 0 x\n"), "{out}");
    }
}
