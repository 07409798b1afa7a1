//! glTF 2.0 and GLB in and out (SPEC 9).
//!
//! Reading: every triangle primitive (TRIANGLES, TRIANGLE_STRIP, TRIANGLE_FAN; points and lines are skipped) of
//! the default scene (`scene`, else scene 0), nodes depth-first in child order, each primitive's POSITION
//! elements in order, primitive after primitive, node after node; a mesh used by two nodes appears twice. Node
//! transforms (TRS or matrix) are composed in f64 and applied, so the mesh is in world space, except:
//!
//! - a skinned node (one with `skin`): its positions are taken as stored (the bind pose), its node transform
//!   is not applied, as the glTF spec says a skinned mesh ignores the transform of the node that holds it;
//! - a node whose world matrix is singular (scale 0, a common way to hide a node) is invisible: it is left
//!   out, and written back as it was.
//!
//! Morph targets are read as their base positions. Indexed (u8/u16/u32) or not, sparse accessors, interleaved
//! (`byteStride`) buffer views, `data:` URIs, external buffers relative to the file and the GLB BIN chunk are
//! read; quantized positions (KHR_mesh_quantization) are dequantized. A required extension that changes
//! geometry (Draco, meshopt, ...) is an error naming it.
//!
//! The JSON is read twice: as `gltf::json::Root` (structure, validated by the `gltf` crate) and as a
//! `serde_json::Value`, which keeps every extension, extra and unknown key. Writing edits the `Value`, so what
//! nsdp does not know passes through unchanged.

use std::collections::HashMap;
use std::fmt;
use std::path::Path;

use gltf::json as gj;
use gj::accessor::{ComponentType, Type};
use gj::mesh::{Mode, Semantic};
use gj::validation::{Checked, Validate};
use serde_json::{json, Value};

use super::normals::{grouped_normals, vertex_normal_groups};
use crate::{Mesh, Point3};

const GLB_MAGIC: &[u8; 4] = b"glTF";
const CHUNK_JSON: u32 = 0x4E4F_534A;
const CHUNK_BIN: u32 = 0x004E_4942;
const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const FLOAT: u32 = 5126;
const UNSIGNED_INT: u32 = 5125;

/// Extensions that may be required without changing what the geometry is: shading, textures, lights, and
/// KHR_mesh_quantization (read here). Any other required extension is an error.
const HARMLESS_REQUIRED: &[&str] = &[
    "KHR_mesh_quantization",
    "KHR_texture_transform",
    "KHR_texture_basisu",
    "EXT_texture_webp",
    "EXT_texture_avif",
    "MSFT_texture_dds",
    "KHR_lights_punctual",
    "KHR_xmp_json_ld",
];
/// Used (not required) extensions that still make the data unreadable without them: meshopt's fallback
/// buffers hold no bytes.
const UNREADABLE_USED: &[&str] = &["EXT_meshopt_compression", "KHR_meshopt_compression"];
const DRACO: &str = "KHR_draco_mesh_compression";

/// Everything a glTF held besides the triangle positions, for writing it back.
#[derive(Clone)]
pub(crate) struct GltfSource {
    /// The whole JSON document as read (every extension, extra and unknown key).
    json: Value,
    /// Every buffer's bytes (`byteLength` of them), in buffer order.
    buffers: Vec<Vec<u8>>,
    /// The primitive instances that make up the mesh, in vertex order.
    instances: Vec<Instance>,
    /// World-space rest normal of every vertex (`[0, 0, 0]` where the primitive had none).
    rest_normals: Vec<Point3>,
}

impl fmt::Debug for GltfSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("GltfSource")
            .field("buffers", &self.buffers.iter().map(Vec::len).collect::<Vec<_>>())
            .field("instances", &self.instances)
            .finish_non_exhaustive()
    }
}

/// One primitive of one node's mesh: its vertices are `first..first + count` of the mesh.
#[derive(Debug, Clone)]
struct Instance {
    node: usize,
    mesh: usize,
    primitive: usize,
    first: usize,
    count: usize,
    /// Local (mesh) space to world space; the identity for a skinned node.
    world: Affine,
    /// World to local.
    inverse: Affine,
    has_normal: bool,
}

/// Parses a `.gltf` (JSON) or `.glb` file's bytes; `base` is the directory external buffers are relative to
/// (`None`: external buffers are an error).
pub(crate) fn parse(bytes: &[u8], base: Option<&Path>) -> Result<(Mesh, GltfSource), String> {
    let (json_bytes, bin) = split_container(bytes)?;
    let value: Value = serde_json::from_slice(json_bytes).map_err(|e| format!("malformed glTF JSON: {e}"))?;
    if !value.is_object() {
        return Err("malformed glTF JSON: the top level is not an object".into());
    }
    let root: gj::Root = serde_json::from_slice(json_bytes).map_err(|e| format!("malformed glTF: {e}"))?;
    check_version(&root)?;
    check_extensions(&root)?;
    validate(&root)?;
    let buffers = load_buffers(&root, bin, base)?;
    let doc = Doc { root: &root, value: &value, buffers: &buffers, json_len: json_bytes.len() };
    let (mesh, instances, rest_normals) = doc.read_scene()?;
    Ok((mesh, GltfSource { json: value, buffers, instances, rest_normals }))
}

