//! Handle files (SPEC 5): which vertices are dragged where, and their transfer to the encoder's point cloud.
//!
//! A file is parsed and validated on its own ([`HandleFile::parse`]); everything that needs the mesh (index
//! range, regions, spheres, conflicting motions) is checked by [`HandleFile::resolve`]. Every error names the
//! entry (`handles[3]`) and the key that is wrong.

use std::fmt;
use std::path::{Path, PathBuf};

use nsdp_geom::{farthest_point_order, interpolate, Mesh, Point3, Similarity, SurfaceSample, Welding};
use serde_json::{Map, Value};

/// Partial range of the release's region definitions, in model units (SPEC 5).
pub const REGION_RANGE: f32 = 0.1;

/// What is wrong with a handle file, in one line.
#[derive(Debug)]
pub enum HandleError {
    /// The file could not be read.
    Io { path: PathBuf, source: std::io::Error },
    /// The file is not valid JSON or breaks a rule of SPEC 5.
    Invalid { path: Option<PathBuf>, message: String },
}

impl fmt::Display for HandleError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            HandleError::Io { path, source } => write!(f, "{}: {}", path.display(), source),
            HandleError::Invalid { path: Some(path), message } => write!(f, "{}: {}", path.display(), message),
            HandleError::Invalid { path: None, message } => write!(f, "handle file: {message}"),
        }
    }
}

impl std::error::Error for HandleError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            HandleError::Io { source, .. } => Some(source),
            HandleError::Invalid { .. } => None,
        }
    }
}

/// The space the file's `sphere`, `offset` and `target` numbers are given in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Space {
    /// Input units of the mesh (the default); mapped with the mesh's model-space transform.
    Mesh,
    /// Model space (SPEC 4); used as they are.
    Model,
}

/// A named region of the release, evaluated on the normalised source's bounding box.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Region {
    /// y < y_min + r (the animal faces −y).
    Head,
    /// y > y_max − r.
    Tail,
    /// z < z_min + r.
    Feet,
    /// Feet with x > 0 (left) or x < 0 (right), and y < 0 (front) or y > 0 (back).
    Foot { left: bool, front: bool },
}

const REGION_NAMES: [(&str, Region); 7] = [
    ("head", Region::Head),
    ("tail", Region::Tail),
    ("feet", Region::Feet),
    ("front-left-foot", Region::Foot { left: true, front: true }),
    ("front-right-foot", Region::Foot { left: false, front: true }),
    ("back-left-foot", Region::Foot { left: true, front: false }),
    ("back-right-foot", Region::Foot { left: false, front: false }),
];

/// The names of the region presets, in SPEC 5 order.
pub fn region_names() -> impl Iterator<Item = &'static str> {
    REGION_NAMES.iter().map(|(name, _)| *name)
}

impl Region {
    fn contains(self, p: Point3, min: Point3, max: Point3) -> bool {
        let r = REGION_RANGE;
        match self {
            Region::Head => p[1] < min[1] + r,
            Region::Tail => p[1] > max[1] - r,
            Region::Feet => p[2] < min[2] + r,
            Region::Foot { left, front } => {
                let side = if left { p[0] > 0.0 } else { p[0] < 0.0 };
                let end = if front { p[1] < 0.0 } else { p[1] > 0.0 };
                Region::Feet.contains(p, min, max) && side && end
            }
        }
    }

    fn name(self) -> &'static str {
        REGION_NAMES.iter().find(|(_, r)| *r == self).map(|(n, _)| *n).unwrap_or("?")
    }
}

/// How an entry chooses its vertices.
#[derive(Clone, Debug, PartialEq)]
enum Selection {
    /// Indices as given (u64 so that huge values are reported as out of range, not wrapped).
    Vertices(Vec<u64>),
    Region(Region),
    Sphere {
        center: Point3,
        radius: f32,
    },
}

/// What happens to the selected vertices.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Motion {
    /// Held where they are.
    Pinned,
    Offset(Point3),
    /// Single vertex only.
    Target(Point3),
}

#[derive(Clone, Debug, PartialEq)]
struct Entry {
    selection: Selection,
    motion: Motion,
}

/// A parsed, validated handle file (SPEC 5).
#[derive(Clone, Debug, PartialEq)]
pub struct HandleFile {
    space: Space,
    entries: Vec<Entry>,
    /// Where it was read from, so that `resolve` errors name the file too.
    path: Option<PathBuf>,
}

/// Per mesh vertex, its target in MODEL space; `None` = free (no entry selects it).
#[derive(Clone, Debug, PartialEq)]
pub struct VertexHandles {
    pub targets: Vec<Option<Point3>>,
}

impl VertexHandles {
    /// Number of handle vertices (pinned ones included).
    pub fn count(&self) -> usize {
        self.targets.iter().filter(|t| t.is_some()).count()
    }

    /// How far `vertices` (model space, one per mesh vertex) are from the handle targets.
    pub fn miss(&self, vertices: &[Point3]) -> HandleMiss {
        let (mut sum, mut max, mut count) = (0.0f64, 0.0f32, 0usize);
        for (t, v) in self.targets.iter().zip(vertices) {
            if let Some(t) = t {
                let d2 = nsdp_geom::squared_distance(*t, *v);
                sum += d2 as f64;
                max = max.max(d2);
                count += 1;
            }
        }
        let rms = if count == 0 { 0.0 } else { (sum / count as f64).sqrt() as f32 };
        HandleMiss { count, rms, max: max.sqrt() }
    }
}

