//! The refinement and the geometric baselines (SPEC 8) on the meshes users have: seams, degenerate faces,
//! duplicate and isolated vertices, several components, components without a handle, no free vertex.

mod common;

use std::path::Path;

use common::golden_path;
use nsdp::handles::HandleFile;
use nsdp::pipeline::{deform_geometric, CloudSource, Deformation, Deformer, Options};
use nsdp::refine::{Baseline, Energy, Refine};
use nsdp::Mesh;
use nsdp_geom::Point3;

const REFINE: Refine = Refine::Arap { lambda: 0.01, iterations: 5, energy: Energy::Spokes };
const ARAP: Baseline = Baseline::Arap { iterations: 20, energy: Energy::Spokes };

fn fox() -> Mesh {
    Mesh::read_obj(&Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/fox_pose.obj")).unwrap()
}

fn deformer() -> Deformer {
    Deformer::new(nsdp::load_model(Some(&golden_path("small.model.safetensors"))).unwrap())
}

/// The first 40 vertices lifted by 5 cm, vertex 3000 pinned.
fn lift() -> HandleFile {
    let doc = serde_json::json!({ "handles": [
        { "vertices": (0..40).collect::<Vec<_>>(), "offset": [0.0, 0.0, 0.05] }, { "vertices": [3000] } ] });
    HandleFile::parse(&doc.to_string()).unwrap()
}

fn refined(mesh: &Mesh, handles: &HandleFile) -> Deformation {
    let d = deformer();
    let canonical = d.canonicalize(mesh.clone(), &Options::default()).unwrap();
    d.deform_refined(&canonical, handles, REFINE).unwrap()
}

fn distance(a: Point3, b: Point3) -> f32 {
    nsdp_geom::squared_distance(a, b).sqrt()
}

fn assert_finite_and_handles_on_target(d: &Deformation, mesh: &Mesh, what: &str) {
    assert!(d.vertices.iter().flatten().all(|c| c.is_finite()), "{what}: non-finite output");
    assert_eq!(d.vertices.len(), mesh.vertices.len(), "{what}: vertex count");
    assert!(d.after.max < 1e-5, "{what}: handles miss by {:?}", d.after);
}

#[test]
fn refinement_and_baselines_put_the_handles_on_their_targets() {
    let mesh = fox();
    let handles = lift();
    let d = refined(&mesh, &handles);
    assert!(d.before.max > 1e-3, "the small random model misses: {:?}", d.before);
    assert_finite_and_handles_on_target(&d, &mesh, "refine");
    for baseline in [ARAP, Baseline::Harmonic] {
        let g = deform_geometric(&mesh, &handles, &Options::default(), baseline).unwrap();
        assert_finite_and_handles_on_target(&g, &mesh, &format!("{baseline:?}"));
        // The lifted region moves, the far end of the body barely.
        assert!(distance(g.vertices[5000], mesh.vertices[5000]) < 0.05, "{baseline:?}");
    }
}

#[test]
fn a_zero_area_face_changes_nothing_else() {
    let mut mesh = fox();
    let clean = deform_geometric(&mesh, &lift(), &Options::default(), ARAP).unwrap();
    // A face of zero area through a new copy of vertex 10 (welded to it: a repeated node), and a face that
    // repeats an index.
    mesh.vertices.push(mesh.vertices[10]);
    let m = (mesh.vertices.len() - 1) as u32;
    mesh.faces.push([10, m, 11]);
    mesh.faces.push([12, 12, 13]);
    let d = refined(&mesh, &lift());
    assert_finite_and_handles_on_target(&d, &mesh, "refine with zero-area faces");
    let g = deform_geometric(&mesh, &lift(), &Options::default(), ARAP).unwrap();
    assert_finite_and_handles_on_target(&g, &mesh, "arap with zero-area faces");
    assert_eq!(g.vertices[m as usize], g.vertices[10], "the copy moves with its twin");
    let worst = (0..clean.vertices.len()).map(|i| distance(clean.vertices[i], g.vertices[i])).fold(0.0, f32::max);
    assert!(worst < 1e-5, "{worst}");
}

/// The fox with a seam: the faces around vertex 2000 use copies of their vertices (as a UV seam writes them).
fn seamed(mesh: &Mesh) -> (Mesh, Vec<usize>) {
    let mut seamed = mesh.clone();
    let mut copies = Vec::new();
    for f in seamed.faces.iter_mut().filter(|f| f.contains(&2000)) {
        for v in f.iter_mut() {
            seamed.vertices.push(mesh.vertices[*v as usize]);
            copies.push(*v as usize);
            *v = (seamed.vertices.len() - 1) as u32;
        }
    }
    (seamed, copies)
}

#[test]
fn seams_and_duplicate_vertices_deform_as_the_welded_mesh() {
    let mesh = fox();
    let (seamed, copies) = seamed(&mesh);
    let handles = lift();
    for (what, plain, split) in [
        ("refine", refined(&mesh, &handles), refined(&seamed, &handles)),
        (
            "arap",
            deform_geometric(&mesh, &handles, &Options::default(), ARAP).unwrap(),
            deform_geometric(&seamed, &handles, &Options::default(), ARAP).unwrap(),
        ),
    ] {
        let n = mesh.vertices.len();
        let worst = (0..n).map(|i| distance(plain.vertices[i], split.vertices[i])).fold(0.0, f32::max);
        assert!(worst < 1e-5, "{what}: seam changes the deformation by {worst}");
        for (k, &original) in copies.iter().enumerate() {
            assert_eq!(split.vertices[n + k], split.vertices[original], "{what}: copy {k} left its twin");
        }
    }
}

#[test]
fn a_seam_copy_is_its_vertex_for_handles_and_the_vertex_cloud() {
    let mesh = fox();
    let (seamed, copies) = seamed(&mesh);
    let n = mesh.vertices.len();
    let handles_on = |v: usize| {
        let doc = serde_json::json!({ "handles": [
            { "vertices": [v], "offset": [0.0, 0.0, 0.05] }, { "vertices": [3000] } ] });
        HandleFile::parse(&doc.to_string()).unwrap()
    };
    // The handle names a copy (index ≥ n) in the seamed mesh and its original in the plain one.
    let (copy, original) = (n, copies[0]);
    let options = Options { points: Some(CloudSource::Vertices), ..Options::default() };
    let d = deformer();
    let plain = d.canonicalize(mesh.clone(), &options).unwrap();
    let split = d.canonicalize(seamed.clone(), &options).unwrap();
    assert_eq!(split.cloud_len(), plain.cloud_len(), "the vertex cloud holds each position once");
    let resolved = split.resolve(&handles_on(copy)).unwrap();
    let selected: Vec<usize> = (0..seamed.vertices.len()).filter(|&i| resolved.targets[i].is_some()).collect();
    let mut want: Vec<usize> = std::iter::once(original)
        .chain((0..copies.len()).filter(|&k| copies[k] == original).map(|k| n + k))
        .chain([3000])
        .collect();
    want.sort_unstable();
    assert_eq!(selected, want, "selecting a copy selects every vertex at its position");
    for refine in [Refine::None, REFINE] {
        let a = d.deform_refined(&plain, &handles_on(original), refine).unwrap();
        let b = d.deform_refined(&split, &handles_on(copy), refine).unwrap();
        let worst = (0..n).map(|i| distance(a.vertices[i], b.vertices[i])).fold(0.0, f32::max);
        assert!(worst < 1e-5, "{refine:?}: the seamed mesh deforms differently by {worst}");
        for (k, &v) in copies.iter().enumerate() {
            assert!(distance(b.vertices[n + k], b.vertices[v]) < 1e-6, "{refine:?}: copy {k} left its twin");
        }
    }
}

#[test]
fn isolated_vertices_and_components_without_handles_follow_the_rules() {
    let mut mesh = fox();
    let n = mesh.vertices.len() as u32;
    // An isolated vertex and a separate tetrahedron 3 m to the side, neither with a handle.
    mesh.vertices.push([0.0, 0.0, 2.0]);
    for p in [[3.0, 0.0, 0.0], [3.1, 0.0, 0.0], [3.0, 0.1, 0.0], [3.0, 0.0, 0.1]] {
        mesh.vertices.push(p);
    }
    let t = n + 1;
    mesh.faces.extend([[t, t + 2, t + 1], [t, t + 1, t + 3], [t, t + 3, t + 2], [t + 1, t + 2, t + 3]]);
    for baseline in [ARAP, Baseline::Harmonic] {
        let g = deform_geometric(&mesh, &lift(), &Options::default(), baseline).unwrap();
        assert_finite_and_handles_on_target(&g, &mesh, &format!("{baseline:?}"));
        for v in n as usize..mesh.vertices.len() {
            assert!(distance(g.vertices[v], mesh.vertices[v]) < 1e-5, "{baseline:?}: vertex {v} moved");
        }
    }
    // Refinement: what nothing anchors but the network follows it (the data term anchors the tetrahedron).
    let d = deformer();
    let canonical = d.canonicalize(mesh.clone(), &Options::default()).unwrap();
    let network = d.deform_refined(&canonical, &lift(), Refine::None).unwrap();
    let refined = d.deform_refined(&canonical, &lift(), REFINE).unwrap();
    assert_finite_and_handles_on_target(&refined, &mesh, "refine");
    assert_eq!(refined.vertices[n as usize], network.vertices[n as usize], "the isolated vertex follows the network");
    // ARAP's term is translation-free, so a component without a handle keeps the mean of its prediction.
    let mean = |v: &[Point3]| [0, 1, 2].map(|c| v[t as usize..].iter().map(|p| p[c]).sum::<f32>() / 4.0);
    let (a, b) = (mean(&refined.vertices), mean(&network.vertices));
    assert!(distance(a, b) < 1e-5, "the tetrahedron's mean {a:?}, the network's {b:?}");
    assert!(distance(refined.vertices[t as usize], mesh.vertices[t as usize]) > 1e-3, "it follows the network");
}

#[test]
fn every_vertex_a_handle_gives_the_targets() {
    let mesh = fox();
    let doc = serde_json::json!({ "handles": [
        { "vertices": (0..mesh.vertices.len()).collect::<Vec<_>>(), "offset": [0.01, 0.0, 0.02] } ] });
    let handles = HandleFile::parse(&doc.to_string()).unwrap();
    let expected: Vec<Point3> = mesh.vertices.iter().map(|p| [p[0] + 0.01, p[1], p[2] + 0.02]).collect();
    let d = refined(&mesh, &handles);
    let g = deform_geometric(&mesh, &handles, &Options::default(), ARAP).unwrap();
    for out in [&d.vertices, &g.vertices] {
        let worst = out.iter().zip(&expected).map(|(a, b)| distance(*a, *b)).fold(0.0, f32::max);
        assert!(worst < 1e-5, "{worst}");
    }
}

#[test]
fn baselines_with_handles_at_rest_return_the_source() {
    let mesh = fox();
    let doc = serde_json::json!({ "handles": [{ "region": "feet" }, { "region": "head" }] });
    let handles = HandleFile::parse(&doc.to_string()).unwrap();
    for baseline in [ARAP, Baseline::Harmonic] {
        let g = deform_geometric(&mesh, &handles, &Options::default(), baseline).unwrap();
        let worst = g.vertices.iter().zip(&mesh.vertices).map(|(a, b)| distance(*a, *b)).fold(0.0, f32::max);
        assert!(worst < 1e-5, "{baseline:?}: {worst}");
    }
}

#[test]
fn rigid_motion_of_every_handle_and_prediction_is_kept_rigid() {
    // A rigid motion given as targets of a third of the vertices; with the network replaced by the exact
    // rigid prediction the refinement must return the rigid motion (handled in nsdp-geom's unit tests for
    // the solver itself); here the baseline, from the rest pose, converges to it.
    let mesh = fox();
    let (c, s) = (0.3f32.cos(), 0.3f32.sin());
    let rigid = |p: Point3| [c * p[0] - s * p[1] + 0.1, s * p[0] + c * p[1], p[2] + 0.05];
    let handles: Vec<serde_json::Value> = (0..mesh.vertices.len())
        .step_by(3)
        .map(|i| serde_json::json!({ "vertices": [i], "target": rigid(mesh.vertices[i]) }))
        .collect();
    let handles = HandleFile::parse(&serde_json::json!({ "handles": handles }).to_string()).unwrap();
    let g = deform_geometric(
        &mesh,
        &handles,
        &Options::default(),
        Baseline::Arap { iterations: 300, energy: Energy::Spokes },
    )
    .unwrap();
    let worst = g.vertices.iter().zip(&mesh.vertices).map(|(a, p)| distance(*a, rigid(*p))).fold(0.0, f32::max);
    assert!(worst < 1e-5, "{worst}");
}

#[test]
fn dense_handles_cap_the_forward_cloud_and_all_stay_constrained() {
    // 2,100 handle vertices against the small model's 512 samples: 512 of them are appended (SPEC 5), every
    // one of the 2,100 is a hard constraint of the refinement.
    let mesh = fox();
    let doc = serde_json::json!({ "handles": [
        { "vertices": (0..2000).collect::<Vec<_>>() },
        { "vertices": (2000..2100).collect::<Vec<_>>(), "offset": [0.0, 0.0, 0.05] } ] });
    let handles = HandleFile::parse(&doc.to_string()).unwrap();
    let d = deformer();
    let samples = d.model().config.encoder.npoints_per_layer[0];
    let canonical = d.canonicalize(mesh.clone(), &Options::default()).unwrap();
    let input = d.forward_input(&canonical, &handles).unwrap();
    assert_eq!(input.handles.count(), 2100);
    assert_eq!((input.cloud.points.len(), input.canonical.len()), (2 * samples, 2 * samples));
    assert_eq!(input.cloud.appended.len(), samples);
    let out = d.deform_refined(&canonical, &handles, REFINE).unwrap();
    assert_eq!(out.after.count, 2100);
    assert_finite_and_handles_on_target(&out, &mesh, "capped handles");
}
