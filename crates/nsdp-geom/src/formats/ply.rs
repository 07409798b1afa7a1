//! PLY (ascii, binary little- and big-endian) in and out (SPEC 9).
//!
//! Hand-written rather than a crate: a PLY written back from a PLY must be the input byte for byte but for the
//! positions and normals, which a reader that decodes to values and encodes them again cannot promise. So
//! [`parse`] keeps the file and where its `vertex` records start; [`write_like`] copies the file and overwrites
//! `x y z` (and `nx ny nz`) in place, in their declared types and byte order, or for ascii token for token,
//! keeping a value's original bytes or text wherever the value did not change.
//!
//! Read: element `vertex` with scalar `x y z` (any numeric type), element `face` with the list `vertex_indices`
//! (or `vertex_index`) of any integer types, polygons fan-triangulated as (0, i, i + 1) in file order. Names and
//! keywords are case-exact, as in the PLY spec. Records are numbered from 0 in errors, as PLY indices are.
//!
//! After the last element, binary bytes are tolerated and written back as they were (padding cannot be told from
//! data), and so is ascii whitespace; an ascii value there is an error, since it means the header's counts do
//! not match the data. Integer-typed positions or normals are read as numbers and written back as `float` (a
//! deformed position is no integer); the header then says so in a comment.
//!
//! Normals are the vertex's scalar `nx ny nz` (all three, or none is taken). A written normal is recomputed as
//! [`super::normals`] says, but only where a face it averages over moved: an unchanged neighbourhood keeps the
//! file's normal as it was, so a file written with its own positions is the input byte for byte.

use std::ops::Range;

use super::normals::{carry_normals, vertex_normal_groups};
use crate::{Mesh, Point3};

/// The names of the position and normal properties of element `vertex`; slot `s < 3` is position axis `s`,
/// slot `s >= 3` normal axis `s - 3`.
const SLOTS: [&str; 6] = ["x", "y", "z", "nx", "ny", "nz"];

/// The list property of element `face` that holds a polygon, in order of preference.
const INDEX_LISTS: [&str; 2] = ["vertex_indices", "vertex_index"];

/// How the body after `end_header` is encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Encoding {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

/// A PLY scalar type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    /// The type of a PLY type name: the original names and the sized ones of later writers.
    fn from_name(name: &str) -> Option<Scalar> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    /// The PLY 1.0 name, for messages.
    fn name(self) -> &'static str {
        match self {
            Scalar::I8 => "char",
            Scalar::U8 => "uchar",
            Scalar::I16 => "short",
            Scalar::U16 => "ushort",
            Scalar::I32 => "int",
            Scalar::U32 => "uint",
            Scalar::F32 => "float",
            Scalar::F64 => "double",
        }
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn is_integer(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }

    /// The type a position or normal of this type is written as: itself, or `float` for an integer type.
    fn written_as(self) -> Scalar {
        if self.is_integer() {
            Scalar::F32
        } else {
            self
        }
    }

    /// Decodes one value from exactly `self.size()` bytes (every PLY scalar is exact in f64).
    fn decode(self, raw: &[u8], big_endian: bool) -> f64 {
        let mut b = [0u8; 8];
        let n = self.size().min(raw.len());
        b[..n].copy_from_slice(&raw[..n]);
        if big_endian {
            b[..n].reverse();
        }
        match self {
            Scalar::I8 => b[0] as i8 as f64,
            Scalar::U8 => b[0] as f64,
            Scalar::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            Scalar::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            Scalar::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Scalar::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Scalar::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Scalar::F64 => f64::from_le_bytes(b),
        }
    }

    /// Appends `value` in this type (integers saturate; only floats are written by nsdp).
    fn encode(self, value: f64, big_endian: bool, out: &mut Vec<u8>) {
        let mut b = [0u8; 8];
        let n = self.size();
        match self {
            Scalar::I8 => b[0] = value as i8 as u8,
            Scalar::U8 => b[0] = value as u8,
            Scalar::I16 => b[..2].copy_from_slice(&(value as i16).to_le_bytes()),
            Scalar::U16 => b[..2].copy_from_slice(&(value as u16).to_le_bytes()),
            Scalar::I32 => b[..4].copy_from_slice(&(value as i32).to_le_bytes()),
            Scalar::U32 => b[..4].copy_from_slice(&(value as u32).to_le_bytes()),
            Scalar::F32 => b[..4].copy_from_slice(&(value as f32).to_le_bytes()),
            Scalar::F64 => b = value.to_le_bytes(),
        }
        if big_endian {
            b[..n].reverse();
        }
        out.extend_from_slice(&b[..n]);
    }

    /// Parses an ascii token: integers exactly and in range, `float` straight to f32 (no double rounding).
    fn parse(self, token: &[u8]) -> Option<f64> {
        let text = std::str::from_utf8(token).ok()?;
        let int = |lo: i64, hi: i64| text.parse::<i64>().ok().filter(|v| (lo..=hi).contains(v)).map(|v| v as f64);
        match self {
            Scalar::I8 => int(i8::MIN as i64, i8::MAX as i64),
            Scalar::U8 => int(0, u8::MAX as i64),
            Scalar::I16 => int(i16::MIN as i64, i16::MAX as i64),
            Scalar::U16 => int(0, u16::MAX as i64),
            Scalar::I32 => int(i32::MIN as i64, i32::MAX as i64),
            Scalar::U32 => int(0, u32::MAX as i64),
            Scalar::F32 => text.parse::<f32>().ok().map(f64::from),
            Scalar::F64 => text.parse::<f64>().ok(),
        }
    }

    /// Appends ascii text for a new value: the shortest text that reads back as the same value of this type.
    fn format(self, value: f32, out: &mut Vec<u8>) {
        use std::io::Write as _;
        // Writing to a Vec cannot fail.
        let _ = match self {
            Scalar::F64 => write!(out, "{}", value as f64),
            _ => write!(out, "{value}"),
        };
    }
}

/// A property's type: one scalar, or a list of `item`s preceded by its length of type `count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug, Clone)]
struct Property {
    name: String,
    kind: Kind,
    /// Index of its line in the header.
    line: usize,
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: u64,
    properties: Vec<Property>,
}

impl Element {
    fn property(&self, name: &str) -> Option<(usize, &Property)> {
        self.properties.iter().enumerate().find(|(_, p)| p.name == name)
    }

    /// The fewest bytes one record can take: binary, its scalars and list counts; ascii, one character per value
    /// and a separator between values.
    fn min_record_bytes(&self, encoding: Encoding) -> usize {
        match encoding {
            Encoding::Ascii => 2 * self.properties.len(),
            _ => self
                .properties
                .iter()
                .map(|p| match p.kind {
                    Kind::Scalar(s) | Kind::List { count: s, .. } => s.size(),
                })
                .sum(),
        }
    }
}

#[derive(Debug, Clone)]
struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
    /// Byte range of each header line, line ending included.
    lines: Vec<Range<usize>>,
    /// Where the body starts: just after the `end_header` line.
    body_start: usize,
}

