//! Geometry for nsdp: triangle meshes, seeded surface sampling, the FPS and kNN rules of SPEC section 2,
//! model-space normalisation (SPEC section 4), the evaluation metrics (SPEC section 7), and the welded
//! cotangent Laplacian with the ARAP and harmonic solvers of SPEC section 8.
//!
//! This crate knows nothing of networks or handle files; `nsdp-nn` and `nsdp` build on it.

mod arap;
mod error;
mod formats;
mod fps;
mod knn;
mod laplacian;
mod mesh;
mod metrics;
mod normalize;
mod rng;
mod sampling;
mod weld;

pub use arap::{harmonic_deform, Arap, ArapOptions, Energy, Quat};
pub use error::GeomError;
pub use formats::{
    carry_normals, encode_plain, grouped_normals, parse_mesh, read_mesh, vertex_normal_groups, write_atomic,
    write_mesh, write_morph_animation, write_obj, Format, MeshSource,
};
pub use fps::{farthest_point_order, farthest_point_sampling};
pub use knn::{knn, knn_with, KnnIndex, KnnMethod, BRUTE_FORCE_MAX_REFERENCE};
pub use laplacian::{Solver, Surface, MULTILEVEL_ABOVE, WEIGHT_FLOOR};
pub use mesh::{bounding_box, Mesh, MIN_RELATIVE_AREA};
pub use metrics::{metrics, Metrics, CD_SAMPLES};
pub use normalize::{model_space, surface_moments, Similarity, UpAxis, MODEL_SPACE_EXTENT};
pub use rng::{splitmix64, Rng};
pub use sampling::{interpolate, sample_surface, SurfaceSample};
pub use weld::Welding;

/// A point (or vector) in 3-D, `[x, y, z]`.
pub type Point3 = [f32; 3];

/// Squared Euclidean distance, evaluated EXACTLY as `(dx*dx + dy*dy) + dz*dz` with `d = a - b` in f32,
/// the order the reference kernels use, so FPS and kNN tie-breaks match bit for bit.
#[inline(always)]
pub fn squared_distance(a: Point3, b: Point3) -> f32 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    let dz = a[2] - b[2];
    (dx * dx + dy * dy) + dz * dz
}
