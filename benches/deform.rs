//! One whole deformation of the workload (canonicalise + deform: backward encoding, canonicalisation of cloud
//! and vertices, forward encoding, decoding of all 5,000 vertices), and a re-deformation with new handles on a
//! cached `Canonical` (issue 5 item 5: no backward network), for both encoder clouds, at 1 and 2 threads.
//! File I/O and model loading are not included; the network's field only (`deform_vertices`, no refinement:
//! `benches/refine.rs` times that).

mod common;

use std::hint::black_box;

use common::{modes, options, pool, Workload, THREADS};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};

fn deform(c: &mut Criterion) {
    let w = Workload::load();
    let mut group = c.benchmark_group("deform");
    for threads in THREADS {
        let pool = pool(threads);
        for (mode, points) in modes() {
            let opts = options(points);
            group.bench_function(BenchmarkId::new(format!("whole_{mode}"), format!("threads{threads}")), |b| {
                pool.install(|| {
                    b.iter(|| {
                        let canonical =
                            w.deformer.canonicalize(black_box(w.mesh.clone()), &opts).expect("canonicalize");
                        w.deformer.deform_vertices(&canonical, black_box(&w.handles)).expect("deform")
                    })
                })
            });
            let canonical = pool.install(|| w.deformer.canonicalize(w.mesh.clone(), &opts).expect("canonicalize"));
            group.bench_function(BenchmarkId::new(format!("redeform_{mode}"), format!("threads{threads}")), |b| {
                pool.install(|| {
                    b.iter(|| {
                        w.deformer.deform_vertices(black_box(&canonical), black_box(&w.handles_b)).expect("deform")
                    })
                })
            });
        }
    }
    group.finish();
}

criterion_group! { name = benches; config = common::criterion(); targets = deform }
criterion_main!(benches);
