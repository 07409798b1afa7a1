//! The fixed workload of issue 5 (`tools/make_bench_workload.py`), shared by the benches.

#![allow(dead_code)] // each bench binary uses a different part

use std::path::PathBuf;
use std::time::Duration;

use criterion::Criterion;
use ndarray::Array2;
use nsdp::handles::HandleFile;
use nsdp::pipeline::{CloudSource, Deformer, Normalize, Options};
use nsdp::{Mesh, Model};
use nsdp_geom::Point3;

/// `target/bench-workload`, or `$NSDP_BENCH_WORKLOAD`.
pub fn workload_dir() -> PathBuf {
    std::env::var_os("NSDP_BENCH_WORKLOAD")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target").join("bench-workload"))
}

/// Model, source mesh (5,000 vertices, model space) and the two handle sets of the workload.
pub struct Workload {
    pub deformer: Deformer,
    pub mesh: Mesh,
    pub handles: HandleFile,
    pub handles_b: HandleFile,
}

impl Workload {
    pub fn load() -> Self {
        let dir = workload_dir();
        let missing =
            |what: &str| format!("{}: {what} missing; run `python3 tools/make_bench_workload.py` first", dir.display());
        let model_bytes =
            std::fs::read(dir.join("model.safetensors")).unwrap_or_else(|_| panic!("{}", missing("model")));
        let model = Model::from_bytes(&model_bytes).expect("workload model loads");
        let mesh = Mesh::read_obj(&dir.join("source.obj")).unwrap_or_else(|_| panic!("{}", missing("source.obj")));
        let handles = HandleFile::read(&dir.join("handles.json")).expect("handles.json");
        let handles_b = HandleFile::read(&dir.join("handles_b.json")).expect("handles_b.json");
        Workload { deformer: Deformer::new(model), mesh, handles, handles_b }
    }

    pub fn model(&self) -> &Model {
        self.deformer.model()
    }
}

/// `--points vertices --normalize none` (like-for-like with the PyTorch reference) or nsdp's default surface
/// samples (`--points 5000`), both without normalisation: the mesh already is in model space.
pub fn options(points: CloudSource) -> Options {
    Options { points: Some(points), normalize: Normalize::None, seed: 0 }
}

/// The two encoder-cloud modes, by bench name.
pub fn modes() -> [(&'static str, CloudSource); 2] {
    [("vertices", CloudSource::Vertices), ("samples", CloudSource::Samples(5000))]
}

/// `[N, 3]` rows of points.
pub fn points_matrix(points: &[Point3]) -> Array2<f32> {
    Array2::from_shape_fn((points.len(), 3), |(i, c)| points[i][c])
}

/// A rayon pool of `threads` workers (benches run inside `pool.install`).
pub fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("thread pool")
}

/// Thread counts benchmarked (this machine has 2 cores).
pub const THREADS: [usize; 2] = [1, 2];

/// Short runs: 2 cores shared with other work; the whole `cargo bench` stays within a few minutes.
pub fn criterion() -> Criterion {
    Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3))
        .without_plots()
}
