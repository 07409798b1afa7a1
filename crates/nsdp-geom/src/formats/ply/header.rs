//! The PLY header: elements, their properties and scalar types, and the body's encoding.

use std::ops::Range;

/// The names of the position and normal properties of element `vertex`; slot `s < 3` is position axis `s`,
/// slot `s >= 3` normal axis `s - 3`.
pub(super) const SLOTS: [&str; 6] = ["x", "y", "z", "nx", "ny", "nz"];

/// The list property of element `face` that holds a polygon, in order of preference.
pub(super) const INDEX_LISTS: [&str; 2] = ["vertex_indices", "vertex_index"];

/// How the body after `end_header` is encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Encoding {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

/// A PLY scalar type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Scalar {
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
    pub(super) fn from_name(name: &str) -> Option<Scalar> {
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
    pub(super) fn name(self) -> &'static str {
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

    pub(super) fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    pub(super) fn is_integer(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }

    /// The type a position or normal of this type is written as: itself, or `float` for an integer type.
    pub(super) fn written_as(self) -> Scalar {
        if self.is_integer() {
            Scalar::F32
        } else {
            self
        }
    }

    /// Decodes one value from exactly `self.size()` bytes (every PLY scalar is exact in f64).
    pub(super) fn decode(self, raw: &[u8], big_endian: bool) -> f64 {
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
    pub(super) fn encode(self, value: f64, big_endian: bool, out: &mut Vec<u8>) {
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
    pub(super) fn parse(self, token: &[u8]) -> Option<f64> {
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
    pub(super) fn format(self, value: f32, out: &mut Vec<u8>) {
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
pub(super) enum Kind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug, Clone)]
pub(super) struct Property {
    pub(super) name: String,
    pub(super) kind: Kind,
    /// Index of its line in the header.
    pub(super) line: usize,
}

#[derive(Debug, Clone)]
pub(super) struct Element {
    pub(super) name: String,
    pub(super) count: u64,
    pub(super) properties: Vec<Property>,
}

impl Element {
    pub(super) fn property(&self, name: &str) -> Option<(usize, &Property)> {
        self.properties.iter().enumerate().find(|(_, p)| p.name == name)
    }

    /// The fewest bytes one record can take: binary, its scalars and list counts; ascii, one character per value
    /// and a separator between values.
    pub(super) fn min_record_bytes(&self, encoding: Encoding) -> usize {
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
pub(super) struct Header {
    pub(super) encoding: Encoding,
    pub(super) elements: Vec<Element>,
    /// Byte range of each header line, line ending included.
    pub(super) lines: Vec<Range<usize>>,
    /// Where the body starts: just after the `end_header` line.
    pub(super) body_start: usize,
}

pub(super) fn find_element(header: &Header, name: &str) -> Option<usize> {
    header.elements.iter().position(|e| e.name == name)
}

/// Element `face` and the index of its polygon list.
pub(super) fn face_list(header: &Header) -> Result<(usize, usize), String> {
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

pub(super) fn parse_header(bytes: &[u8]) -> Result<Header, String> {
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
