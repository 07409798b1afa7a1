//! Each encoder on the 5,000-point workload cloud (issue 5): the backward network on xyz (3 channels), the
//! forward network on canonical xyz + handle target·mask + mask (7 channels), at 1 and 2 threads. The time
//! includes the decoder's per-encoding constants that `TdNet::encode` precomputes.

mod common;

use std::hint::black_box;

use common::{options, points_matrix, pool, Workload, THREADS};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use nsdp::pipeline::CloudSource;

fn encoders(c: &mut Criterion) {
    let w = Workload::load();
    let backward_input = points_matrix(&w.mesh.vertices);
    let canonical = w.deformer.canonicalize(w.mesh.clone(), &options(CloudSource::Vertices)).expect("canonicalize");
    let forward_input = w.deformer.forward_input(&canonical, &w.handles).expect("handles").matrix();
    let model = w.model();

    let mut group = c.benchmark_group("encoder");
    for threads in THREADS {
        let pool = pool(threads);
        group.bench_function(BenchmarkId::new("backward_3ch_5000", format!("threads{threads}")), |b| {
            pool.install(|| b.iter(|| model.backward.encode(black_box(backward_input.view()), None)))
        });
        group.bench_function(BenchmarkId::new("forward_7ch_5000", format!("threads{threads}")), |b| {
            pool.install(|| b.iter(|| model.forward.encode(black_box(forward_input.view()), None)))
        });
    }
    group.finish();
}

criterion_group! { name = benches; config = common::criterion(); targets = encoders }
criterion_main!(benches);
