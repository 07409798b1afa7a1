//! Reading a PLY: the header, then the body's records (ascii or binary values, [`super::ascii`],
//! [`super::binary`]) into positions, normals and triangulated faces, the file kept for writing it back.

use super::ascii::AsciiValues;
use super::binary::BinaryValues;
use super::header::*;
use super::values::{Fail, Values};
use crate::{Mesh, Point3};

/// Everything a PLY held besides positions and faces: the file itself, and where its vertex records are.
#[derive(Debug, Clone)]
pub(crate) struct PlySource {
    pub(super) bytes: Vec<u8>,
    pub(super) header: Header,
    /// Index of element `vertex` in `header.elements`.
    pub(super) vertex: usize,
    /// Byte offset of the vertex records (ascii: the end of the previous element's last value).
    pub(super) vertex_start: usize,
    /// The slot (see [`SLOTS`]) of each vertex property, if it is a position or normal component.
    pub(super) slots: Vec<Option<usize>>,
    /// The file's vertex normals, when it has `nx ny nz`.
    pub(super) rest_normals: Option<Vec<Point3>>,
}

impl PlySource {
    pub(super) fn is_binary(&self) -> bool {
        self.header.encoding != Encoding::Ascii
    }

    pub(super) fn big_endian(&self) -> bool {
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

/// What [`read_body`] needs to know of the header, found by [`parse`].
pub(super) struct Shape<'a> {
    pub(super) vertex: usize,
    pub(super) slots: &'a [Option<usize>],
    pub(super) has_normals: bool,
    pub(super) face: usize,
    pub(super) index_list: usize,
}

/// The body's content.
pub(super) struct Body {
    pub(super) vertices: Vec<Point3>,
    pub(super) normals: Vec<Point3>,
    pub(super) faces: Vec<[u32; 3]>,
    pub(super) vertex_start: usize,
}

/// Reads every element's records; keeps positions, normals and triangulated faces.
pub(super) fn read_body(header: &Header, shape: &Shape, values: &mut impl Values) -> Result<Body, String> {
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

pub(super) fn read_vertex(
    element: &Element,
    shape: &Shape,
    values: &mut impl Values,
    body: &mut Body,
) -> Result<(), Fail> {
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

pub(super) fn read_face(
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

pub(super) fn skip_record(element: &Element, values: &mut impl Values) -> Result<(), Fail> {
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