// ---------------------------------------------------------------------------------------------------------
// Container, validation, buffers

/// The JSON text and the BIN chunk (if any) of a GLB, or the whole bytes of a `.gltf`.
fn split_container(bytes: &[u8]) -> Result<(&[u8], Option<&[u8]>), String> {
    let first = bytes.iter().position(|b| !b.is_ascii_whitespace()).map(|i| bytes[i]);
    let bytes_no_bom = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    if first == Some(b'{') || bytes_no_bom.first() == Some(&b'{') {
        return Ok((bytes_no_bom, None));
    }
    if !bytes.starts_with(GLB_MAGIC) {
        let head: String = bytes.iter().take(4).map(|&b| if b.is_ascii_graphic() { b as char } else { '.' }).collect();
        return Err(format!("neither glTF JSON nor GLB (magic `{head}`, expected `glTF`)"));
    }
    if bytes.len() < 12 {
        return Err(format!("GLB header truncated ({} bytes)", bytes.len()));
    }
    let version = le_u32(bytes, 4);
    if version != 2 {
        return Err(format!("GLB version {version} (only 2 is supported)"));
    }
    let length = le_u32(bytes, 8) as usize;
    if length > bytes.len() {
        return Err(format!("GLB header says {length} bytes, the file has {}", bytes.len()));
    }
    let data = &bytes[..length];
    let mut at = 12;
    let mut json = None;
    let mut bin = None;
    while at < data.len() {
        if data.len() - at < 8 {
            return Err(format!("GLB chunk header at byte {at} truncated"));
        }
        let len = le_u32(data, at) as usize;
        let kind = le_u32(data, at + 4);
        let start = at + 8;
        if len > data.len() - start {
            return Err(format!("GLB chunk at byte {at} says {len} bytes, only {} remain", data.len() - start));
        }
        let chunk = &data[start..start + len];
        match kind {
            CHUNK_JSON if json.is_none() && at == 12 => json = Some(chunk),
            CHUNK_JSON => return Err("GLB has a second JSON chunk".into()),
            CHUNK_BIN if bin.is_none() => bin = Some(chunk),
            CHUNK_BIN => return Err("GLB has a second BIN chunk".into()),
            _ if at == 12 => return Err("GLB's first chunk is not JSON".into()),
            _ => {} // unknown chunks are skipped (glTF 2.0, GLB chunks)
        }
        at = start + len;
    }
    let json = json.ok_or("GLB has no JSON chunk")?;
    // Some writers pad the JSON with NULs instead of spaces.
    let end = json.iter().rposition(|&b| b != 0).map_or(0, |i| i + 1);
    let json = &json[..end];
    Ok((json.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(json), bin))
}

fn le_u32(bytes: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
}

fn check_version(root: &gj::Root) -> Result<(), String> {
    let major = |v: &str| v.split('.').next().map(str::to_owned).unwrap_or_default();
    let version = &root.asset.version;
    if major(version) != "2" {
        return Err(format!("glTF version {version} (only 2.x is supported)"));
    }
    if let Some(min) = &root.asset.min_version {
        if major(min) != "2" {
            return Err(format!("glTF minVersion {min} (only 2.x is supported)"));
        }
    }
    Ok(())
}

fn check_extensions(root: &gj::Root) -> Result<(), String> {
    for ext in &root.extensions_required {
        if !(HARMLESS_REQUIRED.contains(&ext.as_str()) || ext.starts_with("KHR_materials_")) {
            return Err(format!("glTF requires extension {ext}, which nsdp does not support"));
        }
    }
    for ext in &root.extensions_used {
        if UNREADABLE_USED.contains(&ext.as_str()) {
            return Err(format!("glTF uses extension {ext}, which nsdp does not support"));
        }
    }
    Ok(())
}

/// The `gltf` crate's validation, less what is checked (required extensions) or tolerated (POSITION without
/// `min`/`max`) here.
fn validate(root: &gj::Root) -> Result<(), String> {
    // The crate's primitive check indexes `accessors` with the POSITION index before checking it.
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, prim) in mesh.primitives.iter().enumerate() {
            if let Some(a) = prim.attributes.get(&Checked::Valid(Semantic::Positions)) {
                if a.value() >= root.accessors.len() {
                    return Err(format!(
                        "mesh {m} primitive {p}: POSITION accessor {} does not exist ({} accessors)",
                        a.value(),
                        root.accessors.len()
                    ));
                }
            }
        }
    }
    let mut errors = Vec::new();
    root.validate(root, gj::Path::new, &mut |path, error| {
        let path = path().to_string();
        let tolerated = path.starts_with("extensionsRequired")
            || (path.contains("POSITION") && (path.ends_with(".min") || path.ends_with(".max")));
        if !tolerated {
            errors.push(format!("{path}: {error}"));
        }
    });
    match errors.len() {
        0 => Ok(()),
        1 => Err(format!("invalid glTF: {}", errors[0])),
        n => Err(format!("invalid glTF: {} (and {} more)", errors[0], n - 1)),
    }
}

