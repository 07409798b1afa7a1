//! Animation output: the source's file with one morph target per frame and an animation `nsdp` that plays
//! them, or the same around a plain mesh.

use serde_json::{json, Value};

use super::plain::*;
use super::read::*;
use super::write::*;
use crate::{Mesh, Point3};

/// The input glTF with everything kept (as [`write_like`] with the rest positions) and the frames added: every
/// primitive nsdp reads gets one morph target per frame (its POSITION displacement in the node's space), its
/// mesh `weights` and `extras.targetNames`, and a new animation `nsdp` plays them (frame i at i / fps, STEP),
/// beside the file's own animations. Refused when a deformed mesh already has morph targets (their weights
/// would change meaning) or has primitives nsdp does not read (every primitive of a mesh needs the targets).
pub(crate) fn write_like_animated(
    source: &GltfSource,
    rest: &Mesh,
    frames: &[Vec<Point3>],
    fps: f32,
) -> Result<Vec<u8>, String> {
    let doc = &source.json;
    for inst in &source.instances {
        let primitives = doc["meshes"][inst.mesh]["primitives"].as_array().map_or(0, Vec::len);
        let read = source.instances.iter().filter(|i| i.node == inst.node && i.mesh == inst.mesh).count();
        if primitives != read {
            return Err(format!(
                "mesh {} has primitives nsdp does not deform (points or lines): write the frames to a folder",
                inst.mesh
            ));
        }
        if doc["meshes"][inst.mesh]["primitives"][inst.primitive].get("targets").is_some() {
            return Err(format!(
                "mesh {} already has morph targets: write the frames to a folder, or a plain GLB from an OBJ",
                inst.mesh
            ));
        }
    }
    if let Some(i) = frames.iter().position(|f| f.len() != rest.vertices.len()) {
        return Err(format!("frame {i} has {} positions for {} vertices", frames[i].len(), rest.vertices.len()));
    }
    write_like_with(source, rest, &rest.vertices, true, Some((frames, fps)))
}

/// A GLB of `base` with one morph target per frame (`frames[i]`: that frame's positions) and an animation at
/// `fps` that shows frame i at time i / fps (STEP interpolation of the mesh weights).
///
/// Targets are named `frame_0000`, ... (`extras.targetNames`, which three.js and Blender read) and carry NORMAL
/// displacements too, so shading follows the motion. An `fps` that is not positive and finite is taken as 1;
/// positions must be finite. Panics if a frame's length differs from `base`'s.
pub fn write_morph_animation(base: &Mesh, frames: &[Vec<Point3>], fps: f32) -> Vec<u8> {
    if base.vertices.is_empty() {
        return write_plain(base, true);
    }
    let mut b = Builder::new(Vec::new(), 0, 0);
    let position = b.vec3(&base.vertices, true, Some(ARRAY_BUFFER));
    let base_normals = smooth_normals(base);
    let normal = b.vec3(&base_normals, false, Some(ARRAY_BUFFER));
    let mut targets = Vec::with_capacity(frames.len());
    for frame in frames {
        assert_eq!(frame.len(), base.vertices.len(), "a frame has one position per base vertex");
        let d: Vec<Point3> =
            frame.iter().zip(&base.vertices).map(|(f, v)| std::array::from_fn(|k| f[k] - v[k])).collect();
        let frame_normals = smooth_normals(&Mesh { vertices: frame.clone(), faces: base.faces.clone() });
        let dn: Vec<Point3> =
            frame_normals.iter().zip(&base_normals).map(|(f, n)| std::array::from_fn(|k| f[k] - n[k])).collect();
        targets.push(json!({ "POSITION": b.vec3(&d, true, Some(ARRAY_BUFFER)), "NORMAL": b.vec3(&dn, false, Some(ARRAY_BUFFER)) }));
    }
    let mut primitive = json!({ "attributes": { "POSITION": position, "NORMAL": normal } });
    if base.faces.is_empty() {
        primitive["mode"] = json!(0);
    } else {
        primitive["indices"] = json!(b.indices(&base.faces));
    }
    let n = frames.len();
    let mut doc = plain_doc(primitive);
    if n > 0 {
        doc["meshes"][0]["primitives"][0]["targets"] = Value::Array(targets);
        add_frame_animation(&mut doc, &mut b, &[(0, 0)], n, fps);
    }
    b.finish(doc, json!({}), true).expect("a morph animation under 4 GiB")
}
