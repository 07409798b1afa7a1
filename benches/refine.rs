//! The refinement of SPEC 8 on the shipped 5,832-vertex example fox (`examples/fox_pose.obj`, lifting its
//! front-left foot), with the embedded default model, at 1 and 2 threads (issue 16, item 6):
//!
//! - `prefactor`: weld + clamped cotangent weights (`Surface::new`) and the free-node Cholesky (`Arap::new`);
//! - `solve_{N}`: N local/global iterations from the network's prediction (N = the model's iterations, and 1);
//! - `deform_network` / `deform_refined`: a re-deformation on a cached `Canonical` without and with the
//!   refinement (the welded surface is cached in the `Canonical`; the Cholesky is redone per call), so their
//!   difference is the refinement's share of a `deform`.
//!
//! Needs the embedded model (models/default.safetensors at build time).

mod common;

use std::hint::black_box;
use std::path::Path;

use common::pool;
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use nsdp::handles::HandleFile;
use nsdp::pipeline::{Deformer, Options};
use nsdp::refine::Refine;
use nsdp::Mesh;
use nsdp_geom::{Arap, Surface};

fn refine(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mesh = Mesh::read_obj(&root.join("examples/fox_pose.obj")).expect("example fox");
    let handles = HandleFile::read(&root.join("examples/lift_front_left_foot.json")).expect("example handles");
    let deformer = Deformer::new(nsdp::load_model(None).expect("the embedded model (models/default.safetensors)"));
    let refine = Refine::of_model(deformer.model()).expect("nsdp.refine");
    let Refine::Arap { lambda, iterations, .. } = refine else { panic!("the default model refines with ARAP") };
    let mut group = c.benchmark_group("refine");
    for threads in [1, 2] {
        let pool = pool(threads);
        let canonical =
            pool.install(|| deformer.canonicalize(mesh.clone(), &Options::default()).expect("canonicalize"));
        let input = deformer.forward_input(&canonical, &handles).expect("handles");
        let y = pool.install(|| deformer.deform_model_space(&input, canonical.canonical_vertices()));
        let targets = &input.handles.targets;
        let mask: Vec<bool> = targets.iter().map(Option::is_some).collect();
        let model_mesh = Mesh { vertices: canonical.to_model().apply_all(&mesh.vertices), faces: mesh.faces.clone() };
        let id = |name: &str| BenchmarkId::new(name, format!("threads{threads}"));
        group.bench_function(id("prefactor"), |b| {
            b.iter(|| {
                pool.install(|| {
                    let surface = Surface::new(black_box(&model_mesh));
                    Arap::new(&surface, &mask, lambda).expect("factorise").free_nodes()
                })
            })
        });
        let surface = Surface::new(&model_mesh);
        let arap = Arap::new(&surface, &mask, lambda).expect("factorise");
        for n in [1, iterations] {
            group.bench_function(id(&format!("solve_{n}")), |b| {
                b.iter(|| pool.install(|| arap.solve(black_box(targets), Some(&y), n).expect("solve")))
            });
        }
        for (name, r) in [("deform_network", Refine::None), ("deform_refined", refine)] {
            group.bench_function(id(name), |b| {
                b.iter(|| pool.install(|| deformer.deform_refined(black_box(&canonical), &handles, r).expect("deform")))
            });
        }
    }
    group.finish();
}

criterion_group! { name = benches; config = common::criterion(); targets = refine }
criterion_main!(benches);