/// Every buffer's bytes, cut to its `byteLength`.
fn load_buffers(root: &gj::Root, bin: Option<&[u8]>, base: Option<&Path>) -> Result<Vec<Vec<u8>>, String> {
    root.buffers
        .iter()
        .enumerate()
        .map(|(i, buffer)| {
            let mut data = match buffer.uri.as_deref() {
                None => match bin {
                    Some(bin) if i == 0 => bin.to_vec(),
                    _ => return Err(format!("buffer {i} has no uri and is not a GLB BIN chunk")),
                },
                Some(uri) if uri.starts_with("data:") => {
                    decode_data_uri(uri).map_err(|e| format!("buffer {i}: {e}"))?
                }
                Some(uri) => read_external(uri, base).map_err(|e| format!("buffer {i}: {e}"))?,
            };
            let len = usize::try_from(buffer.byte_length.0).unwrap_or(usize::MAX);
            if data.len() < len {
                return Err(format!("buffer {i} holds {} bytes, its byteLength says {len}", data.len()));
            }
            data.truncate(len);
            Ok(data)
        })
        .collect()
}

fn decode_data_uri(uri: &str) -> Result<Vec<u8>, String> {
    let comma = uri.find(',').ok_or("data: URI without a comma")?;
    if !uri[..comma].ends_with(";base64") {
        return Err("data: URI is not base64".into());
    }
    base64_decode(&uri[comma + 1..]).ok_or_else(|| "data: URI holds invalid base64".into())
}

fn read_external(uri: &str, base: Option<&Path>) -> Result<Vec<u8>, String> {
    let relative = percent_decode(uri).ok_or_else(|| format!("URI `{uri}` is not valid percent-encoded UTF-8"))?;
    let scheme = relative.find(':').is_some_and(|c| !relative[..c].contains('/'));
    if scheme || relative.starts_with('/') || relative.starts_with('\\') {
        return Err(format!("URI `{uri}` is not a relative file path"));
    }
    let base = base.ok_or_else(|| format!("external buffer `{uri}` but no folder to find it in"))?;
    let path = base.join(&relative);
    std::fs::read(&path).map_err(|e| format!("cannot read `{}`: {e}", path.display()))
}

fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = s.get(i + 1..i + 3)?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

const BASE64: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";

fn base64_decode(text: &str) -> Option<Vec<u8>> {
    let mut out = Vec::with_capacity(text.len() / 4 * 3);
    let (mut acc, mut bits) = (0u32, 0u32);
    let mut padding = false;
    for &c in text.as_bytes() {
        let v = match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' | b'-' => 62,
            b'/' | b'_' => 63,
            b'=' => {
                padding = true;
                continue;
            }
            c if c.is_ascii_whitespace() => continue,
            _ => return None,
        };
        if padding {
            return None;
        }
        acc = (acc << 6) | v as u32;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
        }
    }
    Some(out)
}

