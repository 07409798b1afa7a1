//! Decoder throughput (issue 5): queries per second for 1, 64 and 4,096 queries against a cached encoding of
//! the forward network (released configuration), at 1 and 2 threads.

mod common;

use std::hint::black_box;

use common::{options, pool, Workload, THREADS};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use nsdp::pipeline::CloudSource;

fn decoder(c: &mut Criterion) {
    let w = Workload::load();
    let canonical = w.deformer.canonicalize(w.mesh.clone(), &options(CloudSource::Vertices)).expect("canonicalize");
    let input = w.deformer.forward_input(&canonical, &w.handles).expect("handles");
    let forward = &w.model().forward;
    let encoded = forward.encode(input.matrix().view(), None);
    let queries = canonical.canonical_vertices();

    let mut group = c.benchmark_group("decoder");
    for threads in THREADS {
        let pool = pool(threads);
        let sizes: &[usize] = if threads == 1 { &[1, 64, 4096] } else { &[64, 4096] };
        for &n in sizes {
            group.throughput(Throughput::Elements(n as u64));
            group.bench_with_input(BenchmarkId::new(format!("threads{threads}"), n), &n, |b, &n| {
                pool.install(|| b.iter(|| forward.decode(black_box(&encoded), black_box(&queries[..n]))))
            });
        }
    }
    group.finish();
}

criterion_group! { name = benches; config = common::criterion(); targets = decoder }
criterion_main!(benches);