/// Everything a PLY held besides positions and faces: the file itself, and where its vertex records are.
#[derive(Debug, Clone)]
pub(crate) struct PlySource {
    bytes: Vec<u8>,
    header: Header,
    /// Index of element `vertex` in `header.elements`.
    vertex: usize,
    /// Byte offset of the vertex records (ascii: the end of the previous element's last value).
    vertex_start: usize,
    /// The slot (see [`SLOTS`]) of each vertex property, if it is a position or normal component.
    slots: Vec<Option<usize>>,
    /// The file's vertex normals, when it has `nx ny nz`.
    rest_normals: Option<Vec<Point3>>,
}

impl PlySource {
    fn is_binary(&self) -> bool {
        self.header.encoding != Encoding::Ascii
    }

    fn big_endian(&self) -> bool {
        self.header.encoding == Encoding::BinaryBigEndian
    }
}

/// Parses a PLY file's bytes.
pub(crate) fn parse(bytes: &[u8]) -> Result<(Mesh, PlySource), String> {
    let header = parse_header(bytes)?;
    let vertex = find_element(&header, "vertex").ok_or("no element `vertex`")?;
    let vertex_element = &header.elements[vertex];
    if vertex_element.count > u32::MAX as u64 {
        return Err(format!("{} vertices; at most 2^32 - 1 are supported", vertex_element.count));
    }
    let mut slots = vec![None; vertex_element.properties.len()];
    for (slot, name) in SLOTS.iter().enumerate().take(3) {
        match vertex_element.property(name) {
            None => return Err(format!("element `vertex` has no property `{name}`")),
            Some((_, p)) if matches!(p.kind, Kind::List { .. }) => {
                return Err(format!("property `{name}` of element `vertex` is a list, not a number"));
            }
            Some((i, _)) => slots[i] = Some(slot),
        }
    }
    let normals: Vec<_> = SLOTS[3..].iter().filter_map(|name| vertex_element.property(name)).collect();
    let has_normals = normals.len() == 3 && normals.iter().all(|(_, p)| matches!(p.kind, Kind::Scalar(_)));
    if has_normals {
        for (k, (i, _)) in normals.iter().enumerate() {
            slots[*i] = Some(3 + k);
        }
    }
    let (face, index_list) = face_list(&header)?;

    let shape = Shape { vertex, slots: &slots, has_normals, face, index_list };
    let body = match header.encoding {
        Encoding::Ascii => {
            let mut values = AsciiValues::new(bytes, header.body_start, header.lines.len() + 1);
            let body = read_body(&header, &shape, &mut values)?;
            if let Some((start, end)) = values.token() {
                return Err(format!(
                    "line {}: `{}` after the last element (do the header's element counts match the data?)",
                    values.line,
                    String::from_utf8_lossy(&bytes[start..end])
                ));
            }
            body
        }
        encoding => {
            let mut values =
                BinaryValues { bytes, pos: header.body_start, big_endian: encoding == Encoding::BinaryBigEndian };
            read_body(&header, &shape, &mut values)?
        }
    };
    let source = PlySource {
        bytes: bytes.to_vec(),
        header,
        vertex,
        vertex_start: body.vertex_start,
        slots,
        rest_normals: has_normals.then_some(body.normals),
    };
    Ok((Mesh { vertices: body.vertices, faces: body.faces }, source))
}

fn find_element(header: &Header, name: &str) -> Option<usize> {
    header.elements.iter().position(|e| e.name == name)
}

/// Element `face` and the index of its polygon list.
fn face_list(header: &Header) -> Result<(usize, usize), String> {
    let Some(face) = find_element(header, "face") else {
        return Err(if find_element(header, "tristrips").is_some() {
            "triangle strips (element `tristrips`) are not supported; an element `face` is needed".to_string()
        } else {
            "no element `face` (a mesh needs faces)".to_string()
        });
    };
    let element = &header.elements[face];
    let Some((index, property)) = INDEX_LISTS.iter().find_map(|name| element.property(name)) else {
        return Err("element `face` has no list property `vertex_indices` (or `vertex_index`)".to_string());
    };
    match property.kind {
        Kind::List { item, .. } if item.is_integer() => Ok((face, index)),
        Kind::List { item, .. } => {
            Err(format!("list `{}` of element `face` holds {}, not integers", property.name, item.name()))
        }
        Kind::Scalar(_) => Err(format!("property `{}` of element `face` is not a list", property.name)),
    }
}

fn parse_header(bytes: &[u8]) -> Result<Header, String> {
    const NOT_PLY: &str = "not a PLY file (it does not start with the line `ply`)";
    let mut lines: Vec<Range<usize>> = Vec::new();
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut pos = 0;
    loop {
        if pos >= bytes.len() {
            return Err(if lines.is_empty() {
                NOT_PLY.to_string()
            } else {
                "the header has no end_header line".into()
            });
        }
        let end = bytes[pos..].iter().position(|&b| b == b'\n').map_or(bytes.len(), |n| pos + n + 1);
        let text = String::from_utf8_lossy(&bytes[pos..end]);
        let line_no = lines.len() + 1;
        lines.push(pos..end);
        pos = end;
        let at = |message: String| format!("header line {line_no}: {message}");
        let mut tokens = text.split_ascii_whitespace();
        if line_no == 1 {
            if text.trim_end_matches(['\n', '\r']) != "ply" {
                return Err(NOT_PLY.to_string());
            }
            continue;
        }
        match tokens.next() {
            None | Some("comment") | Some("obj_info") => {}
            Some("format") => {
                if encoding.is_some() {
                    return Err(at("a second format line".into()));
                }
                encoding = Some(match tokens.next() {
                    Some("ascii") => Encoding::Ascii,
                    Some("binary_little_endian") => Encoding::BinaryLittleEndian,
                    Some("binary_big_endian") => Encoding::BinaryBigEndian,
                    other => {
                        return Err(at(format!(
                            "unsupported format `{}` (known: ascii, binary_little_endian, binary_big_endian)",
                            other.unwrap_or("")
                        )))
                    }
                });
                let version = tokens.next().unwrap_or("");
                if version.parse::<f64>() != Ok(1.0) {
                    return Err(at(format!("unsupported PLY version `{version}` (only 1.0)")));
                }
            }
            Some("element") => {
                let (Some(name), Some(count)) = (tokens.next(), tokens.next()) else {
                    return Err(at("an element needs a name and a count".into()));
                };
                let count = match count.parse::<u64>() {
                    Ok(n) => n,
                    Err(_) if count.starts_with('-') => {
                        return Err(at(format!("element `{name}` has a negative count {count}")))
                    }
                    Err(_) => return Err(at(format!("element `{name}` count `{count}` is not a number"))),
                };
                if matches!(name, "vertex" | "face") && elements.iter().any(|e| e.name == name) {
                    return Err(at(format!("a second element `{name}`")));
                }
                elements.push(Element { name: name.to_string(), count, properties: Vec::new() });
            }
            Some("property") => {
                let Some(element) = elements.last_mut() else {
                    return Err(at("a property before any element".into()));
                };
                let scalar = |name: Option<&str>| {
                    let name = name.unwrap_or("");
                    Scalar::from_name(name).ok_or_else(|| at(format!("unknown property type `{name}`")))
                };
                let kind = match tokens.next() {
                    Some("list") => {
                        let count = scalar(tokens.next())?;
                        if !count.is_integer() {
                            return Err(at(format!("list length type `{}` is not an integer type", count.name())));
                        }
                        Kind::List { count, item: scalar(tokens.next())? }
                    }
                    name => Kind::Scalar(scalar(name)?),
                };
                let Some(name) = tokens.next() else {
                    return Err(at("a property without a name".into()));
                };
                if element.property(name).is_some() {
                    return Err(at(format!("element `{}` has two properties `{name}`", element.name)));
                }
                element.properties.push(Property { name: name.to_string(), kind, line: line_no - 1 });
            }
            Some("end_header") => break,
            Some(other) => return Err(at(format!("unknown header keyword `{other}`"))),
        }
    }
    let encoding = encoding.ok_or("the header has no format line")?;
    Ok(Header { encoding, elements, lines, body_start: pos })
}