fn base64_encode(bytes: &[u8]) -> String {
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let n = (chunk[0] as u32) << 16 | (*chunk.get(1).unwrap_or(&0) as u32) << 8 | *chunk.get(2).unwrap_or(&0) as u32;
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(BASE64[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

// ---------------------------------------------------------------------------------------------------------
// Reading the scene

struct Doc<'a> {
    root: &'a gj::Root,
    value: &'a Value,
    buffers: &'a [Vec<u8>],
    json_len: usize,
}

/// Vertex data of one accessor, its components in order (integers as stored, or normalized).
struct Elements {
    values: Vec<f64>,
}

impl Doc<'_> {
    fn read_scene(&self) -> Result<(Mesh, Vec<Instance>, Vec<Point3>), String> {
        let root = self.root;
        let scene = match root.scene {
            Some(s) => s.value(),
            None if !root.scenes.is_empty() => 0,
            None => return Err("glTF has no scene".into()),
        };
        let scene = root.scenes.get(scene).ok_or_else(|| format!("scene {scene} does not exist"))?;

        let mut mesh = Mesh { vertices: Vec::new(), faces: Vec::new() };
        let mut instances = Vec::new();
        let mut rest_normals = Vec::new();
        let mut visited = vec![false; root.nodes.len()];
        let mut stack: Vec<(usize, Affine)> =
            scene.nodes.iter().rev().map(|n| (n.value(), Affine::IDENTITY)).collect();
        while let Some((n, parent)) = stack.pop() {
            let node = root.nodes.get(n).ok_or_else(|| format!("node {n} does not exist"))?;
            if std::mem::replace(&mut visited[n], true) {
                return Err(format!("node {n} is reached twice (the node hierarchy must be a tree)"));
            }
            let world = parent.mul(&self.local_transform(n)?);
            for child in node.children.iter().flatten().rev() {
                stack.push((child.value(), world));
            }
            let Some(m) = node.mesh.map(|m| m.value()) else { continue };
            let skinned = node.skin.is_some();
            let (world, inverse) = if skinned {
                (Affine::IDENTITY, Affine::IDENTITY)
            } else {
                match world.inverse() {
                    Some(inverse) => (world, inverse),
                    None => continue, // invisible (e.g. scale 0): left as it is
                }
            };
            let gmesh = root.meshes.get(m).ok_or_else(|| format!("mesh {m} does not exist"))?;
            for (p, prim) in gmesh.primitives.iter().enumerate() {
                let mode = match prim.mode {
                    Checked::Valid(mode) => mode,
                    Checked::Invalid => return Err(format!("{}: invalid mode", self.label(m, p))),
                };
                if !matches!(mode, Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan) {
                    continue;
                }
                let first = mesh.vertices.len();
                let (count, has_normal) =
                    self.read_primitive(m, p, prim, mode, &world, &inverse, &mut mesh, &mut rest_normals)?;
                instances.push(Instance { node: n, mesh: m, primitive: p, first, count, world, inverse, has_normal });
            }
        }
        if instances.is_empty() {
            return Err("glTF's default scene has no triangle primitives".into());
        }
        if mesh.vertices.len() > u32::MAX as usize {
            return Err(format!("{} vertices (at most {} are supported)", mesh.vertices.len(), u32::MAX));
        }
        Ok((mesh, instances, rest_normals))
    }

    /// Appends one primitive's world-space vertices, triangles and rest normals; returns its vertex count and
    /// whether it has normals.
    #[allow(clippy::too_many_arguments)]
    fn read_primitive(
        &self,
        m: usize,
        p: usize,
        prim: &gj::mesh::Primitive,
        mode: Mode,
        world: &Affine,
        inverse: &Affine,
        mesh: &mut Mesh,
        rest_normals: &mut Vec<Point3>,
    ) -> Result<(usize, bool), String> {
        let label = || self.label(m, p);
        let position = prim
            .attributes
            .get(&Checked::Valid(Semantic::Positions))
            .ok_or_else(|| format!("{}: no POSITION", label()))?
            .value();
        let positions = self.read_vec3(position).map_err(|e| format!("{}: POSITION {e}", label()))?;
        let count = positions.values.len() / 3;
        let first = mesh.vertices.len();
        for (k, p) in positions.values.chunks_exact(3).enumerate() {
            let w = world.point([p[0], p[1], p[2]]).map(|x| x as f32);
            if !w.iter().all(|x| x.is_finite()) {
                return Err(format!("{}: POSITION element {k} is not finite", label()));
            }
            mesh.vertices.push(w);
        }
        let normal = prim.attributes.get(&Checked::Valid(Semantic::Normals)).map(|a| a.value());
        match normal {
            Some(a) => {
                let normals = self.read_vec3(a).map_err(|e| format!("{}: NORMAL {e}", label()))?;
                if normals.values.len() != positions.values.len() {
                    return Err(format!(
                        "{}: NORMAL has {} elements, POSITION {count}",
                        label(),
                        normals.values.len() / 3
                    ));
                }
                rest_normals.extend(
                    normals.values.chunks_exact(3).map(|n| unit64(inverse.transpose_apply([n[0], n[1], n[2]]))),
                );
            }
            None => rest_normals.resize(rest_normals.len() + count, [0.0; 3]),
        }

        let indices: Vec<u32> = match prim.indices {
            Some(a) => {
                let a = a.value();
                let e = self.read(a, &[Type::Scalar], "indices").map_err(|e| format!("{}: indices {e}", label()))?;
                let accessor = &self.root.accessors[a];
                if !matches!(
                    accessor.component_type,
                    Checked::Valid(gj::accessor::GenericComponentType(
                        ComponentType::U8 | ComponentType::U16 | ComponentType::U32
                    ))
                ) || accessor.normalized
                {
                    return Err(format!("{}: indices are not unsigned integers", label()));
                }
                let mut out = Vec::with_capacity(e.values.len());
                for &i in &e.values {
                    if i >= count as f64 {
                        return Err(format!(
                            "{}: index {i} out of range (POSITION has {count} elements)",
                            label()
                        ));
                    }
                    out.push(i as u32);
                }
                out
            }
            None => (0..count as u32).collect(),
        };
        let at = |i: u32| i + first as u32;
        match mode {
            Mode::TriangleStrip | Mode::TriangleFan => {
                for i in 0..indices.len().saturating_sub(2) {
                    let t = if mode == Mode::TriangleFan {
                        [indices[i + 1], indices[i + 2], indices[0]]
                    } else {
                        [indices[i], indices[i + 1 + i % 2], indices[i + 2 - i % 2]]
                    };
                    // Repeated indices only join strips; they have no area.
                    if t[0] != t[1] && t[1] != t[2] && t[0] != t[2] {
                        mesh.faces.push(t.map(at));
                    }
                }
            }
            _ => mesh.faces.extend(indices.chunks_exact(3).map(|t| [at(t[0]), at(t[1]), at(t[2])])),
        }
        Ok((count, normal.is_some()))
    }

    /// `mesh m primitive p`, with the mesh's name if it has one.
    fn label(&self, m: usize, p: usize) -> String {
        match self.value["meshes"][m]["name"].as_str() {
            Some(name) => format!("mesh {m} ({name:?}) primitive {p}"),
            None => format!("mesh {m} primitive {p}"),
        }
    }

    /// A VEC3 attribute: float, or (KHR_mesh_quantization) 8- or 16-bit integers, dequantized; accepted even
    /// where the file does not declare the extension.
    fn read_vec3(&self, a: usize) -> Result<Elements, String> {
        let e = self.read(a, &[Type::Vec3], "VEC3")?;
        let accessor = &self.root.accessors[a];
        if let Checked::Valid(gj::accessor::GenericComponentType(ComponentType::U32)) = accessor.component_type {
            return Err(format!("accessor {a} has componentType UNSIGNED_INT, not FLOAT (nor KHR_mesh_quantization)"));
        }
        Ok(e)
    }

    /// The elements of accessor `a` (sparse substitution applied), checked against `types`.
    fn read(&self, a: usize, types: &[Type], what: &str) -> Result<Elements, String> {
        let accessor = self.root.accessors.get(a).ok_or_else(|| format!("accessor {a} does not exist"))?;
        let (Checked::Valid(ty), Checked::Valid(ct)) = (accessor.type_, accessor.component_type) else {
            return Err(format!("accessor {a} has an invalid type"));
        };
        if !types.contains(&ty) {
            return Err(format!("accessor {a} is {ty:?}, expected {what}"));
        }
        let ct = ct.0;
        let components = match ty {
            Type::Scalar => 1,
            Type::Vec2 => 2,
            Type::Vec3 => 3,
            Type::Vec4 => 4,
            _ => return Err(format!("accessor {a} is a matrix")),
        };
        let size = ct.size();
        let count = usize::try_from(accessor.count.0).map_err(|_| format!("accessor {a}: count too large"))?;
        let normalized = accessor.normalized;
        let mut values = match accessor.buffer_view {
            Some(v) => {
                let (bytes, stride) = self.view(v.value())?;
                let element = size * components;
                let stride = stride.unwrap_or(element);
                if stride < element {
                    return Err(format!("accessor {a}: byteStride {stride} is less than an element ({element})"));
                }
                let offset = accessor.byte_offset.map_or(0, |o| o.0) as usize;
                let needed = match count {
                    0 => Some(0),
                    n => (n - 1).checked_mul(stride).and_then(|x| x.checked_add(offset + element)),
                };
                match needed {
                    Some(needed) if needed <= bytes.len() => {}
                    _ => {
                        return Err(format!(
                            "accessor {a} ({count} elements at byte {offset}) runs past bufferView {} ({} bytes)",
                            v.value(),
                            bytes.len()
                        ))
                    }
                }
                let mut values = Vec::with_capacity(count * components);
                for i in 0..count {
                    let at = offset + i * stride;
                    for c in 0..components {
                        values.push(component(&bytes[at + c * size..], ct, normalized));
                    }
                }
                values
            }
            None => {
                // All zeros (then sparse): bound the count by what the file holds, so a tiny file cannot ask
                // for gigabytes.
                let held = self.json_len + self.buffers.iter().map(Vec::len).sum::<usize>();
                if count > held.max(1 << 20) {
                    return Err(format!("accessor {a} without bufferView claims {count} elements"));
                }
                vec![0.0; count * components]
            }
        };
        if let Some(sparse) = &accessor.sparse {
            let n = usize::try_from(sparse.count.0).unwrap_or(usize::MAX);
            let Checked::Valid(ict) = sparse.indices.component_type else {
                return Err(format!("accessor {a}: sparse indices have an invalid componentType"));
            };
            let ict = ict.0;
            let (ibytes, _) = self.view(sparse.indices.buffer_view.value())?;
            let (vbytes, _) = self.view(sparse.values.buffer_view.value())?;
            let ioff = sparse.indices.byte_offset.0 as usize;
            let voff = sparse.values.byte_offset.0 as usize;
            let fits = |off: usize, elem: usize, len: usize| {
                n.checked_mul(elem).and_then(|x| x.checked_add(off)).is_some_and(|end| end <= len)
            };
            if !fits(ioff, ict.size(), ibytes.len()) || !fits(voff, size * components, vbytes.len()) {
                return Err(format!("accessor {a}: {n} sparse elements run past their bufferViews"));
            }
            for s in 0..n {
                let i = component(&ibytes[ioff + s * ict.size()..], ict, false);
                if i >= count as f64 {
                    return Err(format!("accessor {a}: sparse index {i} out of range ({count} elements)"));
                }
                let i = i as usize;
                for c in 0..components {
                    let at = voff + (s * components + c) * size;
                    values[i * components + c] = component(&vbytes[at..], ct, normalized);
                }
            }
        }
        Ok(Elements { values })
    }

    /// The bytes of buffer view `v` and its stride.
    fn view(&self, v: usize) -> Result<(&[u8], Option<usize>), String> {
        let view = self.root.buffer_views.get(v).ok_or_else(|| format!("bufferView {v} does not exist"))?;
        let b = view.buffer.value();
        let buffer = self.buffers.get(b).ok_or_else(|| format!("bufferView {v}: buffer {b} does not exist"))?;
        let offset = view.byte_offset.map_or(0, |o| o.0);
        let end = offset.checked_add(view.byte_length.0).unwrap_or(u64::MAX);
        if end > buffer.len() as u64 {
            return Err(format!(
                "bufferView {v} (bytes {offset}..{end}) runs past buffer {b} ({} bytes)",
                buffer.len()
            ));
        }
        Ok((&buffer[offset as usize..end as usize], view.byte_stride.map(|s| s.0)))
    }

    /// A node's local transform, from the JSON numbers (f64) rather than the crate's f32 copy.
    fn local_transform(&self, n: usize) -> Result<Affine, String> {
        let node = &self.value["nodes"][n];
        let numbers = |key: &str, len: usize| -> Result<Option<Vec<f64>>, String> {
            match node.get(key) {
                None => Ok(None),
                Some(Value::Array(a)) if a.len() == len => a
                    .iter()
                    .map(|x| x.as_f64())
                    .collect::<Option<Vec<_>>>()
                    .map(Some)
                    .ok_or_else(|| format!("node {n}: `{key}` is not {len} numbers")),
                Some(_) => Err(format!("node {n}: `{key}` is not {len} numbers")),
            }
        };
        if let Some(m) = numbers("matrix", 16)? {
            // Column-major: element (row r, column c) is m[4 c + r].
            let mut a = Affine::IDENTITY;
            for (r, row) in a.m.iter_mut().enumerate() {
                for (c, x) in row.iter_mut().enumerate() {
                    *x = m[4 * c + r];
                }
            }
            return Ok(a);
        }
        let t = numbers("translation", 3)?.unwrap_or(vec![0.0; 3]);
        let s = numbers("scale", 3)?.unwrap_or(vec![1.0; 3]);
        let q = numbers("rotation", 4)?.unwrap_or(vec![0.0, 0.0, 0.0, 1.0]);
        let len = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        if !(len > 0.0 && len.is_finite()) {
            return Err(format!("node {n}: rotation is not a quaternion"));
        }
        let [x, y, z, w] = [q[0] / len, q[1] / len, q[2] / len, q[3] / len];
        let r = [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
            [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
            [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
        ];
        let mut a = Affine::IDENTITY;
        for i in 0..3 {
            for j in 0..3 {
                a.m[i][j] = r[i][j] * s[j];
            }
            a.m[i][3] = t[i];
        }
        Ok(a)
    }
}

/// One component at the start of `bytes` (which holds at least one), normalized to [-1, 1] or [0, 1] when
/// `normalized`.
fn component(bytes: &[u8], ct: ComponentType, normalized: bool) -> f64 {
    let b = |n: usize| bytes[n];
    match ct {
        ComponentType::I8 => {
            let v = b(0) as i8 as f64;
            if normalized {
                (v / 127.0).max(-1.0)
            } else {
                v
            }
        }
        ComponentType::U8 => {
            let v = b(0) as f64;
            if normalized {
                v / 255.0
            } else {
                v
            }
        }
        ComponentType::I16 => {
            let v = i16::from_le_bytes([b(0), b(1)]) as f64;
            if normalized {
                (v / 32767.0).max(-1.0)
            } else {
                v
            }
        }
        ComponentType::U16 => {
            let v = u16::from_le_bytes([b(0), b(1)]) as f64;
            if normalized {
                v / 65535.0
            } else {
                v
            }
        }
        ComponentType::U32 => u32::from_le_bytes([b(0), b(1), b(2), b(3)]) as f64,
        ComponentType::F32 => f32::from_le_bytes([b(0), b(1), b(2), b(3)]) as f64,
    }
}

fn unit64(n: [f64; 3]) -> Point3 {
    let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    if l > 0.0 && l.is_finite() {
        n.map(|x| (x / l) as f32)
    } else {
        [0.0; 3]
    }
}

/// An affine map: rows of the 3×4 matrix `[L | t]`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Affine {
    m: [[f64; 4]; 3],
}

impl Affine {
    const IDENTITY: Affine = Affine { m: [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]] };

    fn mul(&self, o: &Affine) -> Affine {
        let mut out = Affine::IDENTITY;
        for r in 0..3 {
            for c in 0..4 {
                let mut x = if c == 3 { self.m[r][3] } else { 0.0 };
                for k in 0..3 {
                    x += self.m[r][k] * o.m[k][c];
                }
                out.m[r][c] = x;
            }
        }
        out
    }

    fn point(&self, p: [f64; 3]) -> [f64; 3] {
        let m = &self.m;
        std::array::from_fn(|r| m[r][0] * p[0] + m[r][1] * p[1] + m[r][2] * p[2] + m[r][3])
    }

    /// `Lᵀ n`: a world normal to local with `self` the local-to-world map, or a local normal to world with
    /// `self` the inverse.
    fn transpose_apply(&self, n: [f64; 3]) -> [f64; 3] {
        let m = &self.m;
        std::array::from_fn(|c| m[0][c] * n[0] + m[1][c] * n[1] + m[2][c] * n[2])
    }

    /// The inverse, `None` when the linear part is singular (or not finite).
    fn inverse(&self) -> Option<Affine> {
        let m = &self.m;
        let cof = |r0: usize, r1: usize, c0: usize, c1: usize| m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0];
        // Adjugate: inv[i][j] = cofactor(j, i) / det.
        let adj = [
            [cof(1, 2, 1, 2), -cof(0, 2, 1, 2), cof(0, 1, 1, 2)],
            [-cof(1, 2, 0, 2), cof(0, 2, 0, 2), -cof(0, 1, 0, 2)],
            [cof(1, 2, 0, 1), -cof(0, 2, 0, 1), cof(0, 1, 0, 1)],
        ];
        let det = m[0][0] * adj[0][0] + m[0][1] * adj[1][0] + m[0][2] * adj[2][0];
        let scale = m.iter().flat_map(|r| &r[..3]).fold(0.0f64, |s, x| s.max(x.abs()));
        if !(det.is_finite() && det.abs() > 1e-12 * scale * scale * scale) || !m.iter().flatten().all(|x| x.is_finite())
        {
            return None;
        }
        let mut inv = Affine::IDENTITY;
        for i in 0..3 {
            for j in 0..3 {
                inv.m[i][j] = adj[i][j] / det;
            }
        }
        // Translation still 0 here, so this is L⁻¹ t.
        let t = inv.point([m[0][3], m[1][3], m[2][3]]);
        for i in 0..3 {
            inv.m[i][3] = -t[i];
        }
        Some(inv)
    }
}