/// Distances of a deformation's handle vertices to their targets, in model units ([`VertexHandles::miss`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandleMiss {
    /// Handle vertices (pinned ones included).
    pub count: usize,
    /// Root mean square over the handle vertices.
    pub rms: f32,
    /// The largest.
    pub max: f32,
}

/// The encoder input of the forward network besides the canonicalised points: per point a 0/1 handle mask
/// and the handle target (zero where the point is no handle), SPEC 1 step 2.
#[derive(Clone, Debug, PartialEq)]
pub struct EncoderCloud {
    pub points: Vec<Point3>,
    pub mask: Vec<f32>,
    pub targets: Vec<Point3>,
    /// The mesh vertices appended after the surface samples, in cloud order (empty for a vertex cloud).
    pub appended: Vec<u32>,
}

impl HandleFile {
    /// Parse and validate handle-file JSON (no mesh needed for these checks).
    pub fn parse(json: &str) -> Result<Self, HandleError> {
        parse_file(json).map_err(|message| HandleError::Invalid { path: None, message })
    }

    /// Read and parse a handle file; errors name the file.
    pub fn read(path: &Path) -> Result<Self, HandleError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| HandleError::Io { path: path.to_path_buf(), source })?;
        let mut file =
            parse_file(&text).map_err(|message| HandleError::Invalid { path: Some(path.to_path_buf()), message })?;
        file.path = Some(path.to_path_buf());
        Ok(file)
    }

    /// Number of entries in the `handles` list.
    pub fn entry_count(&self) -> usize {
        self.entries.len()
    }

    /// The file's `space`.
    pub fn space(&self) -> Space {
        self.space
    }

    /// Resolve the entries on a mesh. `mesh`: the source mesh in its own units; `to_model`: its model-space
    /// transform. Regions are evaluated on the normalised source; `"mesh"`-space spheres, offsets and targets
    /// are mapped with `to_model` (points with `apply`, offsets with `apply_vector`, radii × scale).
    pub fn resolve(&self, mesh: &Mesh, to_model: &Similarity) -> Result<VertexHandles, HandleError> {
        self.resolve_inner(mesh, to_model).map_err(|message| HandleError::Invalid { path: self.path.clone(), message })
    }

    fn resolve_inner(&self, mesh: &Mesh, to_model: &Similarity) -> Result<VertexHandles, String> {
        let model: Vec<Point3> = mesh.vertices.iter().map(|&v| to_model.apply(v)).collect();
        let (min, max) = bounding_box(&model);
        let to_point = |p: Point3| if self.space == Space::Mesh { to_model.apply(p) } else { p };
        let to_vector = |v: Point3| if self.space == Space::Mesh { to_model.apply_vector(v) } else { v };

        let lists = self.entries.iter().any(|e| matches!(e.selection, Selection::Vertices(_)));
        let welding = lists.then(|| Welding::new(&mesh.vertices)).filter(|w| !w.is_trivial());
        let mut targets: Vec<Option<Point3>> = vec![None; model.len()];
        let mut owner: Vec<usize> = vec![usize::MAX; model.len()];
        for (e, entry) in self.entries.iter().enumerate() {
            let selected: Vec<usize> = match &entry.selection {
                Selection::Vertices(list) => {
                    if let Some((j, &bad)) = list.iter().enumerate().find(|(_, &i)| i >= model.len() as u64) {
                        return Err(format!(
                            "handles[{e}].vertices[{j}]: vertex index {bad} is out of range (the mesh has {} vertices)",
                            model.len()
                        ));
                    }
                    // A seam vertex's copies are one surface point: selecting one selects them all.
                    let mut s: Vec<usize> = match &welding {
                        Some(w) => list.iter().flat_map(|&i| w.copies(i as usize)).map(|&v| v as usize).collect(),
                        None => list.iter().map(|&i| i as usize).collect(),
                    };
                    if welding.is_some() {
                        s.sort_unstable();
                        s.dedup();
                    }
                    s
                }
                Selection::Region(region) => {
                    let s: Vec<usize> = (0..model.len()).filter(|&i| region.contains(model[i], min, max)).collect();
                    if s.is_empty() {
                        return Err(format!(
                            "handles[{e}].region: \"{}\" selects no vertex of this mesh",
                            region.name()
                        ));
                    }
                    s
                }
                Selection::Sphere { center, radius } => {
                    let c = to_point(*center);
                    let r = if self.space == Space::Mesh { radius * to_model.scale() } else { *radius };
                    let s: Vec<usize> =
                        (0..model.len()).filter(|&i| nsdp_geom::squared_distance(model[i], c) <= r * r).collect();
                    if s.is_empty() {
                        return Err(format!("handles[{e}].sphere: selects no vertex of this mesh"));
                    }
                    s
                }
            };
            if let Motion::Target(_) = entry.motion {
                let positions = match &welding {
                    Some(w) => selected.iter().filter(|&&v| w.copies(v)[0] as usize == v).count(),
                    None => selected.len(),
                };
                if positions > 1 {
                    return Err(format!(
                        "handles[{e}].target: a target moves a single vertex, but this entry selects {} (use \"offset\")",
                        selected.len()
                    ));
                }
            }
            for i in selected {
                let t = match entry.motion {
                    Motion::Pinned => model[i],
                    Motion::Offset(o) => {
                        let o = to_vector(o);
                        [model[i][0] + o[0], model[i][1] + o[1], model[i][2] + o[2]]
                    }
                    Motion::Target(t) => to_point(t),
                };
                if !t.iter().all(|c| c.is_finite()) {
                    return Err(format!("handles[{e}]: the target of vertex {i} is not finite in model space"));
                }
                match targets[i] {
                    Some(prev) if prev != t && owner[i] != e => {
                        return Err(format!(
                            "vertex {i} is selected by handles[{}] and handles[{e}] with different motions",
                            owner[i]
                        ));
                    }
                    Some(_) => {}
                    None => {
                        targets[i] = Some(t);
                        owner[i] = e;
                    }
                }
            }
        }
        Ok(VertexHandles { targets })
    }
}