/// What [`read_body`] needs to know of the header, found by [`parse`].
struct Shape<'a> {
    vertex: usize,
    slots: &'a [Option<usize>],
    has_normals: bool,
    face: usize,
    index_list: usize,
}

/// The body's content.
struct Body {
    vertices: Vec<Point3>,
    normals: Vec<Point3>,
    faces: Vec<[u32; 3]>,
    vertex_start: usize,
}

/// Why a value could not be read.
enum Fail {
    /// The data ended.
    End,
    /// The value is malformed; the message says how.
    Bad(String),
}

/// The values of a body, one after another, ascii or binary.
trait Values {
    /// The next value, read as `ty`.
    fn next(&mut self, ty: Scalar) -> Result<f64, Fail>;
    /// Skips `n` values of type `ty`.
    fn skip(&mut self, n: u64, ty: Scalar) -> Result<(), Fail>;
    /// Byte offset of the next unread byte.
    fn pos(&self) -> usize;
    /// Bytes left.
    fn left(&self) -> usize;
    /// Where the last value was, for messages: ` (line N)` for ascii.
    fn place(&self) -> String;

    /// A list's length, read as `ty`.
    fn list_len(&mut self, ty: Scalar) -> Result<u64, Fail> {
        let n = self.next(ty)?;
        if n < 0.0 {
            return Err(Fail::Bad(format!("list length {n} is negative")));
        }
        Ok(n as u64)
    }
}

struct BinaryValues<'a> {
    bytes: &'a [u8],
    pos: usize,
    big_endian: bool,
}

impl Values for BinaryValues<'_> {
    fn next(&mut self, ty: Scalar) -> Result<f64, Fail> {
        let raw = self.bytes.get(self.pos..self.pos + ty.size()).ok_or(Fail::End)?;
        self.pos += ty.size();
        Ok(ty.decode(raw, self.big_endian))
    }

    fn skip(&mut self, n: u64, ty: Scalar) -> Result<(), Fail> {
        let len = n.checked_mul(ty.size() as u64).filter(|&len| len <= self.left() as u64).ok_or(Fail::End)?;
        self.pos += len as usize;
        Ok(())
    }

    fn pos(&self) -> usize {
        self.pos
    }

    fn left(&self) -> usize {
        self.bytes.len().saturating_sub(self.pos)
    }

    fn place(&self) -> String {
        String::new()
    }
}

struct AsciiValues<'a> {
    bytes: &'a [u8],
    pos: usize,
    /// 1-based line of the last token.
    line: usize,
    /// 1-based line at `pos`.
    line_at_pos: usize,
}

impl<'a> AsciiValues<'a> {
    fn new(bytes: &'a [u8], pos: usize, line: usize) -> AsciiValues<'a> {
        AsciiValues { bytes, pos, line, line_at_pos: line }
    }

    /// The byte range of the next whitespace-separated token.
    fn token(&mut self) -> Option<(usize, usize)> {
        let rest = self.bytes.get(self.pos..)?;
        let skip = rest.iter().position(|b| !b.is_ascii_whitespace())?;
        self.line_at_pos += rest[..skip].iter().filter(|&&b| b == b'\n').count();
        let start = self.pos + skip;
        let len = self.bytes[start..].iter().position(|b| b.is_ascii_whitespace()).unwrap_or(self.bytes.len() - start);
        self.pos = start + len;
        self.line = self.line_at_pos;
        Some((start, start + len))
    }

    fn value(&mut self, ty: Scalar) -> Result<(f64, (usize, usize)), Fail> {
        let (start, end) = self.token().ok_or(Fail::End)?;
        let token = &self.bytes[start..end];
        match ty.parse(token) {
            Some(v) => Ok((v, (start, end))),
            None => Err(Fail::Bad(format!("`{}` is not a valid {}", String::from_utf8_lossy(token), ty.name()))),
        }
    }
}

impl Values for AsciiValues<'_> {
    fn next(&mut self, ty: Scalar) -> Result<f64, Fail> {
        self.value(ty).map(|(v, _)| v)
    }

    fn skip(&mut self, n: u64, ty: Scalar) -> Result<(), Fail> {
        for _ in 0..n {
            self.next(ty)?;
        }
        Ok(())
    }

    fn pos(&self) -> usize {
        self.pos
    }

    fn left(&self) -> usize {
        self.bytes.len().saturating_sub(self.pos)
    }

    fn place(&self) -> String {
        format!(" (line {})", self.line)
    }
}

/// Reads every element's records; keeps positions, normals and triangulated faces.
fn read_body(header: &Header, shape: &Shape, values: &mut impl Values) -> Result<Body, String> {
    let vertex_count = header.elements[shape.vertex].count;
    let mut body = Body { vertices: Vec::new(), normals: Vec::new(), faces: Vec::new(), vertex_start: 0 };
    let mut polygon: Vec<u32> = Vec::new();
    for (e, element) in header.elements.iter().enumerate() {
        if e == shape.vertex {
            body.vertex_start = values.pos();
        }
        if element.properties.is_empty() {
            continue;
        }
        // Never reserve more records than the bytes left could hold.
        let room = (values.left() / element.min_record_bytes(header.encoding).max(1)) as u64;
        let reserve = element.count.min(room) as usize;
        if e == shape.vertex {
            body.vertices.reserve(reserve);
            if shape.has_normals {
                body.normals.reserve(reserve);
            }
        } else if e == shape.face {
            body.faces.reserve(reserve);
        }
        let name = &element.name;
        for record in 0..element.count {
            let result = if e == shape.vertex {
                read_vertex(element, shape, values, &mut body)
            } else if e == shape.face {
                read_face(element, shape.index_list, vertex_count, values, &mut polygon, &mut body.faces)
            } else {
                skip_record(element, values)
            };
            result.map_err(|fail| match fail {
                Fail::End => format!("truncated: the data ends in {name} {record} of {}", element.count),
                Fail::Bad(message) => format!("{name} {record}{}: {message}", values.place()),
            })?;
        }
    }
    Ok(body)
}

fn read_vertex(element: &Element, shape: &Shape, values: &mut impl Values, body: &mut Body) -> Result<(), Fail> {
    let mut slot_values = [0.0f64; 6];
    for (property, slot) in element.properties.iter().zip(shape.slots) {
        match property.kind {
            Kind::Scalar(ty) => {
                let v = values.next(ty)?;
                if let Some(s) = *slot {
                    slot_values[s] = v;
                }
            }
            Kind::List { count, item } => {
                let n = values.list_len(count)?;
                values.skip(n, item)?;
            }
        }
    }
    let mut position = [0.0f32; 3];
    for (axis, p) in position.iter_mut().enumerate() {
        *p = slot_values[axis] as f32;
        if !p.is_finite() {
            return Err(Fail::Bad(format!(
                "coordinate {} = {:?} is not a finite float",
                SLOTS[axis], slot_values[axis]
            )));
        }
    }
    body.vertices.push(position);
    if shape.has_normals {
        body.normals.push([slot_values[3] as f32, slot_values[4] as f32, slot_values[5] as f32]);
    }
    Ok(())
}

