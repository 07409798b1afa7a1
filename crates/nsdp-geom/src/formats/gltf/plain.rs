//! A plain glTF of one mesh: positions, smooth normals, indices.

use serde_json::{json, Value};

use super::read::*;
use super::write::*;
use crate::formats::normals::{grouped_normals, vertex_normal_groups};
use crate::{Mesh, Point3};

/// Smooth unit normals of `mesh`, one per vertex; copies of a position share one (welded groups).
pub(super) fn smooth_normals(mesh: &Mesh) -> Vec<Point3> {
    let same = vec![[0.0, 0.0, 1.0]; mesh.vertices.len()];
    let (group_of, groups) = vertex_normal_groups(&mesh.vertices, &same);
    let corners: Vec<u32> =
        mesh.faces.iter().flatten().map(|&v| group_of.get(v as usize).copied().unwrap_or(u32::MAX)).collect();
    let normals = grouped_normals(&mesh.vertices, &mesh.faces, &corners, groups);
    group_of
        .iter()
        .map(|&g| match normals[g as usize] {
            [0.0, 0.0, 0.0] => [0.0, 0.0, 1.0],
            n => n,
        })
        .collect()
}

pub(super) fn plain_doc(primitive: Value) -> Value {
    json!({
        "asset": { "version": "2.0", "generator": "nsdp" },
        "scene": 0,
        "scenes": [{ "nodes": [0] }],
        "nodes": [{ "mesh": 0 }],
        "meshes": [{ "primitives": [primitive] }],
    })
}

/// A plain glTF of one mesh: positions, smooth normals, indices.
pub(crate) fn write_plain(mesh: &Mesh, glb: bool) -> Vec<u8> {
    let mut b = Builder::new(Vec::new(), 0, 0);
    let doc = if mesh.vertices.is_empty() {
        json!({ "asset": { "version": "2.0", "generator": "nsdp" }, "scene": 0, "scenes": [{ "nodes": [0] }], "nodes": [{}] })
    } else {
        let position = b.vec3(&mesh.vertices, true, Some(ARRAY_BUFFER));
        let normal = b.vec3(&smooth_normals(mesh), false, Some(ARRAY_BUFFER));
        let mut primitive = json!({ "attributes": { "POSITION": position, "NORMAL": normal } });
        if mesh.faces.is_empty() {
            primitive["mode"] = json!(0); // points: nothing to index
        } else {
            primitive["indices"] = json!(b.indices(&mesh.faces));
        }
        plain_doc(primitive)
    };
    b.finish(doc, json!({}), glb).expect("a plain glTF under 4 GiB")
}
