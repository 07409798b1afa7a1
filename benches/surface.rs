//! Welding a large mesh and building its clamped cotangent weights (`Surface::new`, the refinement's first
//! step): a bumpy 1,000 × 1,000 grid, its 2,000,000 triangles written with their own copies of the vertices
//! along every 100th column (seams to weld), at 1 and 2 threads (the rows are built in parallel; the same
//! bits either way, tested in `nsdp_geom::laplacian`).

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use nsdp_geom::{Mesh, Surface};

mod common;

fn grid(side: u32) -> Mesh {
    let mut vertices = Vec::new();
    let mut faces = Vec::new();
    let at = |x: u32, y: u32| [x as f32 * 1e-3, y as f32 * 1e-3, 0.01 * ((x * 7 + y * 13) % 17) as f32 * 1e-3];
    for y in 0..side {
        for x in 0..side {
            vertices.push(at(x, y));
        }
    }
    for y in 0..side - 1 {
        for x in 0..side - 1 {
            let mut id = |dx: u32, dy: u32| {
                if x % 100 == 99 && dx == 1 {
                    // A seam: this column's right corners are copies, welded back by position.
                    vertices.push(at(x + dx, y + dy));
                    vertices.len() as u32 - 1
                } else {
                    (y + dy) * side + x + dx
                }
            };
            let (a, b, c, d) = (id(0, 0), id(1, 0), id(0, 1), id(1, 1));
            faces.push([a, b, d]);
            faces.push([a, d, c]);
        }
    }
    Mesh { vertices, faces }
}

fn surface(c: &mut Criterion) {
    let mesh = grid(1_000);
    let mut group = c.benchmark_group("surface");
    group.sample_size(10);
    for threads in common::THREADS {
        let pool = common::pool(threads);
        group.bench_function(BenchmarkId::new("new_grid_1000x1000", threads), |b| {
            b.iter(|| pool.install(|| black_box(Surface::new(black_box(&mesh)))))
        });
    }
    group.finish();
}

criterion_group! { name = benches; config = common::criterion(); targets = surface }
criterion_main!(benches);