/// SPEC 5 transfer to a surface-sampled cloud: a sample is a handle iff all three vertices of its face are,
/// its target the barycentric combination of theirs; then handle vertices themselves are appended with their
/// targets ([`appended_handle_vertices`]: at most `cap`), so a handle smaller than a triangle still conditions
/// the network.
pub fn transfer_to_samples(
    model_vertices: &[Point3],
    faces: &[[u32; 3]],
    samples: &[SurfaceSample],
    handles: &VertexHandles,
    cap: usize,
) -> EncoderCloud {
    let appended = appended_handle_vertices(model_vertices, handles, cap);
    let mut points = interpolate(model_vertices, faces, samples);
    let mut mask = Vec::with_capacity(points.len() + appended.len());
    let mut targets = Vec::with_capacity(points.len() + appended.len());
    for s in samples {
        let f = faces[s.face as usize];
        match (handles.targets[f[0] as usize], handles.targets[f[1] as usize], handles.targets[f[2] as usize]) {
            (Some(a), Some(b), Some(c)) => {
                let w = s.bary;
                mask.push(1.0);
                targets.push([0, 1, 2].map(|k| (w[0] * a[k] + w[1] * b[k]) + w[2] * c[k]));
            }
            _ => {
                mask.push(0.0);
                targets.push([0.0; 3]);
            }
        }
    }
    for &i in &appended {
        points.push(model_vertices[i as usize]);
        mask.push(1.0);
        targets.push(handles.targets[i as usize].expect("appended vertices are handle vertices"));
    }
    EncoderCloud { points, mask, targets, appended }
}

/// The handle vertices a sampled cloud appends (SPEC 5), in index order: all of them, or when there are more
/// than `cap` (the model's `npoints_per_layer[0]`), the first `cap` of a farthest-point ordering of them by
/// model-space position, starting at the lowest index, so that a dense mesh's cloud stays at most twice the
/// sample count. The refinement still constrains every handle vertex.
pub fn appended_handle_vertices(model_vertices: &[Point3], handles: &VertexHandles, cap: usize) -> Vec<u32> {
    // Copies of a seam vertex are one point of the surface: the first one stands for them.
    let mut seen = std::collections::HashSet::new();
    let all: Vec<u32> = (0..handles.targets.len() as u32)
        .filter(|&i| {
            handles.targets[i as usize].is_some()
                && seen.insert(model_vertices[i as usize].map(|c| (c + 0.0).to_bits()))
        })
        .collect();
    if all.len() <= cap {
        return all;
    }
    let positions: Vec<Point3> = all.iter().map(|&i| model_vertices[i as usize]).collect();
    let mut kept: Vec<u32> = farthest_point_order(&positions, cap).into_iter().map(|j| all[j as usize]).collect();
    kept.sort_unstable();
    kept
}

/// `--points vertices`: the cloud is exactly the mesh vertices (`points`: their indices; all of them, or one
/// per position where seams split vertices), mask and targets those of the handles.
pub fn vertex_cloud(model_vertices: &[Point3], points: Option<&[u32]>, handles: &VertexHandles) -> EncoderCloud {
    let target = |i: usize| handles.targets[i];
    let indices: Box<dyn Iterator<Item = usize>> = match points {
        Some(list) => Box::new(list.iter().map(|&i| i as usize)),
        None => Box::new(0..model_vertices.len()),
    };
    let indices: Vec<usize> = indices.collect();
    EncoderCloud {
        points: indices.iter().map(|&i| model_vertices[i]).collect(),
        mask: indices.iter().map(|&i| if target(i).is_some() { 1.0 } else { 0.0 }).collect(),
        targets: indices.iter().map(|&i| target(i).unwrap_or([0.0; 3])).collect(),
        appended: Vec::new(),
    }
}

fn bounding_box(points: &[Point3]) -> (Point3, Point3) {
    let mut min = [f32::INFINITY; 3];
    let mut max = [f32::NEG_INFINITY; 3];
    for p in points {
        for k in 0..3 {
            min[k] = min[k].min(p[k]);
            max[k] = max[k].max(p[k]);
        }
    }
    (min, max)
}

