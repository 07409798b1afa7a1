//! Geometry for nsdp: triangle meshes, seeded surface sampling, the FPS and kNN rules of SPEC section 2,
//! model-space normalisation (SPEC section 4), the evaluation metrics (SPEC section 7), and the welded
//! cotangent Laplacian with the ARAP and harmonic solvers of SPEC section 8.
//!
//! This crate knows nothing of networks or handle files; `nsdp-nn` and `nsdp` build on it. This file only
//! declares and re-exports (modules name one another's items `crate::Item`), so no module depends on it.

mod arap;
mod error;
mod formats;
mod fps;
mod knn;
mod laplacian;
mod mesh;
mod metrics;
mod normalize;
mod point;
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
pub use mesh::{bounding_box, cross, Mesh, MIN_RELATIVE_AREA};
pub use metrics::{metrics, Metrics, CD_SAMPLES};
pub use normalize::{model_space, surface_moments, Similarity, UpAxis, MODEL_SPACE_EXTENT};
pub use point::{squared_distance, Point3};
pub use rng::{splitmix64, Rng};
pub use sampling::{interpolate, sample_surface, SurfaceSample};
pub use weld::Welding;
