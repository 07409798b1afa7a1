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
//! (`byteStride`) buffer views, `data:` URIs, external buffers relative to the file (relative paths only, and
//! only when the caller gives a folder) and the GLB BIN chunk are read; quantized positions
//! (KHR_mesh_quantization) are dequantized. A required extension other than those that only shade
//! (`KHR_materials_*`, texture and light extensions, [`HARMLESS_REQUIRED`]) is an error naming it (Draco,
//! meshopt, GPU instancing, ...); meshopt is an error even when only used, as its fallback holds no data;
//! Draco when only used is read from its uncompressed fallback. Extensions that are only used pass through.
//!
//! The JSON is read twice: as `gltf::json::Root` (structure, validated by the `gltf` crate) and as a
//! `serde_json::Value`, which keeps every extension, extra and unknown key. Writing edits the `Value`, so what
//! nsdp does not know passes through unchanged.

use std::collections::HashMap;
use std::fmt;
use std::path::Path;

use gj::accessor::{ComponentType, Type};
use gj::mesh::{Mode, Semantic};
use gj::validation::{Checked, Validate};
use gltf::json as gj;
use serde_json::{json, Value};

use super::normals::{carry_normals, grouped_normals, vertex_normal_groups};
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

/// The `gltf` crate's validation, less what is checked here (required extensions) or tolerated: POSITION
/// without `min`/`max`, an accessor without bufferView (all zeros, as the glTF spec allows).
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
        let missing = error == gj::validation::Error::Missing;
        let tolerated = path.starts_with("extensionsRequired")
            || (path.contains("POSITION") && (path.ends_with(".min") || path.ends_with(".max")))
            // The spec allows an accessor without bufferView (zeros); the crate does not.
            || (missing && path.starts_with("accessors[") && path.ends_with("].bufferView"));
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
        let n =
            (chunk[0] as u32) << 16 | (*chunk.get(1).unwrap_or(&0) as u32) << 8 | *chunk.get(2).unwrap_or(&0) as u32;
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
        let mut stack: Vec<(usize, Affine)> = scene.nodes.iter().rev().map(|n| (n.value(), Affine::IDENTITY)).collect();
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
        let draco = self.value["meshes"][m]["primitives"][p]["extensions"].get(DRACO).is_some();
        if draco && self.root.accessors.get(position).is_some_and(|a| a.buffer_view.is_none()) {
            return Err(format!(
                "{}: compressed with {DRACO} (no fallback data), which nsdp does not support",
                label()
            ));
        }
        let positions = self.read_vec3(position).map_err(|e| format!("{}: POSITION {e}", label()))?;
        let count = positions.values.len() / 3;
        let first = mesh.vertices.len();
        if first + count > u32::MAX as usize {
            return Err(format!("more than {} vertices", u32::MAX));
        }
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
                        return Err(format!("{}: index {i} out of range (POSITION has {count} elements)", label()));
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
                    n => (n - 1)
                        .checked_mul(stride)
                        .and_then(|x| x.checked_add(offset))
                        .and_then(|x| x.checked_add(element)),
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
        let end = offset.saturating_add(view.byte_length.0);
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
        let finite = m.iter().flatten().all(|x| x.is_finite());
        if !(finite && det.is_finite() && det.abs() > 1e-12 * scale * scale * scale) {
            return None;
        }
        let linear = Affine { m: adj.map(|row| [row[0] / det, row[1] / det, row[2] / det, 0.0]) };
        // Translation: -L⁻¹ t.
        let t = linear.point([m[0][3], m[1][3], m[2][3]]);
        Some(Affine { m: std::array::from_fn(|r| [linear.m[r][0], linear.m[r][1], linear.m[r][2], -t[r]]) })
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

    fn accessor(&mut self, accessor: Value) -> usize {
        self.accessors.push(accessor);
        self.accessor_base + self.accessors.len() - 1
    }

    /// A FLOAT VEC3 accessor; with `min`/`max` when `bounds` (required for POSITION and morph POSITION).
    fn vec3(&mut self, data: &[Point3], bounds: bool, target: Option<u32>) -> usize {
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
/// several nodes gets a copy per further node, so each instance keeps its own deformation (a node outside the
/// default scene that shares the first instance's mesh sees that instance's positions). A skinned instance's
/// positions are written as given (bind pose, no node transform). Images referenced by a relative URI are
/// written as they were and so resolve against the output's folder. TANGENTs are kept as they were (not
/// recomputed); a Draco extension on a rewritten primitive is dropped, as its data holds the old shape.
pub(crate) fn write_like(source: &GltfSource, rest: &Mesh, vertices: &[Point3], glb: bool) -> Result<Vec<u8>, String> {
    write_like_with(source, rest, vertices, glb, None)
}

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

fn write_like_with(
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
fn embed_data_uri_images(doc: &mut Value, b: &mut Builder) {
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
fn add_frame_animation(doc: &mut Value, b: &mut Builder, animated: &[(usize, usize)], n: usize, fps: f32) {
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

/// Smooth unit normals of `mesh`, one per vertex; copies of a position share one (welded groups).
fn smooth_normals(mesh: &Mesh) -> Vec<Point3> {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A glTF under construction: JSON plus one buffer.
    struct Fixture {
        doc: Value,
        b: Builder,
    }

    impl Fixture {
        fn new(doc: Value) -> Fixture {
            Fixture { doc, b: Builder::new(Vec::new(), 0, 0) }
        }
        fn vec3(&mut self, p: &[Point3]) -> usize {
            self.b.vec3(p, true, None)
        }
        fn indices(&mut self, ct: u32, idx: &[u32]) -> usize {
            let size = match ct {
                5121 => 1,
                5123 => 2,
                _ => 4,
            };
            let bytes: Vec<u8> = idx.iter().flat_map(|i| i.to_le_bytes()[..size].to_vec()).collect();
            let view = self.b.view(bytes, None);
            self.b.accessor(json!({ "bufferView": view, "componentType": ct, "count": idx.len(), "type": "SCALAR" }))
        }
        fn glb(self) -> Vec<u8> {
            self.b.finish(self.doc, json!({}), true).unwrap()
        }
        fn gltf(self) -> Vec<u8> {
            self.b.finish(self.doc, json!({}), false).unwrap()
        }
    }

    const TRI: [Point3; 3] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    const QUAD: [Point3; 4] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]];

    fn doc(nodes: Value, meshes: Value) -> Value {
        let roots: Vec<usize> = (0..nodes.as_array().unwrap().len()).collect();
        json!({ "asset": { "version": "2.0" }, "scene": 0, "scenes": [{ "nodes": roots }], "nodes": nodes, "meshes": meshes })
    }

    /// One node, one mesh of the given primitives.
    fn one_mesh(primitives: Value) -> Value {
        doc(json!([{ "mesh": 0 }]), json!([{ "primitives": primitives }]))
    }

    fn read(bytes: &[u8]) -> (Mesh, GltfSource) {
        parse(bytes, None).unwrap_or_else(|e| panic!("parse failed: {e}"))
    }

    fn err(bytes: &[u8]) -> String {
        let e = parse(bytes, None).expect_err("an error");
        assert!(!e.contains('\n'), "one line: {e}");
        e
    }

    fn close(a: &[Point3], b: &[Point3], tol: f32) {
        assert_eq!(a.len(), b.len());
        for (p, q) in a.iter().zip(b) {
            for k in 0..3 {
                assert!((p[k] - q[k]).abs() <= tol * (1.0 + q[k].abs()), "{p:?} vs {q:?}");
            }
        }
    }

    #[test]
    fn node_trs_and_matrix_transforms_compose_and_a_mesh_used_twice_appears_twice() {
        let mut f = Fixture::new(Value::Null);
        let p = f.vec3(&TRI);
        let h = std::f64::consts::FRAC_1_SQRT_2;
        f.doc = json!({
            "asset": { "version": "2.0" }, "scene": 0, "scenes": [{ "nodes": [0] }],
            "nodes": [
                { "mesh": 0, "translation": [10, 0, 0], "rotation": [0, 0, h, h], "scale": [2, 2, 2], "children": [1] },
                { "mesh": 0, "matrix": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 5, 1] },
            ],
            "meshes": [{ "primitives": [{ "attributes": { "POSITION": p } }] }],
        });
        let (mesh, _) = read(&f.glb());
        let expected = [
            [10.0, 0.0, 0.0],
            [10.0, 2.0, 0.0],
            [8.0, 0.0, 0.0],
            [10.0, 0.0, 10.0],
            [10.0, 2.0, 10.0],
            [8.0, 0.0, 10.0],
        ];
        close(&mesh.vertices, &expected, 1e-6);
        assert_eq!(mesh.faces, vec![[0, 1, 2], [3, 4, 5]]);
    }

    #[test]
    fn primitives_then_meshes_in_scene_order_depth_first() {
        let mut f = Fixture::new(Value::Null);
        let a = f.vec3(&[[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [1.0, 0.0, 1.0]]);
        let b = f.vec3(&[[2.0, 0.0, 0.0], [2.0, 1.0, 0.0], [2.0, 0.0, 1.0]]);
        let c = f.vec3(&[[3.0, 0.0, 0.0], [3.0, 1.0, 0.0], [3.0, 0.0, 1.0]]);
        let d = f.vec3(&[[4.0, 0.0, 0.0], [4.0, 1.0, 0.0], [4.0, 0.0, 1.0]]);
        // Scene roots [2, 0]; node 2 has child 1; so: node 2 (mesh 1: c), node 1 (mesh 2: d), node 0 (mesh 0: a, b).
        f.doc = json!({
            "asset": { "version": "2.0" }, "scenes": [{ "nodes": [2, 0] }],
            "nodes": [{ "mesh": 0 }, { "mesh": 2 }, { "mesh": 1, "children": [1] }],
            "meshes": [
                { "primitives": [{ "attributes": { "POSITION": a } }, { "attributes": { "POSITION": b } }] },
                { "primitives": [{ "attributes": { "POSITION": c } }] },
                { "primitives": [{ "attributes": { "POSITION": d } }] },
            ],
        });
        let (mesh, _) = read(&f.gltf());
        let xs: Vec<f32> = mesh.vertices.iter().step_by(3).map(|v| v[0]).collect();
        assert_eq!(xs, vec![3.0, 4.0, 1.0, 2.0]);
        assert_eq!(mesh.faces, vec![[0, 1, 2], [3, 4, 5], [6, 7, 8], [9, 10, 11]]);
    }

    #[test]
    fn non_indexed_and_u8_u16_u32_indices() {
        for ct in [0, 5121, 5123, 5125] {
            let mut f = Fixture::new(Value::Null);
            let p = f.vec3(&QUAD);
            let mut prim = json!({ "attributes": { "POSITION": p } });
            if ct != 0 {
                prim["indices"] = json!(f.indices(ct, &[0, 1, 2, 0, 2, 3]));
            }
            f.doc = one_mesh(json!([prim]));
            let (mesh, _) = read(&f.glb());
            assert_eq!(mesh.vertices, QUAD.to_vec());
            let faces = if ct == 0 { vec![[0, 1, 2]] } else { vec![[0, 1, 2], [0, 2, 3]] };
            assert_eq!(mesh.faces, faces, "componentType {ct}");
        }
    }

    #[test]
    fn interleaved_views_and_quantized_positions() {
        let mut f = Fixture::new(Value::Null);
        // POSITION and NORMAL interleaved, stride 24.
        let bytes: Vec<u8> =
            TRI.iter().flat_map(|p| [*p, [0.0, 0.0, 1.0]]).flatten().flat_map(|x: f32| x.to_le_bytes()).collect();
        let v = f.b.view(bytes, None);
        f.b.views[v]["byteStride"] = json!(24);
        let p = f.b.accessor(json!({ "bufferView": v, "componentType": FLOAT, "count": 3, "type": "VEC3" }));
        let n = f
            .b
            .accessor(json!({ "bufferView": v, "byteOffset": 12, "componentType": FLOAT, "count": 3, "type": "VEC3" }));
        // Normalized u16 positions (KHR_mesh_quantization), stride 8 (padded).
        let q: Vec<u8> = [[0u16, 0, 0, 0], [65535, 0, 0, 0], [0, 65535, 0, 0]]
            .iter()
            .flatten()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        let qv = f.b.view(q, None);
        f.b.views[qv]["byteStride"] = json!(8);
        let qa = f.b.accessor(
            json!({ "bufferView": qv, "componentType": 5123, "normalized": true, "count": 3, "type": "VEC3" }),
        );
        f.doc =
            one_mesh(json!([{ "attributes": { "POSITION": p, "NORMAL": n } }, { "attributes": { "POSITION": qa } }]));
        f.doc["extensionsUsed"] = json!(["KHR_mesh_quantization"]);
        f.doc["extensionsRequired"] = json!(["KHR_mesh_quantization"]);
        let (mesh, source) = read(&f.glb());
        close(&mesh.vertices, &[TRI, TRI].concat(), 1e-6);
        assert_eq!(source.rest_normals[..3], [[0.0, 0.0, 1.0]; 3]);
        assert_eq!(source.rest_normals[3..], [[0.0; 3]; 3]);
    }

    #[test]
    fn sparse_accessors_substitute_elements() {
        let mut f = Fixture::new(Value::Null);
        let base = f.vec3(&TRI);
        let iv = f.b.view(1u16.to_le_bytes(), None);
        let vv = f.b.view([5.0f32, 6.0, 7.0].iter().flat_map(|x| x.to_le_bytes()), None);
        let sparse = json!({ "count": 1, "indices": { "bufferView": iv, "componentType": 5123 }, "values": { "bufferView": vv } });
        f.b.accessors[base]["sparse"] = sparse.clone();
        // Without a bufferView: zeros, then the sparse values.
        let zero = f.b.accessor(json!({ "componentType": FLOAT, "count": 3, "type": "VEC3", "sparse": sparse }));
        f.doc = one_mesh(json!([{ "attributes": { "POSITION": base } }, { "attributes": { "POSITION": zero } }]));
        let (mesh, _) = read(&f.glb());
        let expected = [TRI[0], [5.0, 6.0, 7.0], TRI[2], [0.0; 3], [5.0, 6.0, 7.0], [0.0; 3]];
        assert_eq!(mesh.vertices, expected.to_vec());
    }

    #[test]
    fn skinned_node_keeps_its_bind_pose_and_singular_nodes_are_left_out() {
        let mut f = Fixture::new(Value::Null);
        let p = f.vec3(&TRI);
        f.doc = doc(
            json!([
                { "mesh": 0, "skin": 0, "translation": [5, 5, 5] },
                { "translation": [1, 0, 0] },
                { "mesh": 0, "scale": [0, 0, 0] },
            ]),
            json!([{ "primitives": [{ "attributes": { "POSITION": p } }] }]),
        );
        f.doc["skins"] = json!([{ "joints": [1] }]);
        let (mesh, source) = read(&f.glb());
        assert_eq!(mesh.vertices, TRI.to_vec());
        assert_eq!(source.instances.len(), 1);
    }

    #[test]
    fn strips_and_fans_become_triangles() {
        let mut f = Fixture::new(Value::Null);
        let p = f.vec3(&QUAD);
        let strip = f.indices(5123, &[0, 1, 3, 2]);
        f.doc = one_mesh(json!([
            { "attributes": { "POSITION": p }, "indices": strip, "mode": 5 },
            { "attributes": { "POSITION": p }, "mode": 6 },
            { "attributes": { "POSITION": p }, "mode": 1 },
        ]));
        let (mesh, source) = read(&f.glb());
        assert_eq!(mesh.vertices.len(), 8, "the LINES primitive is skipped");
        assert_eq!(source.instances.len(), 2);
        assert_eq!(mesh.faces, vec![[0, 1, 3], [1, 2, 3], [5, 6, 4], [6, 7, 4]]);
    }

    /// A textured, skinned, animated fixture with extensions, extras and unknown keys; the mesh is on a
    /// rotated, translated, scaled node and has NORMAL and TEXCOORD_0.
    #[test]
    fn an_animation_of_a_gltf_keeps_the_file_and_adds_targets_per_instance() {
        let (mesh, source) = read(&rich());
        // The two instances of the quad (a moved node and a skinned one) move differently in each frame.
        let frames: Vec<Vec<Point3>> =
            (1..=3).map(|i| mesh.vertices.iter().map(|p| [p[0], p[1], p[2] + i as f32 * 0.1]).collect()).collect();
        let bytes = write_like_animated(&source, &mesh, &frames, 12.0).unwrap();
        let (again, out) = read(&bytes);
        close(&again.vertices, &mesh.vertices, 1e-6);
        let j = &out.json;
        assert_eq!(j["materials"], source.json["materials"], "materials kept");
        assert_eq!(j["skins"], source.json["skins"], "skins kept");
        let animations = j["animations"].as_array().unwrap();
        assert_eq!(animations.len(), 2, "the file's animation and nsdp's");
        assert_eq!(animations[0]["name"], "turn");
        assert_eq!(animations[1]["name"], "nsdp");
        let nodes: Vec<u64> = animations[1]["channels"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c["target"]["node"].as_u64().unwrap())
            .collect();
        assert_eq!(nodes, vec![0, 2], "one weights channel per deformed node");
        for node in [0usize, 2] {
            let m = j["nodes"][node]["mesh"].as_u64().unwrap() as usize;
            assert_eq!(j["meshes"][m]["primitives"][0]["targets"].as_array().unwrap().len(), 3);
            assert_eq!(j["meshes"][m]["weights"], json!([0.0, 0.0, 0.0]));
        }
        // A mesh that already has morph targets is refused: its weights would change meaning.
        let morphed = write_morph_animation(&mesh, &frames, 12.0);
        let (m2, s2) = read(&morphed);
        let e = write_like_animated(&s2, &m2, &frames, 12.0).unwrap_err();
        assert!(e.contains("already has morph targets"), "{e}");
    }

    #[test]
    fn a_glb_holds_data_uri_images_in_its_binary_chunk() {
        let (mesh, mut source) = read(&rich());
        let png = [0x89u8, b'P', b'N', b'G', 13, 10, 26, 10];
        source.json["images"][0] = json!({ "uri": format!("data:image/png;base64,{}", base64_encode(&png)) });
        let (_, out) = read(&write_like(&source, &mesh, &mesh.vertices, true).unwrap());
        let image = &out.json["images"][0];
        assert!(image.get("uri").is_none(), "{image}");
        assert_eq!(image["mimeType"], "image/png");
        let view = &out.json["bufferViews"][image["bufferView"].as_u64().unwrap() as usize];
        let start = view["byteOffset"].as_u64().unwrap() as usize;
        assert_eq!(&out.buffers[0][start..start + png.len()], &png);
        // A .gltf output keeps the data URI as it was.
        let (_, text) = read(&write_like(&source, &mesh, &mesh.vertices, false).unwrap());
        assert_eq!(text.json["images"][0], source.json["images"][0]);
    }

    fn rich() -> Vec<u8> {
        let mut f = Fixture::new(Value::Null);
        let p = f.vec3(&QUAD);
        let n = f.b.vec3(&[[0.0, 0.0, 1.0]; 4], false, None);
        let uv_view = f.b.view([0.0f32; 8].iter().flat_map(|x| x.to_le_bytes()), None);
        let uv = f.b.accessor(json!({ "bufferView": uv_view, "componentType": FLOAT, "count": 4, "type": "VEC2" }));
        let idx = f.indices(5123, &[0, 1, 2, 0, 2, 3]);
        let joints_view = f.b.view([0u8; 16], None);
        let joints =
            f.b.accessor(json!({ "bufferView": joints_view, "componentType": 5121, "count": 4, "type": "VEC4" }));
        let weights_view = f.b.view([[1.0f32, 0.0, 0.0, 0.0]; 4].iter().flatten().flat_map(|x| x.to_le_bytes()), None);
        let weights =
            f.b.accessor(json!({ "bufferView": weights_view, "componentType": FLOAT, "count": 4, "type": "VEC4" }));
        let times = f.b.scalars(&[0.0, 1.0], true);
        let rot_view = f.b.view([0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0].iter().flat_map(|x| x.to_le_bytes()), None);
        let rots = f.b.accessor(json!({ "bufferView": rot_view, "componentType": FLOAT, "count": 2, "type": "VEC4" }));
        f.doc = json!({
            "asset": { "version": "2.0", "generator": "test" },
            "extensionsUsed": ["KHR_materials_unlit", "VENDOR_thing"],
            "extensionsRequired": ["KHR_materials_unlit"],
            "scene": 0,
            "scenes": [{ "nodes": [0, 1, 2], "extras": { "s": 1 } }],
            "nodes": [
                { "name": "body", "mesh": 0, "translation": [1, 2, 3], "rotation": [0, 0.6, 0, 0.8], "scale": [2, 2, 2],
                  "extras": { "tag": "n0" }, "extensions": { "VENDOR_thing": { "x": 1 } } },
                { "name": "joint" },
                { "name": "skinned", "mesh": 0, "skin": 0 },
            ],
            "meshes": [{ "name": "quad", "primitives": [{
                "attributes": { "POSITION": p, "NORMAL": n, "TEXCOORD_0": uv, "JOINTS_0": joints, "WEIGHTS_0": weights },
                "indices": idx, "material": 0,
                "extras": { "prim": true } }] }],
            "materials": [{ "name": "skin", "pbrMetallicRoughness": { "baseColorTexture": { "index": 0 } },
                            "extensions": { "KHR_materials_unlit": {} } }],
            "textures": [{ "source": 0 }],
            "images": [{ "uri": "textures/skin.png" }],
            "skins": [{ "joints": [1], "name": "rig" }],
            "animations": [{ "name": "turn", "samplers": [{ "input": times, "output": rots }],
                             "channels": [{ "sampler": 0, "target": { "node": 1, "path": "rotation" } }] }],
            "extras": { "author": "me" },
            "unknownKey": [1, 2, 3],
        });
        f.glb()
    }

    const KEPT: &[&str] = &[
        "asset",
        "extensionsUsed",
        "extensionsRequired",
        "scene",
        "scenes",
        "materials",
        "textures",
        "images",
        "skins",
        "animations",
        "extras",
        "unknownKey",
    ];

    #[test]
    fn write_like_rest_round_trips_and_keeps_everything_else() {
        let input = rich();
        let (mesh, source) = read(&input);
        assert_eq!(mesh.vertices.len(), 8);
        for glb in [true, false] {
            let out = write_like(&source, &mesh, &mesh.vertices, glb).unwrap();
            assert_eq!(out.starts_with(GLB_MAGIC), glb);
            let (again, source2) = read(&out);
            close(&again.vertices, &mesh.vertices, 1e-6);
            assert_eq!(again.faces, mesh.faces);
            close(&source2.rest_normals, &source.rest_normals, 1e-6);
            for key in KEPT {
                assert_eq!(source2.json[key], source.json[key], "{key}");
            }
            let (n0, n1) = (&source.json["nodes"], &source2.json["nodes"]);
            assert_eq!(n0[0], n1[0]);
            assert_eq!(n0[1], n1[1]);
            assert_eq!(n1[2]["mesh"], json!(1), "the second instance has its own mesh copy");
            let prim = &source2.json["meshes"][1]["primitives"][0];
            assert_eq!(prim["material"], json!(0));
            assert_eq!(prim["extras"], json!({ "prim": true }));
            assert_eq!(
                prim["attributes"]["TEXCOORD_0"],
                source.json["meshes"][0]["primitives"][0]["attributes"]["TEXCOORD_0"]
            );
            assert_eq!(source2.json["buffers"].as_array().unwrap().len(), 1);
            // And back the other way: GLB → .gltf → GLB.
            let (m3, _) = read(&write_like(&source2, &again, &again.vertices, !glb).unwrap());
            close(&m3.vertices, &mesh.vertices, 1e-6);
        }
    }

    #[test]
    fn write_like_moves_each_instance_and_rotates_normals() {
        let (mesh, source) = read(&rich());
        // Rotate the whole (world-space) mesh 90° about x: normals (0, 0, 1)·R = (0, -1, 0) in world.
        let rot = |v: &Point3| [v[0], -v[2], v[1]];
        let mut moved: Vec<Point3> = mesh.vertices.iter().map(rot).collect();
        moved[7][0] += 0.5; // the skinned instance on its own
        let (again, source2) = read(&write_like(&source, &mesh, &moved, true).unwrap());
        close(&again.vertices, &moved, 1e-5);
        for (n, r) in source2.rest_normals.iter().zip(&source.rest_normals).take(4) {
            close(&[*n], &[rot(r)], 1e-5);
        }
        assert_eq!(source2.json["meshes"].as_array().unwrap().len(), 2);
    }

    #[test]
    fn plain_and_morph_animation_parse_back() {
        let mesh = Mesh { vertices: QUAD.to_vec(), faces: vec![[0, 1, 2], [0, 2, 3]] };
        for glb in [true, false] {
            let (again, source) = read(&write_plain(&mesh, glb));
            assert_eq!(again, mesh);
            assert_eq!(source.rest_normals, vec![[0.0, 0.0, 1.0]; 4]);
        }
        let empty = Mesh { vertices: Vec::new(), faces: Vec::new() };
        assert!(err(&write_plain(&empty, true)).contains("no triangle primitives"));
        assert!(err(&write_morph_animation(&empty, &[], 24.0)).contains("no triangle primitives"));
        assert_eq!(read(&write_morph_animation(&mesh, &[], 24.0)).0, mesh);
        let frames: Vec<Vec<Point3>> =
            (1..=3).map(|i| QUAD.iter().map(|p| [p[0], p[1], i as f32 * p[0]]).collect()).collect();
        let bytes = write_morph_animation(&mesh, &frames, 24.0);
        let (again, source) = read(&bytes);
        assert_eq!(again, mesh);
        let j = &source.json;
        assert_eq!(j["meshes"][0]["primitives"][0]["targets"].as_array().unwrap().len(), 3);
        assert_eq!(j["meshes"][0]["weights"], json!([0.0, 0.0, 0.0]));
        assert_eq!(j["meshes"][0]["extras"]["targetNames"], json!(["frame_0000", "frame_0001", "frame_0002"]));
        let anim = &j["animations"][0];
        assert_eq!(anim["samplers"][0]["interpolation"], "STEP");
        assert_eq!(anim["channels"][0]["target"], json!({ "node": 0, "path": "weights" }));
        let root: gj::Root = serde_json::from_value(j.clone()).unwrap();
        let d = Doc { root: &root, value: j, buffers: &source.buffers, json_len: 0 };
        let at = |k: &str| anim["samplers"][0][k].as_u64().unwrap() as usize;
        let times = d.read(at("input"), &[Type::Scalar], "").unwrap().values;
        assert_eq!(times, vec![0.0, (1.0f32 / 24.0) as f64, (2.0f32 / 24.0) as f64]);
        let weights = d.read(at("output"), &[Type::Scalar], "").unwrap().values;
        assert_eq!(weights, vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        let target = j["meshes"][0]["primitives"][0]["targets"][2]["POSITION"].as_u64().unwrap() as usize;
        let d2 = d.read(target, &[Type::Vec3], "").unwrap().values;
        assert_eq!(d2, vec![0.0, 0.0, 0.0, 0.0, 0.0, 3.0, 0.0, 0.0, 3.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn external_buffers_resolve_against_base() {
        let mut f = Fixture::new(Value::Null);
        let p = f.vec3(&TRI);
        f.doc = one_mesh(json!([{ "attributes": { "POSITION": p } }]));
        let gltf = f.gltf();
        let mut doc: Value = serde_json::from_slice(&gltf).unwrap();
        let bin = decode_data_uri(doc["buffers"][0]["uri"].as_str().unwrap()).unwrap();
        let dir = std::env::temp_dir().join(format!("nsdp-gltf-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("my data.bin"), &bin).unwrap();
        doc["buffers"][0]["uri"] = json!("my%20data.bin");
        let text = serde_json::to_vec(&doc).unwrap();
        let (mesh, _) = parse(&text, Some(&dir)).unwrap();
        assert_eq!(mesh.vertices, TRI.to_vec());
        assert!(err(&text).contains("no folder"));
        doc["buffers"][0]["uri"] = json!("https://example.com/a.bin");
        assert!(parse(&serde_json::to_vec(&doc).unwrap(), Some(&dir))
            .unwrap_err()
            .contains("not a relative file path"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn base64_round_trips() {
        for n in 0..10 {
            let bytes: Vec<u8> = (0..n).map(|i| (i * 37 + 11) as u8).collect();
            assert_eq!(base64_decode(&base64_encode(&bytes)).unwrap(), bytes);
        }
        assert_eq!(base64_encode(b"glTF"), "Z2xURg==");
    }

    fn simple() -> Fixture {
        let mut f = Fixture::new(Value::Null);
        let p = f.vec3(&TRI);
        f.doc = one_mesh(json!([{ "attributes": { "POSITION": p } }]));
        f
    }

    #[test]
    fn container_errors() {
        let glb = simple().glb();
        assert!(err(b"PLY\n").contains("magic"));
        let mut v = glb.clone();
        v[4] = 1;
        assert!(err(&v).contains("GLB version 1"));
        let mut v = glb.clone();
        v[8..12].copy_from_slice(&(glb.len() as u32 + 4).to_le_bytes());
        assert!(err(&v).contains("GLB header says"));
        let mut v = glb.clone();
        v[12..16].copy_from_slice(&(glb.len() as u32).to_le_bytes());
        assert!(err(&v).contains("chunk at byte 12"));
        assert!(err(&glb[..10]).contains("truncated"));
        assert!(err(b"{ \"asset\": ").contains("malformed glTF JSON"));
        assert!(err(b"{ \"asset\": { \"version\": \"1.0\" } }").contains("glTF version 1.0"));
        assert!(err(b"{}").contains("asset"));
    }

    /// `simple()`'s JSON edited by `edit`, as a GLB.
    fn edited(edit: impl FnOnce(&mut Value)) -> Vec<u8> {
        let glb = simple().glb();
        let (json, bin) = split_container(&glb).unwrap();
        let mut doc: Value = serde_json::from_slice(json).unwrap();
        edit(&mut doc);
        glb_bytes(&serde_json::to_vec(&doc).unwrap(), bin.unwrap()).unwrap()
    }

    #[test]
    fn document_errors_name_the_problem() {
        let cases: Vec<(Vec<u8>, &str)> = vec![
            (edited(|d| d["scene"] = json!(3)), "invalid glTF: scene"),
            (edited(|d| d.as_object_mut().unwrap().retain(|k, _| k != "scenes" && k != "scene")), "no scene"),
            (edited(|d| d["extensionsRequired"] = json!(["KHR_draco_mesh_compression"])), "KHR_draco_mesh_compression"),
            (edited(|d| d["extensionsUsed"] = json!(["EXT_meshopt_compression"])), "EXT_meshopt_compression"),
            (edited(|d| d["meshes"][0]["primitives"][0]["mode"] = json!(0)), "no triangle primitives"),
            (edited(|d| d["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = json!(7)), "POSITION accessor 7"),
            (edited(|d| d["accessors"][0]["count"] = json!(4)), "runs past bufferView"),
            (edited(|d| d["accessors"][0]["byteOffset"] = json!(4)), "runs past bufferView"),
            (edited(|d| d["bufferViews"][0]["byteLength"] = json!(400)), "runs past buffer 0"),
            (edited(|d| d["buffers"] = json!([{ "byteLength": 400 }])), "byteLength says 400"),
            (edited(|d| d["accessors"][0]["type"] = json!("VEC2")), "expected VEC3"),
            (edited(|d| d["nodes"][0]["children"] = json!([0])), "reached twice"),
            (edited(|d| d["nodes"][0]["rotation"] = json!([0, 0, 0, 0])), "rotation"),
            (edited(|d| d["buffers"] = json!([{ "byteLength": 36, "uri": "data:,abc" }])), "not base64"),
        ];
        for (bytes, want) in cases {
            let e = err(&bytes);
            assert!(e.contains(want), "{e:?} should say {want:?}");
        }
    }

    #[test]
    fn index_and_value_errors_name_mesh_and_primitive() {
        let mut f = Fixture::new(Value::Null);
        let p = f.vec3(&TRI);
        let i = f.indices(5125, &[0, 1, 3]);
        f.doc = one_mesh(json!([{ "attributes": { "POSITION": p }, "indices": i }]));
        f.doc["meshes"][0]["name"] = json!("fox");
        let e = err(&f.glb());
        assert!(e.contains("mesh 0 (\"fox\") primitive 0: index 3 out of range"), "{e}");

        let mut f = Fixture::new(Value::Null);
        let view =
            f.b.view([0.0f32, 0.0, 0.0, f32::NAN, 0.0, 0.0, 1.0, 1.0, 0.0].iter().flat_map(|x| x.to_le_bytes()), None);
        let p = f.b.accessor(json!({ "bufferView": view, "componentType": FLOAT, "count": 3, "type": "VEC3" }));
        f.doc = one_mesh(json!([{ "attributes": { "POSITION": p } }]));
        assert!(err(&f.glb()).contains("POSITION element 1 is not finite"));
    }

    #[test]
    fn mutated_and_truncated_files_never_panic() {
        for input in [rich(), simple().gltf()] {
            for cut in (0..input.len()).step_by(7) {
                let _ = parse(&input[..cut], None);
            }
            let mut state = 0x9E37_79B9_7F4A_7C15u64;
            for _ in 0..3000 {
                let mut v = input.clone();
                for _ in 0..3 {
                    state ^= state << 13;
                    state ^= state >> 7;
                    state ^= state << 17;
                    let at = (state % v.len() as u64) as usize;
                    v[at] = (state >> 32) as u8;
                }
                if let Ok((mesh, source)) = parse(&v, None) {
                    let _ = write_like(&source, &mesh, &mesh.vertices, true);
                }
            }
        }
    }

    #[test]
    fn draco_fallback_is_read_and_its_extension_dropped_on_write() {
        let with_fallback = edited(|d| {
            d["extensionsUsed"] = json!([DRACO]);
            d["meshes"][0]["primitives"][0]["extensions"] =
                json!({ DRACO: { "bufferView": 0, "attributes": { "POSITION": 0 } } });
        });
        let (mesh, source) = read(&with_fallback);
        assert_eq!(mesh.vertices, TRI.to_vec());
        let (_, again) = read(&write_like(&source, &mesh, &mesh.vertices, true).unwrap());
        assert_eq!(again.json["meshes"][0]["primitives"][0].get("extensions"), None);
        assert_eq!(again.json["extensionsUsed"], json!([]));
        let compressed_only = edited(|d| {
            d["extensionsUsed"] = json!([DRACO]);
            d["meshes"][0]["primitives"][0]["extensions"] =
                json!({ DRACO: { "bufferView": 0, "attributes": { "POSITION": 0 } } });
            d["accessors"][0].as_object_mut().unwrap().remove("bufferView");
        });
        assert!(err(&compressed_only).contains("compressed with KHR_draco_mesh_compression"));
    }

    /// Numbers of the rich fixture's JSON replaced by hostile ones (indices, offsets, counts, strides out of
    /// range): errors, never a panic.
    #[test]
    fn hostile_numbers_never_panic() {
        let glb = rich();
        let (json, bin) = split_container(&glb).unwrap();
        let doc: Value = serde_json::from_slice(json).unwrap();
        /// JSON pointers of every number in `v`.
        fn numbers(v: &Value, at: String, out: &mut Vec<String>) {
            match v {
                Value::Number(_) => out.push(at),
                Value::Array(a) => a.iter().enumerate().for_each(|(i, x)| numbers(x, format!("{at}/{i}"), out)),
                Value::Object(o) => o.iter().for_each(|(k, x)| numbers(x, format!("{at}/{k}"), out)),
                _ => {}
            }
        }
        let mut slots = Vec::new();
        numbers(&doc, String::new(), &mut slots);
        let hostile =
            [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 7.0, 13.0, 255.0, 65535.0, 4294967295.0, 1e19, -1.0, 0.5, 5126.0, 5121.0];
        let iterations = std::env::var("NSDP_GLTF_FUZZ").ok().and_then(|n| n.parse().ok()).unwrap_or(3000);
        let mut state = 0x2545_F491_4F6C_DD1Du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let mut parsed = 0;
        for _ in 0..iterations {
            let mut d = doc.clone();
            for _ in 0..1 + next() % 3 {
                let slot = &slots[(next() % slots.len() as u64) as usize];
                let x: f64 = hostile[(next() % hostile.len() as u64) as usize];
                let x = match x {
                    x if x.fract() == 0.0 && x >= 0.0 => json!(x as u64),
                    x if x.fract() == 0.0 => json!(x as i64),
                    x => json!(x),
                };
                *d.pointer_mut(slot).unwrap() = x;
            }
            let bytes = glb_bytes(&serde_json::to_vec(&d).unwrap(), bin.unwrap()).unwrap();
            if let Ok((mesh, source)) = parse(&bytes, None) {
                parsed += 1;
                let moved: Vec<Point3> = mesh.vertices.iter().map(|v| [v[0] + 1.0, v[1], v[2]]).collect();
                let _ = write_like(&source, &mesh, &moved, true).map(|out| parse(&out, None).map(|_| ()));
            }
        }
        eprintln!("{parsed} of {iterations} hostile files parsed");
        assert!(parsed > iterations / 10 && parsed < iterations, "{parsed} of {iterations} parsed");
    }

    /// Writes sample outputs for checks outside Rust (`tools/gltf_check.mjs`: the Khronos glTF-Validator and
    /// three.js's GLTFLoader): `NSDP_GLTF_SAMPLES=DIR cargo test -p nsdp-geom -- --ignored write_gltf_samples`.
    #[test]
    #[ignore]
    fn write_gltf_samples() {
        let dir = std::path::PathBuf::from(std::env::var("NSDP_GLTF_SAMPLES").expect("NSDP_GLTF_SAMPLES=DIR"));
        std::fs::create_dir_all(&dir).unwrap();
        let (mesh, source) = read(&rich());
        let moved: Vec<Point3> = mesh.vertices.iter().map(|v| [v[0], -v[2], v[1] + 0.25 * v[0]]).collect();
        std::fs::write(dir.join("rich_in.glb"), rich()).unwrap();
        // The 1×1 PNG the rich fixture's relative image URI names.
        let png = "iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mNkYPhfDwAChwGA60e6kgAAAABJRU5ErkJggg==";
        std::fs::create_dir_all(dir.join("textures")).unwrap();
        std::fs::write(dir.join("textures/skin.png"), base64_decode(png).unwrap()).unwrap();
        std::fs::write(dir.join("rich_moved.glb"), write_like(&source, &mesh, &moved, true).unwrap()).unwrap();
        std::fs::write(dir.join("rich_moved.gltf"), write_like(&source, &mesh, &moved, false).unwrap()).unwrap();
        let quad = Mesh { vertices: QUAD.to_vec(), faces: vec![[0, 1, 2], [0, 2, 3]] };
        std::fs::write(dir.join("plain.glb"), write_plain(&quad, true)).unwrap();
        std::fs::write(dir.join("plain.gltf"), write_plain(&quad, false)).unwrap();
        let frames: Vec<Vec<Point3>> =
            (1..=4).map(|i| QUAD.iter().map(|p| [p[0], p[1], i as f32 * 0.1 * p[0]]).collect()).collect();
        std::fs::write(dir.join("morph.glb"), write_morph_animation(&quad, &frames, 12.0)).unwrap();
    }

    /// Reads every `.glb`/`.gltf` in `NSDP_GLTF_FOREIGN` (e.g. from `tools/gltf_three_export.mjs`), checks the
    /// rest round trip and writes a sheared copy of each to `NSDP_GLTF_FOREIGN/out/` for tools/gltf_check.mjs.
    #[test]
    #[ignore]
    fn parses_foreign_files() {
        let dir = std::path::PathBuf::from(std::env::var("NSDP_GLTF_FOREIGN").expect("NSDP_GLTF_FOREIGN=DIR"));
        std::fs::create_dir_all(dir.join("out")).unwrap();
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let Some(ext) = path.extension().and_then(|e| e.to_str()).filter(|e| *e == "glb" || *e == "gltf") else {
                continue;
            };
            let (mesh, source) = parse(&std::fs::read(&path).unwrap(), Some(&dir)).unwrap();
            println!("{}: {} vertices, {} faces", path.display(), mesh.vertices.len(), mesh.faces.len());
            let (again, _) = read(&write_like(&source, &mesh, &mesh.vertices, ext == "glb").unwrap());
            close(&again.vertices, &mesh.vertices, 1e-5);
            let sheared: Vec<Point3> = mesh.vertices.iter().map(|v| [v[0] + 0.5 * v[1], v[1], v[2]]).collect();
            let bounds = |k: usize| {
                let xs = sheared.iter().map(|v| v[k]);
                (xs.clone().fold(f32::INFINITY, f32::min), xs.fold(f32::NEG_INFINITY, f32::max))
            };
            println!("  sheared world bounds: x {:?} y {:?} z {:?}", bounds(0), bounds(1), bounds(2));
            let bytes = write_like(&source, &mesh, &sheared, ext == "glb").unwrap();
            close(&read(&bytes).0.vertices, &sheared, 1e-5);
            std::fs::write(dir.join("out").join(path.file_name().unwrap()), bytes).unwrap();
        }
    }
}