// ---- parsing: serde_json values checked by hand so every message can name the entry and key ----

fn parse_file(json: &str) -> Result<HandleFile, String> {
    let root: Value = serde_json::from_str(json).map_err(|e| format!("invalid JSON: {e}"))?;
    let obj = root.as_object().ok_or("the top level must be a JSON object with a \"handles\" list")?;
    check_keys(obj, &["space", "handles"], "top level")?;
    parse_handles(parse_space(obj.get("space"))?, obj.get("handles"), "")
}

/// A file's `"space"` (absent: `"mesh"`).
pub(crate) fn parse_space(value: Option<&Value>) -> Result<Space, String> {
    match value {
        None => Ok(Space::Mesh),
        Some(Value::String(s)) if s == "mesh" => Ok(Space::Mesh),
        Some(Value::String(s)) if s == "model" => Ok(Space::Model),
        Some(other) => Err(format!("\"space\" must be \"mesh\" or \"model\", found {other}")),
    }
}

/// A `"handles"` list (`at`: where it sits, for messages, e.g. `keys[2].`) in `space`.
pub(crate) fn parse_handles(space: Space, list: Option<&Value>, at: &str) -> Result<HandleFile, String> {
    let list = match list {
        Some(Value::Array(list)) => list,
        Some(other) => return Err(format!("{at}\"handles\" must be a list, found {}", kind(other))),
        None => return Err(format!("{at}missing key \"handles\"")),
    };
    let entries = list
        .iter()
        .enumerate()
        .map(|(e, v)| parse_entry(e, v).map_err(|m| format!("{at}{m}")))
        .collect::<Result<_, _>>()?;
    Ok(HandleFile { space, entries, path: None })
}

fn parse_entry(e: usize, value: &Value) -> Result<Entry, String> {
    let at = format!("handles[{e}]");
    let obj = value.as_object().ok_or_else(|| format!("{at}: must be an object, found {}", kind(value)))?;
    check_keys(obj, &["vertices", "region", "sphere", "offset", "target"], &at)?;
    let selectors: Vec<&str> = ["vertices", "region", "sphere"].into_iter().filter(|k| obj.contains_key(*k)).collect();
    let selection = match selectors.as_slice() {
        ["vertices"] => Selection::Vertices(parse_indices(&at, &obj["vertices"])?),
        ["region"] => {
            let name = obj["region"].as_str().ok_or_else(|| format!("{at}.region: must be a string"))?;
            let region = REGION_NAMES.iter().find(|(n, _)| *n == name).map(|(_, r)| *r).ok_or_else(|| {
                let names: Vec<&str> = REGION_NAMES.iter().map(|(n, _)| *n).collect();
                format!("{at}.region: unknown region \"{name}\" (one of {})", names.join(", "))
            })?;
            Selection::Region(region)
        }
        ["sphere"] => parse_sphere(&at, &obj["sphere"])?,
        [] => return Err(format!("{at}: selects nothing: give one of \"vertices\", \"region\", \"sphere\"")),
        several => {
            return Err(format!(
                "{at}: give only one of \"vertices\", \"region\", \"sphere\" (found {})",
                several.join(", ")
            ))
        }
    };
    let motion = match (obj.get("offset"), obj.get("target")) {
        (None, None) => Motion::Pinned,
        (Some(o), None) => Motion::Offset(parse_vec3(&format!("{at}.offset"), o)?),
        (None, Some(t)) => Motion::Target(parse_vec3(&format!("{at}.target"), t)?),
        (Some(_), Some(_)) => return Err(format!("{at}: give \"offset\" or \"target\", not both")),
    };
    if let (Selection::Vertices(list), Motion::Target(_)) = (&selection, motion) {
        if list.len() > 1 {
            return Err(format!(
                "{at}.target: a target moves a single vertex, but \"vertices\" lists {} (use \"offset\")",
                list.len()
            ));
        }
    }
    Ok(Entry { selection, motion })
}

fn parse_indices(at: &str, value: &Value) -> Result<Vec<u64>, String> {
    let list = value
        .as_array()
        .ok_or_else(|| format!("{at}.vertices: must be a list of vertex indices, found {}", kind(value)))?;
    if list.is_empty() {
        return Err(format!("{at}.vertices: empty selection"));
    }
    list.iter()
        .enumerate()
        .map(|(j, v)| {
            v.as_u64()
                .ok_or_else(|| format!("{at}.vertices[{j}]: must be a non-negative integer vertex index, found {v}"))
        })
        .collect()
}

fn parse_sphere(at: &str, value: &Value) -> Result<Selection, String> {
    let at = format!("{at}.sphere");
    let obj =
        value.as_object().ok_or_else(|| format!("{at}: must be an object {{\"center\": [x, y, z], \"radius\": r}}"))?;
    check_keys(obj, &["center", "radius"], &at)?;
    let center =
        parse_vec3(&format!("{at}.center"), obj.get("center").ok_or_else(|| format!("{at}: missing key \"center\""))?)?;
    let radius_value = obj.get("radius").ok_or_else(|| format!("{at}: missing key \"radius\""))?;
    let radius = finite_f32(radius_value)
        .filter(|r| *r > 0.0)
        .ok_or_else(|| format!("{at}.radius: must be a finite number > 0, found {radius_value}"))?;
    Ok(Selection::Sphere { center, radius })
}

