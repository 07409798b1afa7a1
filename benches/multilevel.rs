//! The refined default's global step on a large mesh, direct (sparse Cholesky) against multilevel (issue 28):
//! one network prediction, then the model's refinement with each solver (`Solver::Direct` / `Multilevel`,
//! whatever the size), timed, with the multilevel output's max / mean distance from the direct one (model
//! units) and its conjugate-gradient iterations.
//!
//! `python3 benches/dense_mesh.py --vertices 100002 --out target/dense100k`, then
//! `cargo bench --bench multilevel -- target/dense100k/dense.obj target/dense100k/handles.json [--no-direct]`
//! (`--no-direct`: the multilevel solve alone, for meshes whose factor does not fit in memory; `--model PATH`:
//! that model file and its refinement instead of the embedded one).

use std::path::Path;
use std::time::Instant;

use nsdp::handles::HandleFile;
use nsdp::pipeline::{Deformer, Options};
use nsdp::refine::{self, Refine};
use nsdp::Mesh;
use nsdp_geom::{Arap, ArapOptions, Solver};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let model = args.iter().position(|a| a == "--model").map(|k| args.get(k + 1).expect("--model PATH").clone());
    let files: Vec<&String> = args.iter().filter(|a| !a.starts_with("--") && Some(*a) != model.as_ref()).collect();
    let [mesh, handles] = files[..] else {
        eprintln!("usage: multilevel MESH.obj HANDLES.json [--no-direct] [--model PATH]");
        std::process::exit(2);
    };
    let direct = !args.iter().any(|a| a == "--no-direct");
    let mesh = Mesh::read_obj(Path::new(mesh)).expect("mesh");
    let handles = HandleFile::read(Path::new(handles)).expect("handles");
    let deformer = Deformer::new(nsdp::load_model(model.as_deref().map(Path::new)).expect("the model"));
    let Refine::Arap { lambda, iterations, energy } = Refine::of_model(deformer.model()).expect("nsdp.refine") else {
        panic!("the default model refines with ARAP")
    };
    let faces = mesh.faces.clone();
    let canonical = deformer.canonicalize(mesh, &Options::default()).expect("canonicalize");
    let (vertex_handles, y) = deformer.predict(&canonical, &handles).expect("handles");
    let model_mesh = Mesh { vertices: canonical.to_model().apply_all(&canonical.source().vertices), faces };
    let surface = refine::surface(&model_mesh, Refine::Arap { lambda, iterations, energy });
    let mask = refine::handle_mask(&vertex_handles);
    let mut outputs = Vec::new();
    for solver in [Solver::Direct, Solver::Multilevel].into_iter().filter(|&s| direct || s == Solver::Multilevel) {
        let t = Instant::now();
        let arap = Arap::with_options(&surface, &mask, lambda, ArapOptions { energy, solver }).expect("prepare");
        let prepared = t.elapsed().as_secs_f64();
        let out = refine::arap_solve(&arap, &vertex_handles, Some(&y), iterations).expect("solve");
        let total = t.elapsed().as_secs_f64();
        let stats =
            arap.multilevel_stats().map(|(d, it)| format!(", {d} levels, {it} CG iterations")).unwrap_or_default();
        println!(
            "{solver:?}: {} free nodes, prepare {prepared:.2} s, {iterations} iterations {:.2} s{stats}",
            arap.free_nodes(),
            total - prepared
        );
        outputs.push(out);
    }
    if let [a, b] = &outputs[..] {
        let d: Vec<f64> = a
            .iter()
            .zip(b)
            .map(|(p, q)| (0..3).map(|c| (p[c] as f64 - q[c] as f64).powi(2)).sum::<f64>().sqrt())
            .collect();
        let max = d.iter().cloned().fold(0.0, f64::max);
        println!(
            "multilevel - direct: max {max:.2e}, mean {:.2e} (model units)",
            d.iter().sum::<f64>() / d.len() as f64
        );
    }
}
