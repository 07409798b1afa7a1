//! Reading a glTF: the document checked (version, required extensions, the `gltf` crate's validation), then
//! every triangle primitive of the default scene, node transforms applied (see the module documentation).

use std::fmt;
use std::path::Path;

use ::gltf::json as gj;
use gj::accessor::{ComponentType, Type};
use gj::mesh::{Mode, Semantic};
use gj::validation::{Checked, Validate};
use serde_json::Value;

use super::container::*;
use crate::{Mesh, Point3};

pub(super) const ARRAY_BUFFER: u32 = 34962;
pub(super) const ELEMENT_ARRAY_BUFFER: u32 = 34963;
pub(super) const FLOAT: u32 = 5126;
pub(super) const UNSIGNED_INT: u32 = 5125;

/// Extensions that may be required without changing what the geometry is: shading, textures, lights, and
/// KHR_mesh_quantization (read here). Any other required extension is an error.
pub(super) const HARMLESS_REQUIRED: &[&str] = &[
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
pub(super) const UNREADABLE_USED: &[&str] = &["EXT_meshopt_compression", "KHR_meshopt_compression"];
pub(super) const DRACO: &str = "KHR_draco_mesh_compression";

/// Everything a glTF held besides the triangle positions, for writing it back.
#[derive(Clone)]
pub(crate) struct GltfSource {
    /// The whole JSON document as read (every extension, extra and unknown key).
    pub(super) json: Value,
    /// Every buffer's bytes (`byteLength` of them), in buffer order.
    pub(super) buffers: Vec<Vec<u8>>,
    /// The primitive instances that make up the mesh, in vertex order.
    pub(super) instances: Vec<Instance>,
    /// World-space rest normal of every vertex (`[0, 0, 0]` where the primitive had none).
    pub(super) rest_normals: Vec<Point3>,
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
pub(super) struct Instance {
    pub(super) node: usize,
    pub(super) mesh: usize,
    pub(super) primitive: usize,
    pub(super) first: usize,
    pub(super) count: usize,
    /// Local (mesh) space to world space; the identity for a skinned node.
    pub(super) world: Affine,
    /// World to local.
    pub(super) inverse: Affine,
    pub(super) has_normal: bool,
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

pub(super) fn check_version(root: &gj::Root) -> Result<(), String> {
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

pub(super) fn check_extensions(root: &gj::Root) -> Result<(), String> {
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
pub(super) fn validate(root: &gj::Root) -> Result<(), String> {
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

pub(super) struct Doc<'a> {
    pub(super) root: &'a gj::Root,
    pub(super) value: &'a Value,
    pub(super) buffers: &'a [Vec<u8>],
    pub(super) json_len: usize,
}

/// Vertex data of one accessor, its components in order (integers as stored, or normalized).
pub(super) struct Elements {
    pub(super) values: Vec<f64>,
}

impl Doc<'_> {
    pub(super) fn read_scene(&self) -> Result<(Mesh, Vec<Instance>, Vec<Point3>), String> {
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
    pub(super) fn read_primitive(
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
    pub(super) fn label(&self, m: usize, p: usize) -> String {
        match self.value["meshes"][m]["name"].as_str() {
            Some(name) => format!("mesh {m} ({name:?}) primitive {p}"),
            None => format!("mesh {m} primitive {p}"),
        }
    }

    /// A VEC3 attribute: float, or (KHR_mesh_quantization) 8- or 16-bit integers, dequantized; accepted even
    /// where the file does not declare the extension.
    pub(super) fn read_vec3(&self, a: usize) -> Result<Elements, String> {
        let e = self.read(a, &[Type::Vec3], "VEC3")?;
        let accessor = &self.root.accessors[a];
        if let Checked::Valid(gj::accessor::GenericComponentType(ComponentType::U32)) = accessor.component_type {
            return Err(format!("accessor {a} has componentType UNSIGNED_INT, not FLOAT (nor KHR_mesh_quantization)"));
        }
        Ok(e)
    }

    /// The elements of accessor `a` (sparse substitution applied), checked against `types`.
    pub(super) fn read(&self, a: usize, types: &[Type], what: &str) -> Result<Elements, String> {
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
    pub(super) fn view(&self, v: usize) -> Result<(&[u8], Option<usize>), String> {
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
    pub(super) fn local_transform(&self, n: usize) -> Result<Affine, String> {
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
pub(super) fn component(bytes: &[u8], ct: ComponentType, normalized: bool) -> f64 {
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

pub(super) fn unit64(n: [f64; 3]) -> Point3 {
    let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    if l > 0.0 && l.is_finite() {
        n.map(|x| (x / l) as f32)
    } else {
        [0.0; 3]
    }
}

/// An affine map: rows of the 3×4 matrix `[L | t]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Affine {
    pub(super) m: [[f64; 4]; 3],
}

impl Affine {
    const IDENTITY: Affine = Affine { m: [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]] };

    pub(super) fn mul(&self, o: &Affine) -> Affine {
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

    pub(super) fn point(&self, p: [f64; 3]) -> [f64; 3] {
        let m = &self.m;
        std::array::from_fn(|r| m[r][0] * p[0] + m[r][1] * p[1] + m[r][2] * p[2] + m[r][3])
    }

    /// `Lᵀ n`: a world normal to local with `self` the local-to-world map, or a local normal to world with
    /// `self` the inverse.
    pub(super) fn transpose_apply(&self, n: [f64; 3]) -> [f64; 3] {
        let m = &self.m;
        std::array::from_fn(|c| m[0][c] * n[0] + m[1][c] * n[1] + m[2][c] * n[2])
    }

    /// The inverse, `None` when the linear part is singular (or not finite).
    pub(super) fn inverse(&self) -> Option<Affine> {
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