fn parse_vec3(at: &str, value: &Value) -> Result<Point3, String> {
    let bad = || format!("{at}: must be a list of 3 finite numbers, found {value}");
    let list = value.as_array().filter(|l| l.len() == 3).ok_or_else(bad)?;
    let mut p = [0.0f32; 3];
    for (k, v) in list.iter().enumerate() {
        p[k] = finite_f32(v).ok_or_else(bad)?;
    }
    Ok(p)
}

/// A JSON number that is finite as f32 (a value beyond f32's range counts as non-finite).
fn finite_f32(value: &Value) -> Option<f32> {
    value.as_f64().map(|x| x as f32).filter(|x| x.is_finite())
}

pub(crate) fn check_keys(obj: &Map<String, Value>, allowed: &[&str], at: &str) -> Result<(), String> {
    match obj.keys().find(|k| !allowed.contains(&k.as_str())) {
        Some(k) => Err(format!("{at}: unknown key \"{k}\" (allowed: {})", allowed.join(", "))),
        None => Ok(()),
    }
}

pub(crate) fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "a list",
        Value::Object(_) => "an object",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nsdp_geom::UpAxis;

    #[test]
    fn miss_is_rms_and_max_over_the_handle_vertices_only() {
        let handles = VertexHandles { targets: vec![Some([0.0, 0.0, 0.0]), None, Some([1.0, 0.0, 0.0])] };
        let miss = handles.miss(&[[0.0, 3.0, 0.0], [9.0, 9.0, 9.0], [1.0, 0.0, 4.0]]);
        assert!((miss.rms - 12.5f32.sqrt()).abs() < 1e-6 && miss.max == 4.0 && miss.count == 2, "{miss:?}");
        let none = HandleMiss { count: 0, rms: 0.0, max: 0.0 };
        assert_eq!(VertexHandles { targets: vec![None] }.miss(&[[1.0; 3]]), none);
    }

    /// 5×5×5 grid over [-0.5, 0.5]³ (spacing 0.25), vertex i = (x, y, z) with x slowest; faces are one strip.
    fn grid_mesh() -> Mesh {
        let c = |i: u32| i as f32 * 0.25 - 0.5;
        let mut vertices = Vec::new();
        for i in 0..5 {
            for j in 0..5 {
                for k in 0..5 {
                    vertices.push([c(i), c(j), c(k)]);
                }
            }
        }
        let faces = (0..123u32).map(|i| [i, i + 1, i + 2]).collect();
        Mesh { vertices, faces }
    }

    fn resolve(json: &str, mesh: &Mesh, sim: &Similarity) -> Result<VertexHandles, String> {
        HandleFile::parse(json).and_then(|h| h.resolve(mesh, sim)).map_err(|e| e.to_string())
    }

    fn selected(json: &str) -> Vec<usize> {
        let h = resolve(json, &grid_mesh(), &Similarity::identity()).unwrap();
        (0..h.targets.len()).filter(|&i| h.targets[i].is_some()).collect()
    }

    fn err(json: &str) -> String {
        resolve(json, &grid_mesh(), &Similarity::identity()).unwrap_err()
    }

    fn grid_filter(f: impl Fn(Point3) -> bool) -> Vec<usize> {
        grid_mesh().vertices.iter().enumerate().filter(|(_, &p)| f(p)).map(|(i, _)| i).collect()
    }

    #[test]
    fn spec_example_parses() {
        let json = r#"{ "space": "mesh", "handles": [
            { "vertices": [812, 813, 840], "offset": [0.0, 0.02, 0.10] },
            { "vertices": [12], "target": [0.31, -0.2, 0.05] },
            { "region": "head", "offset": [0.0, -0.05, 0.08] },
            { "sphere": { "center": [0.1, 0.3, -0.2], "radius": 0.04 }, "offset": [0.0, 0.0, 0.05] },
            { "region": "feet" } ] }"#;
        let h = HandleFile::parse(json).unwrap();
        assert_eq!(h.space(), Space::Mesh);
        assert_eq!(h.entries.len(), 5);
        assert_eq!(h.entries[4].motion, Motion::Pinned);
        assert_eq!(HandleFile::parse(r#"{"handles": []}"#).unwrap().space(), Space::Mesh);
    }

    #[test]
    fn region_head_is_min_y_slab() {
        assert_eq!(selected(r#"{"handles": [{"region": "head"}]}"#), grid_filter(|p| p[1] == -0.5));
    }

    #[test]
    fn region_tail_is_max_y_slab() {
        assert_eq!(selected(r#"{"handles": [{"region": "tail"}]}"#), grid_filter(|p| p[1] == 0.5));
    }

    #[test]
    fn region_feet_is_min_z_slab() {
        assert_eq!(selected(r#"{"handles": [{"region": "feet"}]}"#), grid_filter(|p| p[2] == -0.5));
    }

    #[test]
    fn region_each_foot_is_a_quadrant_of_the_feet() {
        let cases = [
            ("front-left-foot", true, true),
            ("front-right-foot", false, true),
            ("back-left-foot", true, false),
            ("back-right-foot", false, false),
        ];
        for (name, left, front) in cases {
            let want = grid_filter(|p| {
                p[2] == -0.5
                    && (if left { p[0] > 0.0 } else { p[0] < 0.0 })
                    && (if front { p[1] < 0.0 } else { p[1] > 0.0 })
            });
            assert_eq!(want.len(), 4);
            assert_eq!(selected(&format!(r#"{{"handles": [{{"region": "{name}"}}]}}"#)), want, "{name}");
        }
    }

    #[test]
    fn regions_use_the_normalised_source() {
        // The same grid in y-up input units, shifted and scaled: regions must select the same vertices.
        let grid = grid_mesh();
        let sim = Similarity::new([3.0, -1.0, 2.0], 0.5, UpAxis::Y);
        let raw = Mesh { vertices: grid.vertices.iter().map(|&p| sim.inverse(p)).collect(), faces: grid.faces.clone() };
        for name in ["head", "tail", "feet", "back-left-foot"] {
            let json = format!(r#"{{"handles": [{{"region": "{name}"}}]}}"#);
            let on_raw = HandleFile::parse(&json).unwrap().resolve(&raw, &sim).unwrap();
            let on_model = HandleFile::parse(&json).unwrap().resolve(&grid, &Similarity::identity()).unwrap();
            let sel = |h: &VertexHandles| h.targets.iter().map(|t| t.is_some()).collect::<Vec<_>>();
            assert_eq!(sel(&on_raw), sel(&on_model), "{name}");
        }
    }

    #[test]
    fn mesh_space_motions_are_mapped_to_model_space() {
        let grid = grid_mesh();
        let sim = Similarity::new([1.0, 2.0, 3.0], 2.0, UpAxis::Y);
        // Input-unit mesh whose model-space image is the grid.
        let raw = Mesh { vertices: grid.vertices.iter().map(|&p| sim.inverse(p)).collect(), faces: grid.faces.clone() };
        let v = 62; // grid centre (0, 0, 0) in model space
        let json = format!(
            r#"{{"handles": [{{"vertices": [{v}], "offset": [0.0, 0.1, 0.0]}}, {{"vertices": [0], "target": [1.0, 2.5, 3.0]}},
               {{"sphere": {{"center": [1.0, 2.0, 3.125]}}, "radius": 0.1}}]}}"#
        );
        assert!(HandleFile::parse(&json).is_err(), "radius outside sphere must be rejected");
        let json = format!(
            r#"{{"handles": [{{"vertices": [{v}], "offset": [0.0, 0.1, 0.0]}}, {{"vertices": [0], "target": [1.0, 2.5, 3.0]}},
               {{"sphere": {{"center": [1.0, 2.0, 3.125], "radius": 0.01}}, "offset": [0.0, 0.0, 0.05]}}]}}"#
        );
        let h = HandleFile::parse(&json).unwrap().resolve(&raw, &sim).unwrap();
        // y offset 0.1 in y-up input = +z 0.2 in model space.
        let t = h.targets[v].unwrap();
        assert!((t[0]).abs() < 1e-6 && t[1].abs() < 1e-6 && (t[2] - 0.2).abs() < 1e-6, "{t:?}");
        // target (1, 2.5, 3) = centre + 0.5 up → model (0, 0, 1).
        let t = h.targets[0].unwrap();
        assert!(t[0].abs() < 1e-6 && t[1].abs() < 1e-6 && (t[2] - 1.0).abs() < 1e-6, "{t:?}");
        // Sphere at input (1, 2, 3.125): model (0, -0.25, 0) = vertex (x=0, y=-0.25, z=0) = index 57,
        // radius 0.01 input = 0.02 model: that vertex only. Offset +z input = −y model ×2.
        assert_eq!(h.count(), 3);
        let t = h.targets[57].unwrap();
        assert!(t[0].abs() < 1e-6 && (t[1] + 0.35).abs() < 1e-6 && t[2].abs() < 1e-6, "{t:?}");
    }

    #[test]
    fn model_space_motions_are_used_as_given() {
        let grid = grid_mesh();
        let sim = Similarity::new([1.0, 2.0, 3.0], 2.0, UpAxis::Z);
        let raw = Mesh { vertices: grid.vertices.iter().map(|&p| sim.inverse(p)).collect(), faces: grid.faces.clone() };
        let json = r#"{"space": "model", "handles": [{"vertices": [62], "offset": [0.0, 0.1, 0.0]},
            {"sphere": {"center": [0.5, 0.5, 0.5], "radius": 0.01}, "target": [9.0, 8.0, 7.0]}]}"#;
        let h = HandleFile::parse(json).unwrap().resolve(&raw, &sim).unwrap();
        let t = h.targets[62].unwrap();
        assert!(t[0].abs() < 1e-6 && (t[1] - 0.1).abs() < 1e-6 && t[2].abs() < 1e-6, "{t:?}");
        assert_eq!(h.targets[124], Some([9.0, 8.0, 7.0]));
    }

    #[test]
    fn pinned_vertices_keep_their_model_position() {
        let h = resolve(r#"{"handles": [{"vertices": [5, 7]}]}"#, &grid_mesh(), &Similarity::identity()).unwrap();
        assert_eq!(h.targets[5], Some(grid_mesh().vertices[5]));
        assert_eq!(h.targets[6], None);
        assert_eq!(h.count(), 2);
    }

    #[test]
    fn same_motion_twice_is_allowed() {
        let json = r#"{"handles": [{"region": "head"}, {"vertices": [0]}, {"vertices": [0, 0], "offset": [0, 0, 0]}]}"#;
        assert_eq!(selected(json).len(), 25);
    }

    #[test]
    fn error_unknown_key() {
        assert!(err(r#"{"handles": [], "extra": 1}"#).contains("top level: unknown key \"extra\""));
        assert!(err(r#"{"handles": [{"vertices": [1]}, {"vertices": [1], "ofset": [0,0,0]}]}"#)
            .contains("handles[1]: unknown key \"ofset\""));
        assert!(err(r#"{"handles": [{"sphere": {"center": [0,0,0], "radius": 1, "r": 2}}]}"#)
            .contains("handles[0].sphere: unknown key \"r\""));
    }

    #[test]
    fn error_index_out_of_range() {
        let e = err(r#"{"handles": [{"vertices": [3, 125]}]}"#);
        assert!(
            e.contains("handles[0].vertices[1]: vertex index 125 is out of range (the mesh has 125 vertices)"),
            "{e}"
        );
        assert!(err(r#"{"handles": [{"vertices": [18446744073709551615]}]}"#).contains("out of range"));
        assert!(err(r#"{"handles": [{"vertices": [-1]}]}"#)
            .contains("handles[0].vertices[0]: must be a non-negative integer"));
        assert!(err(r#"{"handles": [{"vertices": [1.5]}]}"#).contains("non-negative integer"));
    }

    #[test]
    fn error_empty_selection() {
        assert!(err(r#"{"handles": [{"vertices": []}]}"#).contains("handles[0].vertices: empty selection"));
        assert!(err(r#"{"handles": [{"sphere": {"center": [0.1, 0.1, 0.1], "radius": 0.05}}]}"#)
            .contains("handles[0].sphere: selects no vertex"));
        // A flat mesh at z = 0 with all y equal: "feet" still selects (everything), a far sphere does not.
        let flat = Mesh { vertices: vec![[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]], faces: vec![[0, 1, 2]] };
        let e = resolve(r#"{"handles": [{"region": "front-left-foot"}]}"#, &flat, &Similarity::identity()).unwrap_err();
        assert!(e.contains("handles[0].region: \"front-left-foot\" selects no vertex"), "{e}");
        assert!(err(r#"{"handles": [{"offset": [0, 0, 1]}]}"#).contains("handles[0]: selects nothing"));
    }

    #[test]
    fn error_target_with_several_vertices() {
        assert!(err(r#"{"handles": [{"vertices": [1, 2], "target": [0, 0, 0]}]}"#)
            .contains("handles[0].target: a target moves a single vertex"));
        assert!(err(r#"{"handles": [{"region": "head", "target": [0, 0, 0]}]}"#).contains("this entry selects 25"));
        // One vertex selected by a sphere is fine.
        assert_eq!(
            selected(r#"{"handles": [{"sphere": {"center": [0, 0, 0], "radius": 0.1}, "target": [0, 0, 1]}]}"#),
            vec![62]
        );
    }

    #[test]
    fn error_non_finite_numbers() {
        assert!(err(r#"{"handles": [{"vertices": [1], "offset": [0, 1e39, 0]}]}"#)
            .contains("handles[0].offset: must be a list of 3 finite numbers"));
        assert!(err(r#"{"handles": [{"vertices": [1], "target": [0, 0]}]}"#)
            .contains("handles[0].target: must be a list of 3 finite numbers"));
        assert!(err(r#"{"handles": [{"vertices": [1], "offset": [0, "a", 0]}]}"#).contains("finite numbers"));
        assert!(err(r#"{"handles": [{"sphere": {"center": [0, 0, 1e300], "radius": 1}}]}"#)
            .contains("handles[0].sphere.center"));
        assert!(err(r#"{"handles": [{"sphere": {"center": [0, 0, 0], "radius": 0}}]}"#)
            .contains("handles[0].sphere.radius: must be a finite number > 0"));
        assert!(err(r#"{"handles": [{"vertices": [1], "offset": [0, NaN, 0]}]}"#).contains("invalid JSON"));
        // Finite in the file but overflowing once mapped to model space.
        let sim = Similarity::new([0.0; 3], 1e30, UpAxis::Z);
        let e = resolve(r#"{"handles": [{"vertices": [1], "offset": [0, 1e20, 0]}]}"#, &grid_mesh(), &sim).unwrap_err();
        assert!(e.contains("not finite in model space"), "{e}");
    }

    #[test]
    fn error_conflicting_motions() {
        let e = err(r#"{"handles": [{"vertices": [3, 4], "offset": [0, 0, 0.1]}, {"region": "head"}]}"#);
        assert!(e.contains("vertex 3 is selected by handles[0] and handles[1] with different motions"), "{e}");
    }

    #[test]
    fn error_other_malformed_input() {
        assert!(err("not json").contains("invalid JSON"));
        assert!(err("[]").contains("top level must be a JSON object"));
        assert!(err(r#"{"space": "mesh"}"#).contains("missing key \"handles\""));
        assert!(err(r#"{"handles": {}}"#).contains("\"handles\" must be a list"));
        assert!(err(r#"{"space": "world", "handles": []}"#).contains("\"space\" must be \"mesh\" or \"model\""));
        assert!(err(r#"{"handles": [3]}"#).contains("handles[0]: must be an object"));
        assert!(err(r#"{"handles": [{"region": "nose"}]}"#).contains("unknown region \"nose\""));
        assert!(err(r#"{"handles": [{"region": "head", "vertices": [1]}]}"#).contains("give only one of"));
        assert!(err(r#"{"handles": [{"vertices": [1], "offset": [0,0,0], "target": [0,0,0]}]}"#).contains("not both"));
    }

    #[test]
    fn read_names_the_file() {
        let dir = std::env::temp_dir().join(format!("nsdp-handles-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("h.json");
        std::fs::write(&path, r#"{"handles": [{"vertices": [500]}]}"#).unwrap();
        let h = HandleFile::read(&path).unwrap();
        let e = h.resolve(&grid_mesh(), &Similarity::identity()).unwrap_err().to_string();
        assert!(e.starts_with(&path.display().to_string()) && e.contains("out of range"), "{e}");
        std::fs::write(&path, "{").unwrap();
        assert!(HandleFile::read(&path).unwrap_err().to_string().starts_with(&path.display().to_string()));
        assert!(matches!(HandleFile::read(&dir.join("missing.json")), Err(HandleError::Io { .. })));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn transfer_marks_samples_on_all_handle_faces_and_appends_vertices() {
        let vertices = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]];
        let faces = vec![[0, 1, 2], [1, 3, 2]];
        let lift = |p: Point3| [p[0], p[1], 1.0];
        let handles = VertexHandles {
            targets: vec![Some(lift(vertices[0])), Some(lift(vertices[1])), Some(lift(vertices[2])), None],
        };
        let samples = [
            SurfaceSample { face: 0, bary: [0.2, 0.3, 0.5] },
            SurfaceSample { face: 1, bary: [1.0, 0.0, 0.0] }, // on vertex 1, but vertex 3 is free
        ];
        let cloud = transfer_to_samples(&vertices, &faces, &samples, &handles, 3);
        assert_eq!(cloud.points.len(), 2 + 3);
        assert_eq!(cloud.mask, vec![1.0, 0.0, 1.0, 1.0, 1.0]);
        assert_eq!(cloud.points[0], [0.3, 0.5, 0.0]);
        assert_eq!(cloud.targets[0], [0.3, 0.5, 1.0]);
        assert_eq!(cloud.targets[1], [0.0; 3]);
        assert_eq!(&cloud.points[2..], &vertices[..3]);
        assert_eq!(cloud.targets[4], [0.0, 1.0, 1.0]);
        assert_eq!(cloud.appended, vec![0, 1, 2]);
    }

    #[test]
    fn appended_handle_vertices_are_capped_by_a_farthest_point_ordering() {
        // 9 handle vertices on a line (every other vertex of 18), cap 3: the lowest index, the far end, the middle.
        let vertices: Vec<Point3> = (0..18).map(|i| [i as f32, 0.0, 0.0]).collect();
        let handles =
            VertexHandles { targets: (0..18).map(|i| (i % 2 == 1).then_some([i as f32, 1.0, 0.0])).collect() };
        assert_eq!(appended_handle_vertices(&vertices, &handles, 9), vec![1, 3, 5, 7, 9, 11, 13, 15, 17]);
        assert_eq!(appended_handle_vertices(&vertices, &handles, 3), vec![1, 9, 17]);
        assert_eq!(appended_handle_vertices(&vertices, &handles, 4), vec![1, 5, 9, 17]);
        // The cloud: the samples, then the kept vertices with their own targets; no sample is a handle here.
        let faces = vec![[0u32, 2, 4]];
        let samples = [SurfaceSample { face: 0, bary: [1.0, 0.0, 0.0] }; 3];
        let cloud = transfer_to_samples(&vertices, &faces, &samples, &handles, 3);
        assert_eq!(cloud.points.len(), 3 + 3, "the cloud is at most twice the sample count");
        assert_eq!(cloud.appended, vec![1, 9, 17]);
        assert_eq!(&cloud.points[3..], &[vertices[1], vertices[9], vertices[17]]);
        assert_eq!(&cloud.targets[3..], &[[1.0, 1.0, 0.0], [9.0, 1.0, 0.0], [17.0, 1.0, 0.0]]);
        assert_eq!(cloud.mask, vec![0.0, 0.0, 0.0, 1.0, 1.0, 1.0]);
    }

    #[test]
    fn vertex_cloud_is_the_mesh_vertices() {
        let vertices = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let handles = VertexHandles { targets: vec![None, Some([2.0, 0.0, 0.0]), None] };
        let cloud = vertex_cloud(&vertices, None, &handles);
        assert_eq!(cloud.points, vertices);
        assert_eq!(cloud.mask, vec![0.0, 1.0, 0.0]);
        assert_eq!(cloud.targets, vec![[0.0; 3], [2.0, 0.0, 0.0], [0.0; 3]]);
    }
}
