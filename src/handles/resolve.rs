//! Resolving a handle file on a mesh: every entry's selection and motion to per-vertex model-space targets.

use nsdp_geom::{bounding_box, Mesh, Point3, Similarity, Welding};

use super::error::HandleError;
use super::file::{HandleFile, Motion, Selection, Space};
use super::rotation::Rotation;

/// How far from the centre of model space (SPEC 4, where the mesh is about 1 across) a handle target may lie:
/// farther, the networks and the solver overflow float32 (the API fuzzer found a target of -3.1e38 that came
/// back as non-finite positions with status 200).
pub const MAX_TARGET_REACH: f32 = 1.0e4;

impl HandleFile {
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

        // Vertex lists select a seam vertex's copies too, and a default pivot counts them once.
        let lists = self
            .entries
            .iter()
            .any(|e| matches!(e.selection, Selection::Vertices(_)) || e.rotate.is_some_and(|r| r.pivot.is_none()));
        let welding = lists.then(|| Welding::new(&mesh.vertices)).filter(|w| !w.is_trivial());
        let mut targets: Vec<Option<Point3>> = vec![None; model.len()];
        let mut rotations: Vec<Option<Rotation>> = Vec::new();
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
            let rotation = entry.rotate.and_then(|r| {
                let axis = to_vector(r.axis).map(f64::from);
                let length = axis.iter().map(|c| c * c).sum::<f64>().sqrt();
                let pivot = r.pivot.map_or_else(
                    || {
                        let distinct = |&&v: &&usize| welding.as_ref().is_none_or(|w| w.copies(v)[0] as usize == v);
                        centroid(selected.iter().filter(distinct).map(|&v| model[v]))
                    },
                    to_point,
                );
                Rotation::new(axis.map(|c| c / length), r.degrees, pivot)
            });
            if let Some(r) = &rotation {
                if !r.pivot.iter().chain(&r.quaternion.map(|c| c as f32)).all(|c| c.is_finite()) {
                    return Err(format!("handles[{e}].rotate: not finite in model space"));
                }
                if rotations.is_empty() {
                    rotations = vec![None; model.len()];
                }
            }
            for i in selected {
                // The rotation about the pivot first, then the offset (SPEC 5).
                let moved = rotation.map_or(model[i], |r| r.apply(model[i]));
                let t = match entry.motion {
                    Motion::Pinned => moved,
                    Motion::Offset(o) => {
                        let o = to_vector(o);
                        [moved[0] + o[0], moved[1] + o[1], moved[2] + o[2]]
                    }
                    Motion::Target(t) => to_point(t),
                };
                if !t.iter().all(|c| c.is_finite()) {
                    return Err(format!("handles[{e}]: the target of vertex {i} is not finite in model space"));
                }
                let reach = t.iter().map(|c| c.abs()).fold(0.0f32, f32::max);
                if reach > MAX_TARGET_REACH {
                    return Err(format!(
                        "handles[{e}]: the target of vertex {i} lies {reach:.3e} model units from the mesh's centre \
                         (at most {MAX_TARGET_REACH:.0e}; the mesh is about 1 across in model space)"
                    ));
                }
                let turned = rotations.get(i).copied().flatten();
                match targets[i] {
                    Some(prev) if (prev != t || turned != rotation) && owner[i] != e => {
                        return Err(format!(
                            "vertex {i} is selected by handles[{}] and handles[{e}] with different motions",
                            owner[i]
                        ));
                    }
                    Some(_) => {}
                    None => {
                        targets[i] = Some(t);
                        owner[i] = e;
                        if let Some(r) = rotation {
                            rotations[i] = Some(r);
                        }
                    }
                }
            }
        }
        Ok(VertexHandles { targets, rotations })
    }
}

/// The mean of `points` (f64 sums).
fn centroid(points: impl Iterator<Item = Point3>) -> Point3 {
    let (mut sum, mut n) = ([0.0f64; 3], 0usize);
    for p in points {
        for k in 0..3 {
            sum[k] += p[k] as f64;
        }
        n += 1;
    }
    sum.map(|c| (c / n.max(1) as f64) as f32)
}

/// Per mesh vertex, its target in MODEL space; `None` = free (no entry selects it).
#[derive(Clone, Debug, PartialEq)]
pub struct VertexHandles {
    pub targets: Vec<Option<Point3>>,
    /// Per mesh vertex, the rotation of the handle that moves it (SPEC 5 `rotate`, model space), or empty when
    /// no handle rotates: the refinement seeds these vertices' rotations with R.
    pub rotations: Vec<Option<Rotation>>,
}

impl VertexHandles {
    /// Handles that only move (no `rotate`).
    pub fn translations(targets: Vec<Option<Point3>>) -> VertexHandles {
        VertexHandles { targets, rotations: Vec::new() }
    }

    /// The rotation of vertex `i`'s handle, if it rotates.
    pub fn rotation(&self, i: usize) -> Option<Rotation> {
        self.rotations.get(i).copied().flatten()
    }

    /// Per vertex the quaternion (w, x, y, z) its rotation fit starts from (`Arap::solve_with_rotations`), or
    /// empty.
    pub fn rotation_seeds(&self) -> Vec<Option<[f64; 4]>> {
        self.rotations.iter().map(|r| r.map(|r| r.quaternion)).collect()
    }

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
