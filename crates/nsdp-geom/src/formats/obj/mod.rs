//! OBJ written back from an OBJ: every line as it was but the positions and the normals.
//!
//! `v` lines get the new coordinates (anything after the third, such as `w` or a colour, stays); `vn` lines get
//! the normals carried with the deformation ([`super::normals`], grouped by the corners that name each `vn`);
//! every other line (`vt`, `o`, `g`, `s`, `mtllib`, `usemtl`, polygons as written, comments, line endings) is
//! copied byte for byte. A coordinate whose value did not change keeps its original text, so an undeformed
//! mesh writes back as the identical file.

use std::fs;
use std::io::{self, Read, Write};

use rayon::prelude::*;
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
    let (len, hash) = stream_blocks(path, io_err, |block| {
        parse_block(&mut parser, block).map_err(|e| e.with_path(path.to_path_buf()))
    })?;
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

/// Bytes of the blocks a file is streamed in (whole lines; a longer line makes its block longer). Tests use
/// small ones, so that their files cross many block and piece borders.
const BLOCK: usize = if cfg!(test) { 1 << 10 } else { 1 << 23 };

/// Bytes of the pieces a block is split into for parsing or writing in parallel (whole lines).
const PIECE: usize = if cfg!(test) { 1 << 6 } else { 1 << 18 };

/// Streams the file at `path` into `each` in blocks of whole lines (the last may lack its `\n`), so memory
/// holds a block, not the file, and returns the file's length and FNV-1a hash (computed beside `each`); `io`
/// turns a read error into the caller's error.
fn stream_blocks<E: Send>(
    path: &Path,
    io: impl Fn(io::Error) -> E,
    mut each: impl FnMut(&[u8]) -> Result<(), E> + Send,
) -> Result<(u64, u64), E> {
    let mut file = fs::File::open(path).map_err(&io)?;
    let (mut buffer, mut filled, mut len, mut hash) = (vec![0u8; BLOCK], 0usize, 0u64, Fnv::new());
    loop {
        if filled == buffer.len() {
            buffer.resize(2 * buffer.len(), 0);
        }
        let read = match file.read(&mut buffer[filled..]) {
            Ok(read) => read,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(io(e)),
        };
        filled += read;
        // A block ends at its last `\n`; at the end of the file, wherever the file does.
        let end = match read {
            0 => filled,
            _ => match buffer[..filled].iter().rposition(|&b| b == b'\n') {
                Some(last) if filled == buffer.len() => last + 1,
                _ => continue,
            },
        };
        if end > 0 {
            let block = &buffer[..end];
            let ((), result) = rayon::join(|| hash.update(block), || each(block));
            result?;
            len += end as u64;
        }
        if read == 0 {
            return Ok((len, hash.0));
        }
        buffer.copy_within(end..filled, 0);
        filled -= end;
    }
}

/// A block's lines in pieces of about [`PIECE`] bytes, each with the lines, `v` and `vn` statements of the
/// block before it (counted in parallel: the same statements the parser and the writer see), and the block's
/// counts.
type Counts = [usize; 3];

fn pieces(block: &[u8]) -> (Vec<(&[u8], Counts)>, Counts) {
    let mut bounds = vec![0];
    while let Some(&from) = bounds.last().filter(|&&b| b < block.len()) {
        let cut = (from + PIECE).min(block.len());
        let end = block[cut..].iter().position(|&b| b == b'\n').map_or(block.len(), |k| cut + k + 1);
        bounds.push(end);
    }
    let slices: Vec<&[u8]> = bounds.windows(2).map(|w| &block[w[0]..w[1]]).collect();
    let counts: Vec<[usize; 3]> = slices
        .par_iter()
        .map(|piece| {
            piece.split_inclusive(|&b| b == b'\n').fold([0; 3], |[lines, v, vn], line| match keyword(line) {
                b"v" => [lines + 1, v + 1, vn],
                b"vn" => [lines + 1, v, vn + 1],
                _ => [lines + 1, v, vn],
            })
        })
        .collect();
    let mut sum = [0; 3];
    let before: Vec<Counts> = counts
        .iter()
        .map(|c| {
            let at = sum;
            sum = [sum[0] + c[0], sum[1] + c[1], sum[2] + c[2]];
            at
        })
        .collect();
    (slices.into_iter().zip(before).collect(), sum)
}

