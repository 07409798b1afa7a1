//! The editor's network update (issue 28 item 2) on the README's fox with `examples/lift_front_left_foot.json`
//! and the embedded model, at 2 threads: the whole prediction (`Deformer::predict`, what `POST /api/deform`
//! runs before the refinement), and its parts — the forward cloud, the forward encoder (with the decoder's
//! per-encoding constants), the decoder on every vertex. Skips (says so) when built without the embedded model.

use std::hint::black_box;
use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion};
use nsdp::handles::HandleFile;
use nsdp::pipeline::{Deformer, Options};
use nsdp::{load_model, read_mesh};

mod common;

fn update(c: &mut Criterion) {
    let Ok(model) = load_model(None) else {
        eprintln!("update: skipped (this build has no embedded model)");
        return;
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples");
    let mesh = read_mesh(&root.join("fox_pose.obj")).expect("fox").0;
    let handles = HandleFile::read(&root.join("lift_front_left_foot.json")).expect("handles");
    let deformer = Deformer::new(model);
    let canonical = deformer.canonicalize(mesh, &Options::default()).expect("canonicalize");
    let input = deformer.forward_input(&canonical, &handles).expect("handles resolve");
    let x = input.matrix();
    let forward = &deformer.model().forward;
    let queries = canonical.canonical_vertices();
    let pool = common::pool(2);

    let mut group = c.benchmark_group("update_fox");
    let run = |f: &(dyn Fn() + Sync)| pool.install(f);
    group.bench_function("predict", |b| {
        b.iter(|| run(&|| drop(deformer.predict(&canonical, black_box(&handles)).expect("ok"))))
    });
    group.bench_function("forward_input", |b| {
        b.iter(|| run(&|| drop(deformer.forward_input(&canonical, black_box(&handles)).expect("ok"))))
    });
    group.bench_function("encode", |b| b.iter(|| run(&|| drop(forward.encode(black_box(x.view()), None)))));
    let encoded = pool.install(|| forward.encode(x.view(), None));
    group.bench_function("decode", |b| b.iter(|| run(&|| drop(forward.decode(&encoded, black_box(queries))))));
    group.finish();
}

criterion_group! { name = benches; config = common::criterion(); targets = update }
criterion_main!(benches);
