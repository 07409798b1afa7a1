//! Thinning a large handle set (SPEC 5's cap): `farthest_point_order` of 350,002 points to 1,024, the appended
//! handle vertices of `benches/dense_mesh.py`'s million-vertex mesh, at 1 and 2 threads (chunks in parallel
//! from 65,536 points on; the same picks either way, tested in `nsdp_geom::fps`).

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use nsdp_geom::{farthest_point_order, Point3, Rng};

mod common;

fn fps(c: &mut Criterion) {
    let mut rng = Rng::new(28);
    let points: Vec<Point3> =
        (0..350_002).map(|_| [rng.next_f32(), rng.next_f32() * 0.3, rng.next_f32() * 0.2]).collect();
    let mut group = c.benchmark_group("fps");
    group.sample_size(10);
    for threads in common::THREADS {
        let pool = common::pool(threads);
        group.bench_function(BenchmarkId::new("order_350002_to_1024", threads), |b| {
            b.iter(|| pool.install(|| black_box(farthest_point_order(black_box(&points), 1024))))
        });
    }
    group.finish();
}

criterion_group! { name = benches; config = common::criterion(); targets = fps }
criterion_main!(benches);