/// Parses a block of whole lines into `parser` (the lines right after those it has seen): its pieces in
/// parallel, each by a parser that starts at the counts before it, appended in order. The first error in the
/// block is the one the line-by-line parse meets first: pieces before it had none.
fn parse_block(parser: &mut ObjParser, block: &[u8]) -> Result<(), GeomError> {
    if block.len() <= PIECE {
        return block.split_inclusive(|&b| b == b'\n').try_for_each(|raw| parse_line(parser, raw));
    }
    let (lines, vertices, normals) = (parser.lines(), parser.vertex_count(), parser.normals);
    let parsed: Vec<Result<ObjParser, GeomError>> = pieces(block)
        .0
        .into_par_iter()
        .map(|(piece, [l, v, vn])| {
            let mut own = parser.piece(lines + l, vertices + v, normals + vn);
            piece.split_inclusive(|&b| b == b'\n').try_for_each(|raw| parse_line(&mut own, raw))?;
            Ok(own)
        })
        .collect();
    for piece in parsed {
        parser.append(piece?);
    }
    Ok(())
}

/// Parses OBJ bytes (as [`Mesh::parse_obj`] does) and keeps them for [`write_like`].
pub(crate) fn parse(text: Vec<u8>) -> Result<(Mesh, ObjSource), GeomError> {
    let mut parser = ObjParser::default();
    parser.track_normals = true;
    parse_block(&mut parser, &text)?;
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
pub(crate) fn write_like(
    source: &ObjSource,
    rest: &Mesh,
    vertices: &[Point3],
    out: &mut (dyn Write + Send),
) -> io::Result<()> {
    let normals = if source.normals.is_empty() {
        Vec::new()
    } else {
        let values: Vec<Point3> = source.normals.iter().map(|n| n.unwrap_or([0.0; 3])).collect();
        let group_of: Vec<u32> = (0..values.len() as u32).collect();
        carry_normals(&rest.vertices, vertices, &rest.faces, &source.corner_normals, &group_of, &values)
    };
    // Line by line, the `v` and `vn` statements counted: the parser accepted this file, so a `v` line has three
    // coordinates and `vertices` its entry.
    let render = |piece: &[u8], mut v: usize, mut vn: usize, out: &mut Vec<u8>| {
        for line in piece.split_inclusive(|&b| b == b'\n') {
            match keyword(line) {
                b"v" if v < vertices.len() => {
                    replace_numbers(line, vertices[v], out);
                    v += 1;
                }
                b"vn" if vn < source.normals.len() => {
                    match source.normals[vn] {
                        Some(_) => replace_numbers(line, normals[vn], out),
                        None => out.extend_from_slice(line),
                    }
                    vn += 1;
                }
                _ => out.extend_from_slice(line),
            }
        }
    };
    // A block's pieces are rendered in parallel and written in order.
    let (mut v, mut vn) = (0usize, 0usize);
    let mut emit = |block: &[u8], out: &mut (dyn Write + Send)| -> io::Result<()> {
        let (pieces, total) = pieces(block);
        let texts: Vec<Vec<u8>> = pieces
            .par_iter()
            .map(|&(piece, [_, dv, dvn])| {
                let mut text = Vec::with_capacity(piece.len() + piece.len() / 4);
                render(piece, v + dv, vn + dvn, &mut text);
                text
            })
            .collect();
        for text in &texts {
            out.write_all(text)?;
        }
        v += total[1];
        vn += total[2];
        Ok(())
    };
    match &source.text {
        Text::Kept(text) => emit(text, out)?,
        Text::File { path, len, hash } => {
            let seen = stream_blocks(path, |e| e, |block| emit(block, &mut *out))?;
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

    /// A file with everything a piece border can cut: relative indices reaching back over borders, polygons,
    /// comments, CRLF and LF, the first `vn` after some faces, corners with and without normals, a last line
    /// without its newline.
    fn mixed_file(rows: usize) -> String {
        let mut text = String::from("# mixed\r\nmtllib a.mtl\n");
        for r in 0..rows {
            let z = r as f32 * 0.25;
            text += &format!("v {z} 0 0\nv {z} 1 0 # c\r\nv {z} 1 1 0.5\nv {z} 0 1\n");
            if r >= rows / 3 {
                text += &format!("vn 0 0 {}\n", r % 3 + 1);
            }
            text += match r % 4 {
                0 => "f -4 -3 -2\n",
                1 => "f -4/1 -3/1 -2/1 -1/1\r\n",
                _ if r >= rows / 3 => "g part\nf -4//-1 -3//-1 -1//1\n",
                _ => "s 1\nf -3 -2 -1\n",
            };
        }
        text + "f 1 2 3"
    }

    /// The line-by-line parse every block and piece must agree with.
    fn parse_by_lines(text: &[u8]) -> Result<(Mesh, CornerNormalsOf), GeomError> {
        let mut parser = ObjParser::default();
        parser.track_normals = true;
        for raw in text.split_inclusive(|&b| b == b'\n') {
            parse_line(&mut parser, raw)?;
        }
        parser.finish_with_normals()
    }

    type CornerNormalsOf = (Vec<u32>, Vec<Option<Point3>>);

    #[test]
    fn pieces_parse_as_lines_do() {
        let text = mixed_file(200);
        assert!(text.len() > 8 * BLOCK && BLOCK > 8 * PIECE, "many blocks and pieces");
        let (mesh, source) = parse(text.clone().into_bytes()).unwrap();
        let (want, (corners, normals)) = parse_by_lines(text.as_bytes()).unwrap();
        assert_eq!(mesh, want);
        assert_eq!(source.corner_normals, corners);
        assert_eq!(source.normals, normals);
        assert!(corners.contains(&u32::MAX) && corners.iter().any(|&c| c != u32::MAX));
        // From a file: streamed in blocks, the same again.
        let dir = std::env::temp_dir().join(format!("nsdp-geom-pieces-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let path = dir.join("mixed.obj");
        fs::write(&path, &text).unwrap();
        let (from_file, file_source) = read(&path).unwrap();
        assert_eq!(from_file, want);
        assert_eq!(file_source.corner_normals, source.corner_normals);
        // Written back: each `v` and `vn` line gets its own vertex's and normal's values.
        // Rotated 90° about x, each vertex also moved along x by its index (no two `v` lines alike).
        let moved: Vec<Point3> =
            want.vertices.iter().enumerate().map(|(i, p)| [p[0] + i as f32, 0.0 - p[2], p[1]]).collect();
        let by_blocks = like(&file_source, &want, &moved);
        assert_eq!(by_blocks, like(&source, &want, &moved));
        let (back, (_, written_normals)) = parse_by_lines(&by_blocks).unwrap();
        assert_eq!(back.vertices, moved);
        let values: Vec<Point3> = normals.iter().map(|n| n.unwrap()).collect();
        let group_of: Vec<u32> = (0..values.len() as u32).collect();
        let carried = carry_normals(&want.vertices, &moved, &want.faces, &corners, &group_of, &values);
        assert_eq!(written_normals, carried.into_iter().map(Some).collect::<Vec<_>>());
        assert!(written_normals != normals, "the normals turned");
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_first_error_is_the_one_lines_meet_first() {
        let text = mixed_file(120);
        let lines: Vec<&str> = text.split_inclusive('\n').collect();
        for (at, bad) in [(5, "v 0 0 x\n"), (lines.len() / 2, "f 0 1 2\n"), (lines.len() - 3, "f -100000 1 2\n")] {
            let mut broken: Vec<&str> = lines.clone();
            broken.insert(at, bad);
            // A second error later on: the first must win.
            broken.insert(broken.len() - 1, "v 1 2\n");
            let broken = broken.concat().into_bytes();
            let want = parse_by_lines(&broken).unwrap_err().to_string();
            assert!(want.contains(&format!("line {}", at + 1)), "{want}");
            assert_eq!(parse(broken).unwrap_err().to_string(), want);
        }
        let forward = format!("{text}\nf 1 2 {}\n", 10_000_000);
        let want = parse_by_lines(forward.as_bytes()).unwrap_err().to_string();
        assert!(want.contains("out of range"), "{want}");
        assert_eq!(parse(forward.into_bytes()).unwrap_err().to_string(), want);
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