fn read_face(
    element: &Element,
    index_list: usize,
    vertex_count: u64,
    values: &mut impl Values,
    polygon: &mut Vec<u32>,
    faces: &mut Vec<[u32; 3]>,
) -> Result<(), Fail> {
    for (p, property) in element.properties.iter().enumerate() {
        match property.kind {
            Kind::List { count, item } if p == index_list => {
                let n = values.list_len(count)?;
                if n < 3 {
                    return Err(Fail::Bad(format!("a face of {n} vertices; at least 3 are needed")));
                }
                if n > values.left() as u64 {
                    return Err(Fail::End); // every value takes a byte at least
                }
                polygon.clear();
                for _ in 0..n {
                    let index = values.next(item)?;
                    if index < 0.0 || index >= vertex_count as f64 {
                        return Err(Fail::Bad(format!(
                            "vertex index {index} is out of range ({vertex_count} vertices)"
                        )));
                    }
                    polygon.push(index as u32);
                }
                for pair in polygon[1..].windows(2) {
                    faces.push([polygon[0], pair[0], pair[1]]);
                }
            }
            Kind::Scalar(ty) => values.skip(1, ty)?,
            Kind::List { count, item } => {
                let n = values.list_len(count)?;
                values.skip(n, item)?;
            }
        }
    }
    Ok(())
}

fn skip_record(element: &Element, values: &mut impl Values) -> Result<(), Fail> {
    for property in &element.properties {
        match property.kind {
            Kind::Scalar(ty) => values.skip(1, ty)?,
            Kind::List { count, item } => {
                let n = values.list_len(count)?;
                values.skip(n, item)?;
            }
        }
    }
    Ok(())
}

/// The input PLY with `vertices` as positions (same encoding, every other property kept, normals recomputed).
pub(crate) fn write_like(source: &PlySource, rest: &Mesh, vertices: &[Point3]) -> Vec<u8> {
    // `parse` checked the records, so this only fails for a `rest` or `vertices` that do not belong to `source`;
    // the plain mesh is then the faithful answer.
    written_like(source, rest, vertices)
        .unwrap_or_else(|| write_plain(&Mesh { vertices: vertices.to_vec(), faces: rest.faces.clone() }))
}

fn written_like(source: &PlySource, rest: &Mesh, vertices: &[Point3]) -> Option<Vec<u8>> {
    let element = &source.header.elements[source.vertex];
    let count = element.count as usize;
    if vertices.len() != count || rest.vertices.len() != count {
        return None;
    }
    let normals = new_normals(source, rest, vertices)?;
    // The new value of slot `s` of vertex `i`, or `None` to keep the file's.
    let new_value = |i: usize, s: usize| match s {
        0..=2 => Some(vertices[i][s]),
        _ => normals[i].map(|n| n[s - 3]),
    };
    let mut out = Vec::with_capacity(source.bytes.len() + 64);
    write_header(source, &mut out);
    out.extend_from_slice(source.bytes.get(source.header.body_start..source.vertex_start)?);
    let bytes = &source.bytes[..];
    if source.is_binary() {
        let big_endian = source.big_endian();
        let mut pos = source.vertex_start;
        for i in 0..count {
            for (property, slot) in element.properties.iter().zip(&source.slots) {
                let len = binary_len(bytes, pos, property.kind, big_endian)?;
                let raw = bytes.get(pos..pos.checked_add(len)?)?;
                pos += len;
                match (property.kind, *slot) {
                    (Kind::Scalar(ty), Some(s)) => {
                        let old = ty.decode(raw, big_endian);
                        let new = new_value(i, s).filter(|v| v.to_bits() != (old as f32).to_bits());
                        match new {
                            None if ty.written_as() == ty => out.extend_from_slice(raw),
                            None => ty.written_as().encode(old, big_endian, &mut out),
                            Some(v) => ty.written_as().encode(v as f64, big_endian, &mut out),
                        }
                    }
                    _ => out.extend_from_slice(raw),
                }
            }
        }
        out.extend_from_slice(bytes.get(pos..)?);
    } else {
        // Copy the text up to each changed token, then the new token; what follows the last one as it was.
        let mut values = AsciiValues::new(bytes, source.vertex_start, 0);
        let mut copied = source.vertex_start;
        for i in 0..count {
            for (property, slot) in element.properties.iter().zip(&source.slots) {
                match (property.kind, *slot) {
                    (Kind::Scalar(ty), Some(s)) => {
                        let (old, (start, end)) = values.value(ty).ok()?;
                        if let Some(v) = new_value(i, s).filter(|v| v.to_bits() != (old as f32).to_bits()) {
                            out.extend_from_slice(bytes.get(copied..start)?);
                            ty.written_as().format(v, &mut out);
                            copied = end;
                        }
                    }
                    (Kind::Scalar(ty), None) => values.skip(1, ty).ok()?,
                    (Kind::List { count, item }, _) => {
                        let n = values.list_len(count).ok()?;
                        values.skip(n, item).ok()?;
                    }
                }
            }
        }
        out.extend_from_slice(bytes.get(copied..)?);
    }
    Some(out)
}

/// The byte length of a binary property value at `pos`.
fn binary_len(bytes: &[u8], pos: usize, kind: Kind, big_endian: bool) -> Option<usize> {
    match kind {
        Kind::Scalar(ty) => Some(ty.size()),
        Kind::List { count, item } => {
            let n = count.decode(bytes.get(pos..pos.checked_add(count.size())?)?, big_endian);
            let n = usize::try_from(n as u64).ok()?;
            n.checked_mul(item.size())?.checked_add(count.size())
        }
    }
}

/// The header as it was; integer-typed positions or normals become `float`, with a comment saying so.
fn write_header(source: &PlySource, out: &mut Vec<u8>) {
    let header = &source.header;
    let element = &header.elements[source.vertex];
    let retyped: Vec<&Property> = element
        .properties
        .iter()
        .zip(&source.slots)
        .filter(|(p, slot)| slot.is_some() && matches!(p.kind, Kind::Scalar(ty) if ty.is_integer()))
        .map(|(p, _)| p)
        .collect();
    if retyped.is_empty() {
        out.extend_from_slice(&source.bytes[..header.body_start]);
        return;
    }
    let last = header.lines.len().saturating_sub(1);
    for (i, range) in header.lines.iter().enumerate() {
        let raw = &source.bytes[range.clone()];
        let ending: &[u8] = if raw.ends_with(b"\r\n") { b"\r\n" } else { b"\n" };
        if i == last {
            let names: Vec<&str> = retyped.iter().map(|p| p.name.as_str()).collect();
            out.extend_from_slice(
                format!("comment nsdp: vertex {} were integers, written as float", names.join(" ")).as_bytes(),
            );
            out.extend_from_slice(ending);
        }
        match retyped.iter().find(|p| p.line == i) {
            Some(p) => {
                out.extend_from_slice(format!("property float {}", p.name).as_bytes());
                out.extend_from_slice(ending);
            }
            None => out.extend_from_slice(raw),
        }
    }
}

