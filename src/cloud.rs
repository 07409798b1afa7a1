//! The forward encoder's point cloud (SPEC 5 transfer), the one place that owns the rule "the surface samples,
//! then the handle vertices": which points, their handle mask and targets, and their canonical positions.

use nsdp_geom::{farthest_point_order, interpolate, sample_surface, Mesh, Point3, SurfaceSample, Welding};

use crate::handles::VertexHandles;

/// What the encoders see of the source mesh.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CloudSource {
    /// This many area-weighted surface samples (plus the handle vertices, SPEC 5).
    Samples(usize),
    /// Exactly the mesh vertices (as the release does for user handles).
    Vertices,
}

/// The points of a source's encoder clouds, chosen once when it is canonicalised (SPEC 5): surface samples,
/// or the mesh vertices (one per position where seams split vertices).
#[derive(Debug, Clone)]
pub enum CloudPoints {
    /// Area-weighted samples; the forward cloud appends the handle vertices to them.
    Samples(Vec<SurfaceSample>),
    /// The vertices: `None` every one, `Some(list)` those indices (the first copy of each position).
    Vertices(Option<Vec<u32>>),
}

impl CloudPoints {
    /// The cloud `source` asks for on `model_mesh` (the source in model space), sampled with `seed`.
    pub fn choose(model_mesh: &Mesh, source: CloudSource, seed: u64) -> CloudPoints {
        match source {
            CloudSource::Samples(n) => CloudPoints::Samples(sample_surface(model_mesh, n, seed)),
            CloudSource::Vertices => {
                // Seam copies are one point of the surface: the cloud holds each position once.
                let welding = Welding::new(&model_mesh.vertices);
                CloudPoints::Vertices((!welding.is_trivial()).then(|| welding.representatives()))
            }
        }
    }

    /// The backward encoder's cloud: the points' model-space positions.
    pub fn positions(&self, model_mesh: &Mesh) -> Vec<Point3> {
        match self {
            CloudPoints::Samples(samples) => interpolate(&model_mesh.vertices, &model_mesh.faces, samples),
            CloudPoints::Vertices(None) => model_mesh.vertices.clone(),
            CloudPoints::Vertices(Some(list)) => list.iter().map(|&i| model_mesh.vertices[i as usize]).collect(),
        }
    }

    /// Number of points in the backward cloud.
    pub fn len(&self, vertices: usize) -> usize {
        match self {
            CloudPoints::Samples(samples) => samples.len(),
            CloudPoints::Vertices(None) => vertices,
            CloudPoints::Vertices(Some(list)) => list.len(),
        }
    }

    /// The forward network's cloud for `handles` and the canonical position of each of its points:
    /// `canonical_vertices` (Ω_b of every vertex) and `canonical_samples` (of every sample) give them. A
    /// sampled cloud is the samples, then at most `cap` handle vertices ([`transfer_to_samples`]).
    pub fn forward(
        &self,
        model_mesh: &Mesh,
        canonical_vertices: &[Point3],
        canonical_samples: &[Point3],
        handles: &VertexHandles,
        cap: usize,
    ) -> (EncoderCloud, Vec<Point3>) {
        match self {
            CloudPoints::Samples(samples) => {
                let cloud = transfer_to_samples(&model_mesh.vertices, &model_mesh.faces, samples, handles, cap);
                let appended = cloud.appended.iter().map(|&i| canonical_vertices[i as usize]);
                let canonical = canonical_samples.iter().copied().chain(appended).collect();
                (cloud, canonical)
            }
            CloudPoints::Vertices(list) => {
                let cloud = vertex_cloud(&model_mesh.vertices, list.as_deref(), handles);
                let canonical = match list {
                    Some(points) => points.iter().map(|&i| canonical_vertices[i as usize]).collect(),
                    None => canonical_vertices.to_vec(),
                };
                (cloud, canonical)
            }
        }
    }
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

/// SPEC 5 transfer to a surface-sampled cloud: a sample is a handle iff all three vertices of its face are,
/// its target the barycentric combination of theirs; then handle vertices themselves are appended with their
/// targets ([`appended_handle_vertices`]: at most `cap`), so a handle smaller than a triangle still conditions
/// the network.
fn transfer_to_samples(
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
fn vertex_cloud(model_vertices: &[Point3], points: Option<&[u32]>, handles: &VertexHandles) -> EncoderCloud {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transfer_marks_samples_on_all_handle_faces_and_appends_vertices() {
        let vertices = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]];
        let faces = vec![[0, 1, 2], [1, 3, 2]];
        let lift = |p: Point3| [p[0], p[1], 1.0];
        let handles = VertexHandles::translations(vec![
            Some(lift(vertices[0])),
            Some(lift(vertices[1])),
            Some(lift(vertices[2])),
            None,
        ]);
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
            VertexHandles::translations((0..18).map(|i| (i % 2 == 1).then_some([i as f32, 1.0, 0.0])).collect());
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
        let handles = VertexHandles::translations(vec![None, Some([2.0, 0.0, 0.0]), None]);
        let cloud = vertex_cloud(&vertices, None, &handles);
        assert_eq!(cloud.points, vertices);
        assert_eq!(cloud.mask, vec![0.0, 1.0, 0.0]);
        assert_eq!(cloud.targets, vec![[0.0; 3], [2.0, 0.0, 0.0], [0.0; 3]]);
    }
}
