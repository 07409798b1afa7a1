//! Writing a glTF back into the source's file: new positions (and normals carried along) as new accessors
//! in a new buffer, everything else of the document kept as it was; with frames, as morph targets and an
//! animation `nsdp` that plays them.

use std::collections::HashMap;

use serde_json::{json, Value};

use super::container::*;
use super::read::*;
use crate::formats::normals::{carry_normals, vertex_normal_groups};
use crate::{Mesh, Point3};

/// New binary data and the bufferViews and accessors that describe it, numbered after `view_base` and
/// `accessor_base` existing ones.
pub(super) struct Builder {
    pub(super) bin: Vec<u8>,
    pub(super) views: Vec<Value>,
    pub(super) accessors: Vec<Value>,
    pub(super) view_base: usize,
    pub(super) accessor_base: usize,
}

impl Builder {
    pub(super) fn new(bin: Vec<u8>, view_base: usize, accessor_base: usize) -> Builder {
        Builder { bin, views: Vec::new(), accessors: Vec::new(), view_base, accessor_base }
    }

    pub(super) fn view(&mut self, bytes: impl IntoIterator<Item = u8>, target: Option<u32>) -> usize {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let start = self.bin.len();
        self.bin.extend(bytes);
        let mut view = json!({ "buffer": 0, "byteOffset": start, "byteLength": self.bin.len() - start });
        if let Some(target) = target {
            view["target"] = json!(target);
        }
        self.views.push(view);
        self.view_base + self.views.len() - 1
    }

    pub(super) fn accessor(&mut self, accessor: Value) -> usize {
        self.accessors.push(accessor);
        self.accessor_base + self.accessors.len() - 1
    }

    /// A FLOAT VEC3 accessor; with `min`/`max` when `bounds` (required for POSITION and morph POSITION).
    pub(super) fn vec3(&mut self, data: &[Point3], bounds: bool, target: Option<u32>) -> usize {
        let view = self.view(data.iter().flatten().flat_map(|x| x.to_le_bytes()), target);
        let mut accessor = json!({ "bufferView": view, "componentType": FLOAT, "count": data.len(), "type": "VEC3" });
        if bounds {
            let (min, max) = crate::mesh::bounding_box(data);
            accessor["min"] = json!(min.map(f64::from));
            accessor["max"] = json!(max.map(f64::from));
        }
        self.accessor(accessor)
    }

    /// A FLOAT SCALAR accessor (animation input or output); with `min`/`max` when `bounds`.
    pub(super) fn scalars(&mut self, data: &[f32], bounds: bool) -> usize {
        let view = self.view(data.iter().flat_map(|x| x.to_le_bytes()), None);
        let mut accessor = json!({ "bufferView": view, "componentType": FLOAT, "count": data.len(), "type": "SCALAR" });
        if bounds {
            let min = data.iter().copied().fold(f32::INFINITY, f32::min);
            let max = data.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            accessor["min"] = json!([min as f64]);
            accessor["max"] = json!([max as f64]);
        }
        self.accessor(accessor)
    }

    pub(super) fn indices(&mut self, faces: &[[u32; 3]]) -> usize {
        let view = self.view(faces.iter().flatten().flat_map(|i| i.to_le_bytes()), Some(ELEMENT_ARRAY_BUFFER));
        self.accessor(json!({
            "bufferView": view, "componentType": UNSIGNED_INT, "count": faces.len() * 3, "type": "SCALAR"
        }))
    }

    /// Appends the new views and accessors to `doc`, makes `bin` its one buffer and returns the file: GLB, or
    /// `.gltf` JSON with the buffer as a `data:` URI.
    pub(super) fn finish(self, mut doc: Value, buffer: Value, glb: bool) -> Result<Vec<u8>, String> {
        extend_array(&mut doc, "bufferViews", self.views);
        extend_array(&mut doc, "accessors", self.accessors);
        let mut buffer = match buffer {
            Value::Object(o) => Value::Object(o),
            _ => json!({}),
        };
        buffer["byteLength"] = json!(self.bin.len());
        let Some(b) = buffer.as_object_mut() else { unreachable!("made an object above") };
        b.remove("uri");
        if !glb {
            b.insert("uri".into(), json!(format!("data:application/octet-stream;base64,{}", base64_encode(&self.bin))));
        }
        doc["buffers"] = json!([buffer]);
        let text = serde_json::to_vec(&doc).map_err(|e| format!("cannot write glTF JSON: {e}"))?;
        if !glb {
            return Ok(text);
        }
        glb_bytes(&text, &self.bin)
    }
}

pub(super) fn extend_array(doc: &mut Value, key: &str, items: Vec<Value>) {
    if items.is_empty() {
        return;
    }
    match doc.get_mut(key) {
        Some(Value::Array(a)) => a.extend(items),
        _ => doc[key] = Value::Array(items),
    }
}