/// The new normal of each vertex, carried with the deformation ([`carry_normals`]: turned by the smallest
/// rotation of its group's surface normal), `None` where the file's stays: every vertex when the file has no
/// normals, and a vertex whose normal does not change (its group did not turn, or has no area). Integer-typed
/// normals become float ones, so every normal is then written, as a unit vector.
fn new_normals(source: &PlySource, rest: &Mesh, vertices: &[Point3]) -> Option<Vec<Option<Point3>>> {
    let Some(rest_normals) = &source.rest_normals else {
        return Some(vec![None; vertices.len()]);
    };
    let element = &source.header.elements[source.vertex];
    let integer = element
        .properties
        .iter()
        .zip(&source.slots)
        .any(|(p, slot)| matches!((p.kind, slot), (Kind::Scalar(ty), Some(3..)) if ty.is_integer()));
    let n = vertices.len();
    if rest_normals.len() != n || rest.faces.iter().flatten().any(|&v| v as usize >= n) {
        return None;
    }
    let (group, _) = vertex_normal_groups(&rest.vertices, rest_normals);
    let corner_group: Vec<u32> = rest.faces.iter().flatten().map(|&v| group[v as usize]).collect();
    let carried = carry_normals(&rest.vertices, vertices, &rest.faces, &corner_group, &group, rest_normals);
    let same = |a: Point3, b: Point3| a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits());
    Some(
        carried
            .iter()
            .zip(rest_normals)
            .map(|(&new, &old)| match (same(new, old), integer) {
                (true, false) => None,
                (_, true) => Some(unit(new)),
                (false, false) => Some(new),
            })
            .collect(),
    )
}

fn unit(n: Point3) -> Point3 {
    let length = n.iter().map(|&c| c as f64 * c as f64).sum::<f64>().sqrt();
    if length > 0.0 && length.is_finite() {
        n.map(|c| (c as f64 / length) as f32)
    } else {
        [0.0; 3]
    }
}

