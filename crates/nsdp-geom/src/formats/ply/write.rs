//! Writing a PLY: back into the source's file (positions and normals overwritten in place, in their
//! declared types and byte order, or token for token for ascii), or a plain binary little-endian file.

use super::ascii::AsciiValues;
use super::header::*;
use super::read::PlySource;
use super::values::Values;
use crate::formats::normals::{carry_normals, vertex_normal_groups};
use crate::{Mesh, Point3};

/// The input PLY with `vertices` as positions (same encoding, every other property kept, normals recomputed).
pub(crate) fn write_like(source: &PlySource, rest: &Mesh, vertices: &[Point3]) -> Vec<u8> {
    // `parse` checked the records, so this only fails for a `rest` or `vertices` that do not belong to `source`;
    // the plain mesh is then the faithful answer.
    written_like(source, rest, vertices)
        .unwrap_or_else(|| write_plain(&Mesh { vertices: vertices.to_vec(), faces: rest.faces.clone() }))
}

pub(super) fn written_like(source: &PlySource, rest: &Mesh, vertices: &[Point3]) -> Option<Vec<u8>> {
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
pub(super) fn binary_len(bytes: &[u8], pos: usize, kind: Kind, big_endian: bool) -> Option<usize> {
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
pub(super) fn write_header(source: &PlySource, out: &mut Vec<u8>) {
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
pub(super) fn new_normals(source: &PlySource, rest: &Mesh, vertices: &[Point3]) -> Option<Vec<Option<Point3>>> {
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

pub(super) fn unit(n: Point3) -> Point3 {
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