/// The input glTF with `vertices` (world space, as [`parse`] gave them) as positions, normals recomputed.
///
/// Everything else stays: materials, textures and images, UVs, skins, animations, morph targets, extensions,
/// extras, names. The output has one buffer (the GLB BIN chunk, or a `data:` URI for `.gltf`): every input
/// buffer in order, then new POSITION (and NORMAL, where the input had one) accessors for each primitive
/// instance, the primitives repointed to them; the old ones stay in the file, unreferenced. A mesh used by
/// several nodes gets a copy per further node, so each instance keeps its own deformation (a node outside the
/// default scene that shares the first instance's mesh sees that instance's positions). A skinned instance's
/// positions are written as given (bind pose, no node transform). Images referenced by a relative URI are
/// written as they were and so resolve against the output's folder. TANGENTs are kept as they were (not
/// recomputed); a Draco extension on a rewritten primitive is dropped, as its data holds the old shape.
pub(crate) fn write_like(source: &GltfSource, rest: &Mesh, vertices: &[Point3], glb: bool) -> Result<Vec<u8>, String> {
    write_like_with(source, rest, vertices, glb, None)
}

pub(super) fn write_like_with(
    source: &GltfSource,
    rest: &Mesh,
    vertices: &[Point3],
    glb: bool,
    frames: Option<(&[Vec<Point3>], f32)>,
) -> Result<Vec<u8>, String> {
    let total = source.instances.last().map_or(0, |i| i.first + i.count);
    if vertices.len() != total || rest.vertices.len() != total || source.rest_normals.len() != total {
        return Err(format!("{} positions for a glTF mesh of {total} vertices", vertices.len()));
    }
    if let Some(i) = vertices.iter().position(|v| !v.iter().all(|x| x.is_finite())) {
        return Err(format!("position {i} is not finite"));
    }
    let mut doc = source.json.clone();

    // All input buffers, 4-byte aligned, as buffer 0.
    let mut bin = Vec::new();
    let mut starts = Vec::with_capacity(source.buffers.len());
    for b in &source.buffers {
        bin.resize(bin.len().div_ceil(4) * 4, 0);
        starts.push(bin.len() as u64);
        bin.extend_from_slice(b);
    }
    let views = match doc.get_mut("bufferViews") {
        Some(Value::Array(views)) => views.as_mut_slice(),
        _ => &mut [],
    };
    for view in views.iter_mut() {
        let b = view["buffer"].as_u64().unwrap_or(0) as usize;
        let offset = view["byteOffset"].as_u64().unwrap_or(0) + starts.get(b).copied().unwrap_or(0);
        view["buffer"] = json!(0);
        view["byteOffset"] = json!(offset);
    }
    let view_count = views.len();
    let accessor_count = doc["accessors"].as_array().map_or(0, Vec::len);
    let mut builder = Builder::new(bin, view_count, accessor_count);

    // Normals carried with the surface, grouped by welded position + equal rest normal (so a UV seam stays
    // smooth): the rest normal turned as its group's surface normal turned.
    let any_normal = source.instances.iter().any(|i| i.has_normal);
    let new_normals = if any_normal {
        let (group_of, _) = vertex_normal_groups(&rest.vertices, &source.rest_normals);
        let corners: Vec<u32> = rest.faces.iter().flatten().map(|&v| group_of[v as usize]).collect();
        carry_normals(&rest.vertices, vertices, &rest.faces, &corners, &group_of, &source.rest_normals)
    } else {
        Vec::new()
    };

    let mut animated: Vec<(usize, usize)> = Vec::new();
    let mut mesh_of_node: HashMap<usize, usize> = HashMap::new();
    let mut mesh_taken = vec![false; doc["meshes"].as_array().map_or(0, Vec::len)];
    let mut draco_removed = false;
    for inst in &source.instances {
        let mesh = match mesh_of_node.get(&inst.node) {
            Some(&m) => m,
            None => {
                let m = if !mesh_taken.get(inst.mesh).copied().unwrap_or(true) {
                    mesh_taken[inst.mesh] = true;
                    inst.mesh
                } else {
                    let copy = doc["meshes"][inst.mesh].clone();
                    let Some(meshes) = doc["meshes"].as_array_mut() else {
                        return Err("glTF has no meshes array".into());
                    };
                    meshes.push(copy);
                    let m = meshes.len() - 1;
                    doc["nodes"][inst.node]["mesh"] = json!(m);
                    m
                };
                mesh_of_node.insert(inst.node, m);
                m
            }
        };
        let range = inst.first..inst.first + inst.count;
        let local: Vec<Point3> =
            vertices[range.clone()].iter().map(|v| inst.inverse.point(v.map(f64::from)).map(|x| x as f32)).collect();
        if let Some(i) = local.iter().position(|v| !v.iter().all(|x| x.is_finite())) {
            return Err(format!("position {} is not finite in its node's space", inst.first + i));
        }
        let position = builder.vec3(&local, true, Some(ARRAY_BUFFER));
        let prim = &mut doc["meshes"][mesh]["primitives"][inst.primitive];
        prim["attributes"]["POSITION"] = json!(position);
        if inst.has_normal {
            let normals: Vec<Point3> =
                range.clone().map(|v| unit64(inst.world.transpose_apply(new_normals[v].map(f64::from)))).collect();
            let normal = builder.vec3(&normals, false, Some(ARRAY_BUFFER));
            doc["meshes"][mesh]["primitives"][inst.primitive]["attributes"]["NORMAL"] = json!(normal);
        }
        if let Some((frames, _)) = frames {
            let mut targets = Vec::with_capacity(frames.len());
            for (f, frame) in frames.iter().enumerate() {
                let moved: Vec<Point3> = frame[range.clone()]
                    .iter()
                    .zip(&local)
                    .map(|(v, r)| {
                        let p = inst.inverse.point(v.map(f64::from));
                        std::array::from_fn(|k| (p[k] - r[k] as f64) as f32)
                    })
                    .collect();
                if moved.iter().flatten().any(|x| !x.is_finite()) {
                    return Err(format!("frame {f} is not finite in node {}'s space", inst.node));
                }
                targets.push(json!({ "POSITION": builder.vec3(&moved, true, Some(ARRAY_BUFFER)) }));
            }
            doc["meshes"][mesh]["primitives"][inst.primitive]["targets"] = Value::Array(targets);
            if !animated.contains(&(inst.node, mesh)) {
                animated.push((inst.node, mesh));
            }
        }
        // Draco data would override the new positions in a viewer that reads it.
        let prim = &mut doc["meshes"][mesh]["primitives"][inst.primitive];
        if let Some(ext) = prim.get_mut("extensions").and_then(Value::as_object_mut) {
            draco_removed |= ext.remove(DRACO).is_some();
            if ext.is_empty() {
                prim.as_object_mut().map(|p| p.remove("extensions"));
            }
        }
    }
    if draco_removed && !serde_json::to_string(&doc["meshes"]).unwrap_or_default().contains(DRACO) {
        if let Some(used) = doc.get_mut("extensionsUsed").and_then(Value::as_array_mut) {
            used.retain(|e| e != DRACO);
        }
    }
    if let Some((frames, fps)) = frames {
        add_frame_animation(&mut doc, &mut builder, &animated, frames.len(), fps);
    }
    if glb {
        embed_data_uri_images(&mut doc, &mut builder);
    }
    let buffer = doc["buffers"][0].clone();
    builder.finish(doc, buffer, glb)
}