/// A plain binary little-endian PLY: float x, y, z and uchar-counted int faces.
pub(crate) fn write_plain(mesh: &Mesh) -> Vec<u8> {
    let header = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty float x\nproperty float y\n\
         property float z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
        mesh.vertices.len(),
        mesh.faces.len()
    );
    let mut out = Vec::with_capacity(header.len() + 12 * mesh.vertices.len() + 13 * mesh.faces.len());
    out.extend_from_slice(header.as_bytes());
    for v in &mesh.vertices {
        for c in v {
            out.extend_from_slice(&c.to_le_bytes());
        }
    }
    for f in &mesh.faces {
        out.push(3);
        for &i in f {
            out.extend_from_slice(&i32::try_from(i).unwrap_or(i32::MAX).to_le_bytes());
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const F: Scalar = Scalar::F32;
    const D: Scalar = Scalar::F64;
    const UC: Scalar = Scalar::U8;
    const I: Scalar = Scalar::I32;

    /// A PLY file: `ply`, the format line, `header` (without `end_header`), then `records`, each value written in
    /// its type (ascii: one record a line, values as Rust prints them).
    fn ply(format: &str, header: &str, records: &[Vec<(Scalar, f64)>]) -> Vec<u8> {
        let mut out = format!("ply\nformat {format} 1.0\n{header}end_header\n").into_bytes();
        for record in records {
            let text: Vec<String> = record
                .iter()
                .map(|&(ty, v)| match ty {
                    Scalar::F32 => format!("{}", v as f32),
                    Scalar::F64 => format!("{v}"),
                    _ => format!("{}", v as i64),
                })
                .collect();
            match format {
                "ascii" => out.extend_from_slice(format!("{}\n", text.join(" ")).as_bytes()),
                _ => {
                    for &(ty, v) in record {
                        ty.encode(v, format == "binary_big_endian", &mut out);
                    }
                }
            }
        }
        out
    }

    const FORMATS: [&str; 3] = ["ascii", "binary_little_endian", "binary_big_endian"];

    /// A record of a position in floats.
    fn xyz(p: Point3) -> Vec<(Scalar, f64)> {
        p.iter().map(|&c| (F, c as f64)).collect()
    }

    /// A face record: a uchar count, int indices.
    fn polygon(indices: &[u32]) -> Vec<(Scalar, f64)> {
        std::iter::once((UC, indices.len() as f64)).chain(indices.iter().map(|&i| (I, i as f64))).collect()
    }

    const PLAIN: &str = "element vertex 5\nproperty float x\nproperty float y\nproperty float z\n\
                         element face 2\nproperty list uchar int vertex_indices\n";

    /// A quad and a triangle: five vertices, the quad triangulated (0, 1, 2), (0, 2, 3).
    fn house() -> Mesh {
        Mesh {
            vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.5, 0.1, 1.25]],
            faces: vec![[0, 1, 2], [0, 2, 3], [2, 1, 4]],
        }
    }

    fn house_records(vertices: &[Point3]) -> Vec<Vec<(Scalar, f64)>> {
        let mut records: Vec<_> = vertices.iter().map(|&p| xyz(p)).collect();
        records.push(polygon(&[0, 1, 2, 3]));
        records.push(polygon(&[2, 1, 4]));
        records
    }

    fn moved(vertices: &[Point3]) -> Vec<Point3> {
        vertices.iter().map(|p| [p[0] * 1.5 + 0.1, p[1] - 0.3, p[2] * 0.7 + 2.0]).collect()
    }

    fn error(bytes: &[u8]) -> String {
        match parse(bytes) {
            Ok(_) => panic!("parsed:\n{}", String::from_utf8_lossy(bytes)),
            Err(message) => message,
        }
    }

    fn assert_error(bytes: &[u8], expected: &str) {
        let message = error(bytes);
        assert!(message.contains(expected), "`{message}` does not contain `{expected}`");
        assert!(!message.contains('\n'), "`{message}` is not one line");
    }

    #[test]
    fn ascii_and_both_binary_encodings_parse_to_the_same_mesh() {
        let expected = house();
        for format in FORMATS {
            let (mesh, _) = parse(&ply(format, PLAIN, &house_records(&expected.vertices))).unwrap();
            assert_eq!(mesh, expected, "{format}");
        }
    }

    #[test]
    fn polygons_fan_triangulate_in_file_order() {
        let header = "element vertex 6\nproperty double x\nproperty double y\nproperty double z\n\
                      element face 2\nproperty list ushort uint vertex_index\n";
        let mut records: Vec<_> = (0..6).map(|i| vec![(D, i as f64), (D, 0.5), (D, -(i as f64))]).collect();
        let list = |ix: &[u32]| {
            std::iter::once((Scalar::U16, ix.len() as f64))
                .chain(ix.iter().map(|&i| (Scalar::U32, i as f64)))
                .collect::<Vec<_>>()
        };
        records.push(list(&[5, 4, 3, 2, 1]));
        records.push(list(&[0, 1, 2]));
        for format in FORMATS {
            let (mesh, _) = parse(&ply(format, header, &records)).unwrap();
            assert_eq!(mesh.faces, vec![[5, 4, 3], [5, 3, 2], [5, 2, 1], [0, 1, 2]], "{format}");
            assert_eq!(mesh.vertices[3], [3.0, 0.5, -3.0]);
        }
    }

    /// Vertex colours, uv, a double, a list on vertices, a face property before the list, another element,
    /// comments and obj_info.
    const RICH: &str = "comment made by hand\nobj_info a test\nelement vertex 5\nproperty uchar red\n\
                        property float x\nproperty float y\nproperty uchar green\nproperty float z\n\
                        property uchar blue\nproperty float u\nproperty float v\nproperty double quality\n\
                        property list uchar short tags\nelement face 2\nproperty uchar flags\n\
                        property list uchar int vertex_indices\nproperty float weight\n\
                        comment between elements\nelement edge 1\nproperty int vertex1\nproperty int vertex2\n";

    fn rich_records(vertices: &[Point3]) -> Vec<Vec<(Scalar, f64)>> {
        let mut records: Vec<_> = vertices
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let i = i as f64;
                let mut r = vec![(UC, 10.0 + i), (F, p[0] as f64), (F, p[1] as f64), (UC, 200.0 + i)];
                r.extend([(F, p[2] as f64), (UC, 255.0), (F, 0.1 * i), (F, 1.0 / 3.0), (D, 0.1 + i)]);
                r.push((UC, i % 3.0));
                r.extend((0..(i as usize % 3)).map(|k| (Scalar::I16, -7.0 * k as f64)));
                r
            })
            .collect();
        let mut quad = vec![(UC, 7.0)];
        quad.extend(polygon(&[0, 1, 2, 3]));
        quad.push((F, 0.25));
        let mut tri = vec![(UC, 9.0)];
        tri.extend(polygon(&[2, 1, 4]));
        tri.push((F, -1.5));
        records.extend([quad, tri, vec![(I, 3.0), (I, 4.0)]]);
        records
    }

    #[test]
    fn other_properties_elements_and_comments_survive_while_positions_change() {
        let rest = house();
        let new = moved(&rest.vertices);
        for format in FORMATS {
            let (mesh, source) = parse(&ply(format, RICH, &rich_records(&rest.vertices))).unwrap();
            assert_eq!(mesh, rest, "{format}");
            let written = write_like(&source, &mesh, &new);
            assert_eq!(
                String::from_utf8_lossy(&written),
                String::from_utf8_lossy(&ply(format, RICH, &rich_records(&new))),
                "{format}"
            );
            assert_eq!(parse(&written).unwrap().0.vertices, new, "{format}");
        }
    }

    #[test]
    fn rest_positions_write_the_input_back_byte_for_byte() {
        let ascii = "ply\r\nformat ascii 1.0\r\ncomment odd spacing, CRLF, exponents, normals a little off\r\n\
                     element vertex 4\r\nproperty float x\r\nproperty float y\r\nproperty float z\r\n\
                     property float nx\r\nproperty float ny\r\nproperty float nz\r\nproperty double s\r\n\
                     element face 1\r\nproperty list uchar int vertex_indices\r\nend_header\r\n\
                     0.000000   0.000000e+00 -0 0 0 0.9999 0.10000000000000001\r\n\
                     \t1.0 0 0 0 0.01 1 3\r\n1 1 0 0.0 0 1 3\r\n+0 1.000 0 0 0 1 3\r\n4 0 1 2 3\r\n\r\n";
        let binary = |format| {
            let header = "element vertex 4\nproperty double x\nproperty double y\nproperty double z\n\
                          property float nx\nproperty float ny\nproperty float nz\n\
                          element face 1\nproperty list uchar int vertex_indices\n";
            let mut records: Vec<_> = [[0.0, 0.0, 0.1], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]]
                .iter()
                .map(|p: &[f64; 3]| {
                    let mut r: Vec<_> = p.iter().map(|&c| (D, c)).collect();
                    r.extend([(F, 0.01), (F, 0.0), (F, 0.999)]);
                    r
                })
                .collect();
            records.push(polygon(&[0, 1, 2, 3]));
            ply(format, header, &records)
        };
        let rich = |format| ply(format, RICH, &rich_records(&house().vertices));
        let files =
            [ascii.as_bytes().to_vec(), binary(FORMATS[1]), binary(FORMATS[2]), rich(FORMATS[0]), rich(FORMATS[1])];
        for file in files {
            let (mesh, source) = parse(&file).unwrap();
            assert_eq!(write_like(&source, &mesh, &mesh.vertices), file, "{}", String::from_utf8_lossy(&file));
        }
    }

    /// A unit square in the plane z = 0 with normals (0, 0, 1), in float or double.
    fn square(format: &str, normal: Scalar) -> Vec<u8> {
        let n = normal.name();
        let header = format!(
            "element vertex 4\nproperty float x\nproperty float y\nproperty float z\nproperty {n} nx\n\
             property {n} ny\nproperty {n} nz\nelement face 1\nproperty list uchar int vertex_indices\n"
        );
        let mut records: Vec<_> = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]]
            .iter()
            .map(|&p| {
                let mut r = xyz(p);
                r.extend([(normal, 0.0), (normal, 0.0), (normal, 1.0)]);
                r
            })
            .collect();
        records.push(polygon(&[0, 1, 2, 3]));
        ply(format, &header, &records)
    }

    fn normals_of(bytes: &[u8]) -> Vec<Point3> {
        parse(bytes).unwrap().1.rest_normals.unwrap()
    }

    #[test]
    fn normals_follow_the_deformation() {
        for format in FORMATS {
            for ty in [F, D, Scalar::I8] {
                let file = square(format, ty);
                let (mesh, source) = parse(&file).unwrap();
                // A quarter turn about x: (x, y, z) -> (x, -z, y) takes the normal (0, 0, 1) to (0, -1, 0).
                let turned: Vec<Point3> = mesh.vertices.iter().map(|p| [p[0], -p[2], p[1]]).collect();
                let written = write_like(&source, &mesh, &turned);
                assert_eq!(parse(&written).unwrap().0.vertices, turned);
                for n in normals_of(&written) {
                    assert!((n[0].abs() + (n[1] + 1.0).abs() + n[2].abs()) < 1e-6, "{format} {ty:?}: {n:?}");
                }
                // Lifted: the normals are unchanged, and so are their bytes.
                let lifted: Vec<Point3> = mesh.vertices.iter().map(|p| [p[0], p[1], p[2] + 2.0]).collect();
                let written = write_like(&source, &mesh, &lifted);
                assert_eq!(normals_of(&written), vec![[0.0, 0.0, 1.0]; 4], "{format} {ty:?}");
                if ty != Scalar::I8 {
                    assert_eq!(written.len(), file.len());
                }
                // Collapsed to a point: no area, so the file's normals stay.
                let collapsed = vec![[0.5, 0.5, 0.5]; 4];
                assert_eq!(normals_of(&write_like(&source, &mesh, &collapsed)), vec![[0.0, 0.0, 1.0]; 4]);
            }
        }
    }

    #[test]
    fn integer_positions_are_read_and_written_back_as_float() {
        let header = "element vertex 3\nproperty short x\nproperty uchar y\nproperty int z\nproperty uchar red\n\
                      element face 1\nproperty list uchar int vertex_indices\n";
        let records = vec![
            vec![(Scalar::I16, -3.0), (UC, 0.0), (I, 7.0), (UC, 1.0)],
            vec![(Scalar::I16, 1.0), (UC, 250.0), (I, 0.0), (UC, 2.0)],
            vec![(Scalar::I16, 0.0), (UC, 1.0), (I, -100000.0), (UC, 3.0)],
            polygon(&[0, 1, 2]),
        ];
        for format in FORMATS {
            let file = ply(format, header, &records);
            let (mesh, source) = parse(&file).unwrap();
            assert_eq!(mesh.vertices, vec![[-3.0, 0.0, 7.0], [1.0, 250.0, 0.0], [0.0, 1.0, -100000.0]]);
            let new: Vec<Point3> = mesh.vertices.iter().map(|p| [p[0] + 0.5, p[1], p[2] - 0.25]).collect();
            let written = write_like(&source, &mesh, &new);
            let text = String::from_utf8_lossy(&written);
            assert!(text.contains("property float x\nproperty float y\nproperty float z\nproperty uchar red\n"));
            assert!(text.contains("comment nsdp: vertex x y z were integers, written as float\nend_header\n"));
            let (again, source) = parse(&written).unwrap();
            assert_eq!(again.vertices, new, "{format}");
            assert_eq!(again.faces, mesh.faces);
            // The colour is untouched: written back unchanged, the file stays the same.
            assert_eq!(write_like(&source, &again, &new), written);
            if format == "ascii" {
                assert!(text.ends_with("-2.5 0 6.75 1\n1.5 250 -0.25 2\n0.5 1 -100000.25 3\n3 0 1 2\n"), "{text}");
            }
        }
    }

    #[test]
    fn write_plain_round_trips_bit_exact() {
        let mesh = Mesh {
            vertices: vec![[0.1, -0.0, 1e-30], [3.4e38, -1.17e-38, 1e-45], [-7.25, 123456.79, 0.3]],
            faces: vec![[0, 1, 2], [2, 1, 0]],
        };
        let bytes = write_plain(&mesh);
        assert!(bytes.starts_with(b"ply\nformat binary_little_endian 1.0\nelement vertex 3\n"));
        let (again, source) = parse(&bytes).unwrap();
        let bits = |m: &Mesh| m.vertices.iter().flatten().map(|c| c.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&again), bits(&mesh));
        assert_eq!(again.faces, mesh.faces);
        assert_eq!(write_like(&source, &again, &again.vertices), bytes);
    }

    #[test]
    fn new_ascii_values_are_the_shortest_round_trip_text() {
        let (mesh, source) = parse(&ply("ascii", PLAIN, &house_records(&house().vertices))).unwrap();
        let mut new = mesh.vertices.clone();
        new[0] = [0.1, 1e-7, -3.0e20];
        let written = write_like(&source, &mesh, &new);
        let text = String::from_utf8(written.clone()).unwrap();
        assert!(text.contains("end_header\n0.1 0.0000001 -300000000000000000000\n1 0 0\n"), "{text}");
        assert_eq!(parse(&written).unwrap().0.vertices, new);
    }

    #[test]
    fn bytes_after_the_last_element() {
        let rest = house();
        // Binary: tolerated and written back.
        let mut file = ply(FORMATS[1], PLAIN, &house_records(&rest.vertices));
        file.extend_from_slice(b"\0\0junk\n");
        let (mesh, source) = parse(&file).unwrap();
        assert_eq!(mesh, rest);
        let new = moved(&rest.vertices);
        assert!(write_like(&source, &mesh, &new).ends_with(b"\0\0junk\n"));
        // Ascii whitespace: tolerated and written back.
        let mut file = ply("ascii", PLAIN, &house_records(&rest.vertices));
        file.extend_from_slice(b"\n \t\r\n");
        let (mesh, source) = parse(&file).unwrap();
        assert_eq!(write_like(&source, &mesh, &mesh.vertices), file);
        assert!(write_like(&source, &mesh, &new).ends_with(b"3 2 1 4\n\n \t\r\n"));
        // An ascii value: the counts are wrong.
        file.extend_from_slice(b"7\n");
        assert_error(&file, "line 19: `7` after the last element");
    }

    #[test]
    fn names_are_case_exact() {
        let records = house_records(&house().vertices);
        assert_error(&ply("ascii", &PLAIN.replace("vertex 5", "Vertex 5"), &records), "no element `vertex`");
        assert_error(&ply("ascii", &PLAIN.replace("float y", "float Y"), &records), "no property `y`");
        assert_error(&ply("ascii", &PLAIN.replace("face", "Face"), &records), "no element `face`");
        assert_error(&ply("ascii", &PLAIN.replace("_indices", "_Indices"), &records), "no list property");
        assert_error(&ply("ascii", &PLAIN.replace("property float x", "PROPERTY float x"), &records), "keyword");
        assert_error(&ply("Ascii", PLAIN, &records), "unsupported format `Ascii`");
    }

    #[test]
    fn malformed_headers_are_errors() {
        let records = house_records(&house().vertices);
        let good = ply("ascii", PLAIN, &records);
        let text = String::from_utf8(good.clone()).unwrap();
        let with = |from: &str, to: &str| text.replacen(from, to, 1).into_bytes();
        assert_error(b"", "not a PLY file");
        assert_error(b"plyx\nformat ascii 1.0\nend_header\n", "not a PLY file");
        assert_error(b"\x89PNG\r\n\x1a\n", "not a PLY file");
        assert_error(&good[..text.find("property").unwrap()], "no end_header line");
        assert_error(&with("ascii", "binary_middle_endian"), "unsupported format `binary_middle_endian`");
        assert_error(&with("1.0", "2.0"), "header line 2: unsupported PLY version `2.0`");
        assert_error(&with("format ascii 1.0\n", ""), "no format line");
        assert_error(&with("format ascii 1.0\n", "format ascii 1.0\nformat ascii 1.0\n"), "second format line");
        assert_error(&with("float x", "float16 x"), "header line 4: unknown property type `float16`");
        assert_error(&with("list uchar int", "list uchar int24"), "unknown property type `int24`");
        assert_error(&with("list uchar int", "list float int"), "list length type `float` is not an integer");
        assert_error(&with("property float z\n", ""), "element `vertex` has no property `z`");
        assert_error(&with("property float z", "property list uchar float z"), "`z` of element `vertex` is a list");
        assert_error(&with("vertex 5", "vertex -5"), "negative count -5");
        assert_error(&with("vertex 5", "vertex five"), "count `five` is not a number");
        assert_error(&with("ply\n", "ply\nproperty float w\n"), "a property before any element");
        assert_error(&with("float z", "float y"), "two properties `y`");
        assert_error(&with("element face", "element vertex 1\nelement face"), "a second element `vertex`");
        assert_error(&with("end_header", "end_head"), "unknown header keyword `end_head`");
        assert_error(&with("uchar int vertex_indices", "uchar float vertex_indices"), "holds float, not integers");
        assert_error(
            &with("list uchar int vertex_indices", "int vertex_indices"),
            "`vertex_indices` of element `face` is not a list",
        );
    }

    #[test]
    fn missing_faces_are_errors() {
        let vertices = house().vertices;
        let records: Vec<_> = vertices.iter().map(|&p| xyz(p)).collect();
        let only_vertices = "element vertex 5\nproperty float x\nproperty float y\nproperty float z\n";
        assert_error(&ply("ascii", only_vertices, &records), "no element `face`");
        let strips = format!("{only_vertices}element tristrips 1\nproperty list int int vertex_indices\n");
        let mut records = records;
        records.push(vec![(I, 3.0), (I, 0.0), (I, 1.0), (I, 2.0)]);
        assert_error(
            &ply("binary_little_endian", &strips, &records),
            "triangle strips (element `tristrips`) are not supported",
        );
        let no_list = format!("{only_vertices}element face 1\nproperty list uchar int corners\n");
        assert_error(&ply("ascii", &no_list, &records), "element `face` has no list property `vertex_indices`");
    }

    #[test]
    fn malformed_bodies_are_errors() {
        let vertices = house().vertices;
        for format in FORMATS {
            let mut records = house_records(&vertices);
            records[3][1].1 = f64::INFINITY;
            let message = error(&ply(format, PLAIN, &records));
            assert!(
                message.starts_with("vertex 3") && message.contains("coordinate y = inf is not a finite"),
                "{message}"
            );
            let mut records = house_records(&vertices);
            records[2][2].1 = f64::NAN;
            assert_error(&ply(format, PLAIN, &records), "coordinate z = NaN");
            let mut records = house_records(&vertices);
            records[6] = polygon(&[2, 1, 5]);
            assert_error(&ply(format, PLAIN, &records), "face 1");
            assert_error(&ply(format, PLAIN, &records), "vertex index 5 is out of range (5 vertices)");
            let mut records = house_records(&vertices);
            records[6] = vec![(UC, 3.0), (I, 0.0), (I, -1.0), (I, 2.0)];
            assert_error(&ply(format, PLAIN, &records), "vertex index -1 is out of range");
            let mut records = house_records(&vertices);
            records[5] = polygon(&[0, 1]);
            assert_error(&ply(format, PLAIN, &records), "face 0");
            assert_error(&ply(format, PLAIN, &records), "a face of 2 vertices; at least 3 are needed");
            let negative = PLAIN.replace("list uchar", "list char");
            let mut records = house_records(&vertices);
            records[6] = vec![(Scalar::I8, -1.0)];
            assert_error(&ply(format, &negative, &records), "face 1");
            assert_error(&ply(format, &negative, &records), "list length -1 is negative");
            // A double too large for a float.
            let doubles = PLAIN.replace("float", "double");
            let mut records: Vec<_> = house_records(&vertices)
                .into_iter()
                .map(|r| r.into_iter().map(|(ty, v)| (if ty == F { D } else { ty }, v)).collect::<Vec<_>>())
                .collect();
            records[4][0].1 = 1e300;
            assert_error(&ply(format, &doubles, &records), "vertex 4");
            assert_error(&ply(format, &doubles, &records), "coordinate x = 1e300 is not a finite float");
        }
        let mut file = ply("ascii", PLAIN, &house_records(&vertices));
        let at = file.len() - 4;
        file[at] = b'x';
        assert_error(&file, "face 1 (line 16): `x` is not a valid int");
        let one_vertex = |x: &str, body: &str| {
            let header = format!(
                "element vertex 1\nproperty {x} x\nproperty float y\nproperty float z\n\
                 element face 0\nproperty list uchar int vertex_indices\n"
            );
            [ply("ascii", &header, &[]), body.as_bytes().to_vec()].concat()
        };
        assert_error(&one_vertex("float", "0 0 0.5.5\n"), "vertex 0 (line 10): `0.5.5` is not a valid float");
        assert_error(&one_vertex("uchar", "256 0 0\n"), "`256` is not a valid uchar");
    }

    #[test]
    fn truncated_bodies_are_errors() {
        for format in FORMATS {
            let file = ply(format, PLAIN, &house_records(&house().vertices));
            let header = file.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
            let cut = if format == "ascii" { file.len() - 3 } else { file.len() - 1 };
            assert_error(&file[..cut], "truncated: the data ends in face 1 of 2");
            assert_error(&file[..header + 5], "truncated: the data ends in vertex");
            // Every prefix is a parse or an error, never a panic.
            for len in 0..file.len() {
                let _ = parse(&file[..len]);
            }
        }
    }

    #[test]
    fn counts_beyond_the_data_do_not_allocate() {
        let huge = "element vertex 4294967295\nproperty float x\nproperty float y\nproperty float z\n\
                    element face 18446744073709551615\nproperty list uint int vertex_indices\n\
                    element nothing 18446744073709551615\n";
        for format in FORMATS {
            let file = ply(format, huge, &[xyz([0.0; 3])]);
            assert_error(&file, "truncated: the data ends in vertex 1 of 4294967295");
        }
        assert_error(
            &ply("ascii", "element vertex 4294967296\nproperty float x\nproperty float y\nproperty float z\n", &[]),
            "4294967296 vertices; at most 2^32 - 1 are supported",
        );
        // A list length far beyond the bytes left.
        let header = "element vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
                      element face 1\nproperty list uint int vertex_indices\n";
        let mut records: Vec<_> = (0..3).map(|_| xyz([0.0; 3])).collect();
        records.push(vec![(Scalar::U32, 4e9), (I, 0.0), (I, 1.0), (I, 2.0)]);
        for format in FORMATS {
            assert_error(&ply(format, header, &records), "truncated: the data ends in face 0 of 1");
        }
        // Empty elements of any count cost nothing.
        let header = format!("element nothing 18446744073709551615\n{PLAIN}");
        assert_eq!(parse(&ply(FORMATS[1], &header, &house_records(&house().vertices))).unwrap().0, house());
    }

    #[test]
    fn corrupt_bytes_never_panic() {
        for format in FORMATS {
            let file = ply(format, RICH, &rich_records(&house().vertices));
            let new = moved(&house().vertices);
            let mut state = 0x9e37_79b9_7f4a_7c15u64;
            for _ in 0..3000 {
                state = crate::splitmix64(state);
                let mut bad = file.clone();
                for k in 0..1 + (state % 3) as usize {
                    let at = ((state >> (8 + 16 * k)) as usize) % bad.len();
                    bad[at] = (state >> (4 + k)) as u8;
                }
                if let Ok((mesh, source)) = parse(&bad) {
                    let written = write_like(&source, &mesh, &new);
                    assert_eq!(parse(&written).map(|(m, _)| m.vertices).ok(), Some(new.clone()));
                }
            }
        }
    }

    #[test]
    fn read_mesh_and_write_go_through_ply() {
        let dir = std::env::temp_dir().join(format!("nsdp-geom-ply-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let input = dir.join("in.ply");
        std::fs::write(&input, ply("binary_big_endian", RICH, &rich_records(&house().vertices))).unwrap();
        let (mesh, file) = crate::read_mesh(&input).unwrap();
        assert_eq!(mesh, house());
        let new = moved(&house().vertices);
        let like = dir.join("out.PLY");
        file.write(&like, &mesh, &new).unwrap();
        assert_eq!(std::fs::read(&like).unwrap(), ply("binary_big_endian", RICH, &rich_records(&new)));
        let plain = dir.join("plain.ply");
        crate::write_mesh(&plain, &mesh).unwrap();
        assert_eq!(crate::read_mesh(&plain).unwrap().0, house());
        std::fs::write(&input, b"ply\nformat ascii 1.0\nend_header\n").unwrap();
        let message = crate::read_mesh(&input).unwrap_err().to_string();
        assert!(message.starts_with(&input.display().to_string()) && message.ends_with("no element `vertex`"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