// ---------------------------------------------------------------------------------------------------------
// Writing

/// New binary data and the bufferViews and accessors that describe it, numbered after `view_base` and
/// `accessor_base` existing ones.
struct Builder {
    bin: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
    view_base: usize,
    accessor_base: usize,
}

impl Builder {
    fn new(bin: Vec<u8>, view_base: usize, accessor_base: usize) -> Builder {
        Builder { bin, views: Vec::new(), accessors: Vec::new(), view_base, accessor_base }
    }

    fn view(&mut self, bytes: impl IntoIterator<Item = u8>, target: Option<u32>) -> usize {
        while self.bin.len() % 4 != 0 {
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

    fn accessor(&mut self, accessor: Value) -> usize {
        self.accessors.push(accessor);
        self.accessor_base + self.accessors.len() - 1
    }

    /// A FLOAT VEC3 accessor; with `min`/`max` when `bounds` (required for POSITION and morph POSITION).
    fn vec3(&mut self, data: &[Point3], bounds: bool, target: Option<u32>) -> usize {
        let view = self.view(data.iter().flatten().flat_map(|x| x.to_le_bytes()), target);
        let mut accessor = json!({ "bufferView": view, "componentType": FLOAT, "count": data.len(), "type": "VEC3" });
        if bounds {
            let mut min = [f32::INFINITY; 3];
            let mut max = [f32::NEG_INFINITY; 3];
            for p in data {
                for k in 0..3 {
                    min[k] = min[k].min(p[k]);
                    max[k] = max[k].max(p[k]);
                }
            }
            accessor["min"] = json!(min.map(f64::from));
            accessor["max"] = json!(max.map(f64::from));
        }
        self.accessor(accessor)
    }

    /// A FLOAT SCALAR accessor (animation input or output); with `min`/`max` when `bounds`.
    fn scalars(&mut self, data: &[f32], bounds: bool) -> usize {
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

    fn indices(&mut self, faces: &[[u32; 3]]) -> usize {
        let view = self.view(faces.iter().flatten().flat_map(|i| i.to_le_bytes()), Some(ELEMENT_ARRAY_BUFFER));
        self.accessor(json!({
            "bufferView": view, "componentType": UNSIGNED_INT, "count": faces.len() * 3, "type": "SCALAR"
        }))
    }

    /// Appends the new views and accessors to `doc`, makes `bin` its one buffer and returns the file: GLB, or
    /// `.gltf` JSON with the buffer as a `data:` URI.
    fn finish(self, mut doc: Value, buffer: Value, glb: bool) -> Result<Vec<u8>, String> {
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

fn extend_array(doc: &mut Value, key: &str, items: Vec<Value>) {
    if items.is_empty() {
        return;
    }
    match doc.get_mut(key) {
        Some(Value::Array(a)) => a.extend(items),
        _ => doc[key] = Value::Array(items),
    }
}

/// A GLB: header, JSON chunk (padded with spaces), BIN chunk (padded with zeros).
fn glb_bytes(json: &[u8], bin: &[u8]) -> Result<Vec<u8>, String> {
    let pad = |n: usize| n.div_ceil(4) * 4;
    let total = 12 + 8 + pad(json.len()) + 8 + pad(bin.len());
    let total32 = u32::try_from(total).map_err(|_| format!("{total} bytes is too large for a GLB (4 GiB)"))?;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(GLB_MAGIC);
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&total32.to_le_bytes());
    out.extend_from_slice(&(pad(json.len()) as u32).to_le_bytes());
    out.extend_from_slice(&CHUNK_JSON.to_le_bytes());
    out.extend_from_slice(json);
    out.resize(20 + pad(json.len()), b' ');
    out.extend_from_slice(&(pad(bin.len()) as u32).to_le_bytes());
    out.extend_from_slice(&CHUNK_BIN.to_le_bytes());
    out.extend_from_slice(bin);
    out.resize(total, 0);
    Ok(out)
}

/// The input glTF with `vertices` (world space, as [`parse`] gave them) as positions, normals recomputed.
///
/// Everything else stays: materials, textures and images, UVs, skins, animations, morph targets, extensions,
/// extras, names. The output has one buffer (the GLB BIN chunk, or a `data:` URI for `.gltf`): every input
/// buffer in order, then new POSITION (and NORMAL, where the input had one) accessors for each primitive
/// instance, the primitives repointed to them; the old ones stay in the file, unreferenced. A mesh used by
/// several nodes gets a copy per further node, so each instance keeps its own deformation. Images referenced
/// by a relative URI are written as they were and so resolve against the output's folder.
pub(crate) fn write_like(source: &GltfSource, rest: &Mesh, vertices: &[Point3], glb: bool) -> Result<Vec<u8>, String> {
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

    // Normals by group: welded position + equal rest normal (so a UV seam stays smooth).
    let any_normal = source.instances.iter().any(|i| i.has_normal);
    let (group_of, new_normals) = if any_normal {
        let (group_of, groups) = vertex_normal_groups(&rest.vertices, &source.rest_normals);
        let corners: Vec<u32> = rest.faces.iter().flatten().map(|&v| group_of[v as usize]).collect();
        let normals = grouped_normals(vertices, &rest.faces, &corners, groups);
        (group_of, normals)
    } else {
        (Vec::new(), Vec::new())
    };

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
        let local: Vec<Point3> = vertices[range.clone()]
            .iter()
            .map(|v| inst.inverse.point(v.map(f64::from)).map(|x| x as f32))
            .collect();
        if let Some(i) = local.iter().position(|v| !v.iter().all(|x| x.is_finite())) {
            return Err(format!("position {} is not finite in its node's space", inst.first + i));
        }
        let position = builder.vec3(&local, true, Some(ARRAY_BUFFER));
        let prim = &mut doc["meshes"][mesh]["primitives"][inst.primitive];
        prim["attributes"]["POSITION"] = json!(position);
        if inst.has_normal {
            let normals: Vec<Point3> = range
                .map(|v| {
                    let n = new_normals[group_of[v] as usize];
                    let n = if n == [0.0; 3] { source.rest_normals[v] } else { n };
                    unit64(inst.world.transpose_apply(n.map(f64::from)))
                })
                .collect();
            let normal = builder.vec3(&normals, false, Some(ARRAY_BUFFER));
            doc["meshes"][mesh]["primitives"][inst.primitive]["attributes"]["NORMAL"] = json!(normal);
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
    let buffer = doc["buffers"][0].clone();
    builder.finish(doc, buffer, glb)
}

/// Smooth unit normals of `mesh`, one per vertex; copies of a position share one (welded groups).
fn smooth_normals(mesh: &Mesh) -> Vec<Point3> {
    let same = vec![[0.0, 0.0, 1.0]; mesh.vertices.len()];
    let (group_of, groups) = vertex_normal_groups(&mesh.vertices, &same);
    let corners: Vec<u32> = mesh.faces.iter().flatten().map(|&v| group_of.get(v as usize).copied().unwrap_or(u32::MAX)).collect();
    let normals = grouped_normals(&mesh.vertices, &mesh.faces, &corners, groups);
    group_of
        .iter()
        .map(|&g| match normals[g as usize] {
            [0.0, 0.0, 0.0] => [0.0, 0.0, 1.0],
            n => n,
        })
        .collect()
}

fn plain_doc(primitive: Value) -> Value {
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

/// A GLB of `base` with one morph target per frame (`frames[i]`: that frame's positions) and an animation at
/// `fps` that shows frame i at time i / fps (STEP interpolation of the mesh weights).
///
/// Targets are named `frame_0000`, ... (`extras.targetNames`, which three.js and Blender read) and carry NORMAL
/// displacements too, so shading follows the motion. Panics if a frame's length differs from `base`'s.
pub fn write_morph_animation(base: &Mesh, frames: &[Vec<Point3>], fps: f32) -> Vec<u8> {
    let mut b = Builder::new(Vec::new(), 0, 0);
    let position = b.vec3(&base.vertices, true, Some(ARRAY_BUFFER));
    let base_normals = smooth_normals(base);
    let normal = b.vec3(&base_normals, false, Some(ARRAY_BUFFER));
    let mut targets = Vec::with_capacity(frames.len());
    for frame in frames {
        assert_eq!(frame.len(), base.vertices.len(), "a frame has one position per base vertex");
        let d: Vec<Point3> = frame.iter().zip(&base.vertices).map(|(f, v)| std::array::from_fn(|k| f[k] - v[k])).collect();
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
        doc["meshes"][0]["weights"] = json!(vec![0.0; n]);
        let names: Vec<String> = (0..n).map(|i| format!("frame_{i:04}")).collect();
        doc["meshes"][0]["extras"] = json!({ "targetNames": names });
        let fps = if fps > 0.0 && fps.is_finite() { fps } else { 1.0 };
        let times: Vec<f32> = (0..n).map(|i| i as f32 / fps).collect();
        let weights: Vec<f32> = (0..n * n).map(|k| if k / n == k % n { 1.0 } else { 0.0 }).collect();
        let input = b.scalars(&times, true);
        let output = b.scalars(&weights, false);
        doc["animations"] = json!([{
            "name": "frames",
            "samplers": [{ "input": input, "output": output, "interpolation": "STEP" }],
            "channels": [{ "sampler": 0, "target": { "node": 0, "path": "weights" } }],
        }]);
    }
    b.finish(doc, json!({}), true).expect("a morph animation under 4 GiB")
}