/// A GLB holds its images in the binary chunk: each `data:` URI image (a `.gltf` input's) becomes a buffer
/// view with its MIME type. An image whose URI does not decode stays as it was.
pub(super) fn embed_data_uri_images(doc: &mut Value, b: &mut Builder) {
    let Some(images) = doc.get_mut("images").and_then(Value::as_array_mut) else { return };
    for image in images.iter_mut() {
        let Some(uri) = image.get("uri").and_then(Value::as_str) else { continue };
        let Some(mime) = uri.strip_prefix("data:").and_then(|rest| rest.split([';', ',']).next()) else { continue };
        let (Ok(bytes), mime) = (decode_data_uri(uri), mime.to_string()) else { continue };
        let view = b.view(bytes, None);
        let Some(object) = image.as_object_mut() else { continue };
        object.remove("uri");
        object.insert("bufferView".into(), json!(view));
        if !object.contains_key("mimeType") {
            object.insert("mimeType".into(), json!(if mime.is_empty() { "image/png".to_string() } else { mime }));
        }
    }
}

/// Mesh weights, target names and an animation `nsdp` showing frame i of `n` at i / fps (STEP) on every
/// `(node, mesh)` of `animated`.
pub(super) fn add_frame_animation(doc: &mut Value, b: &mut Builder, animated: &[(usize, usize)], n: usize, fps: f32) {
    if n == 0 || animated.is_empty() {
        return;
    }
    let names: Vec<String> = (0..n).map(|i| format!("frame_{i:04}")).collect();
    for &(_, mesh) in animated {
        doc["meshes"][mesh]["weights"] = json!(vec![0.0; n]);
        if !doc["meshes"][mesh]["extras"].is_object() {
            doc["meshes"][mesh]["extras"] = json!({});
        }
        doc["meshes"][mesh]["extras"]["targetNames"] = json!(names);
    }
    let fps = if fps > 0.0 && fps.is_finite() { fps } else { 1.0 };
    let times: Vec<f32> = (0..n).map(|i| i as f32 / fps).collect();
    let weights: Vec<f32> = (0..n * n).map(|k| if k / n == k % n { 1.0 } else { 0.0 }).collect();
    let input = b.scalars(&times, true);
    let output = b.scalars(&weights, false);
    let samplers: Vec<Value> =
        animated.iter().map(|_| json!({ "input": input, "output": output, "interpolation": "STEP" })).collect();
    let channels: Vec<Value> = animated
        .iter()
        .enumerate()
        .map(|(s, &(node, _))| json!({ "sampler": s, "target": { "node": node, "path": "weights" } }))
        .collect();
    extend_array(doc, "animations", vec![json!({ "name": "nsdp", "samplers": samplers, "channels": channels })]);
}
