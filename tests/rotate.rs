//! Rotating handles (SPEC 5 `rotate`) through the refinement and the ARAP baseline (SPEC 8), and the fox's
//! head turned by one rotating handle (`examples/turn_head_rotate.json`).

mod common;

use std::path::{Path, PathBuf};

use common::golden_path;
use nsdp::handles::HandleFile;
use nsdp::pipeline::{deform_geometric, Deformer, Options};
use nsdp::refine::{Baseline, Energy, Refine};
use nsdp::Mesh;
use nsdp_geom::{Arap, Point3, Surface};

fn example(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("examples").join(name)
}

fn fox() -> Mesh {
    Mesh::read_obj(&example("fox_pose.obj")).unwrap()
}

fn handles(doc: serde_json::Value) -> HandleFile {
    HandleFile::parse(&doc.to_string()).unwrap()
}

/// `degrees` about the unit `axis` through `pivot`, f64 (Rodrigues), as the test's own reference.
fn rotated(p: Point3, axis: [f64; 3], degrees: f64, pivot: [f64; 3]) -> [f64; 3] {
    let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    let k = axis.map(|c| c / n);
    let v = [0, 1, 2].map(|c| p[c] as f64 - pivot[c]);
    let (s, c) = degrees.to_radians().sin_cos();
    let kxv = [k[1] * v[2] - k[2] * v[1], k[2] * v[0] - k[0] * v[2], k[0] * v[1] - k[1] * v[0]];
    let kv = k[0] * v[0] + k[1] * v[1] + k[2] * v[2];
    [0, 1, 2].map(|i| v[i] * c + kxv[i] * s + k[i] * kv * (1.0 - c) + pivot[i])
}

fn max_distance(a: &[Point3], b: &[[f64; 3]]) -> f64 {
    a.iter().zip(b).map(|(p, q)| (0..3).map(|c| (p[c] as f64 - q[c]).powi(2)).sum::<f64>().sqrt()).fold(0.0, f64::max)
}

const AXIS: [f64; 3] = [0.3, -0.2, 1.0];
const PIVOT: [f64; 3] = [0.05, -0.2, 0.3];

/// Every 9th vertex of the fox turned 75° about one pivot: what a rigid turn of the whole fox asks for.
fn every_ninth_turned() -> HandleFile {
    let vertices: Vec<usize> = (0..fox().vertices.len()).step_by(9).collect();
    handles(serde_json::json!({ "handles": [
        { "vertices": vertices, "rotate": { "axis": AXIS, "degrees": 75.0, "pivot": PIVOT } } ] }))
}

#[test]
fn turning_every_handle_about_one_pivot_gives_the_rigidly_turned_mesh() {
    let mesh = fox();
    let rigid: Vec<[f64; 3]> = mesh.vertices.iter().map(|&p| rotated(p, AXIS, 75.0, PIVOT)).collect();
    let h = every_ninth_turned();
    // The ARAP baseline from the rest pose.
    let arap =
        deform_geometric(&mesh, &h, &Options::default(), Baseline::Arap { iterations: 400, energy: Energy::Spokes })
            .unwrap();
    let e = max_distance(&arap.vertices, &rigid);
    assert!(e < 1e-5, "ARAP baseline: {e}");
    // The refinement of a network prediction (the small test model's, far from rigid).
    let d = Deformer::new(nsdp::load_model(Some(&golden_path("small.model.safetensors"))).unwrap());
    let canonical = d.canonicalize(mesh.clone(), &Options::default()).unwrap();
    let refined = d
        .deform_refined(&canonical, &h, Refine::Arap { lambda: 0.0, iterations: 400, energy: Energy::Spokes })
        .unwrap();
    let e = max_distance(&refined.vertices, &rigid);
    assert!(e < 1e-5, "refinement: {e}");
}

#[test]
fn zero_degrees_is_no_rotation_and_a_whole_turn_is_zero() {
    let mesh = fox();
    let entry = |rotate: Option<f64>| {
        let mut e = serde_json::json!({ "region": "head", "offset": [0.0, 0.02, 0.05] });
        if let Some(d) = rotate {
            e["rotate"] = serde_json::json!({ "axis": [0, 0, 1], "degrees": d });
        }
        handles(serde_json::json!({ "handles": [e, { "region": "feet" }] }))
    };
    let run = |h: &HandleFile| {
        deform_geometric(&mesh, h, &Options::default(), Baseline::Arap { iterations: 5, energy: Energy::Spokes })
    };
    let plain = run(&entry(None)).unwrap().vertices;
    for d in [0.0, 360.0, -360.0] {
        assert_eq!(run(&entry(Some(d))).unwrap().vertices, plain, "{d}°");
    }
    assert_ne!(run(&entry(Some(1.0))).unwrap().vertices, plain);
}

#[test]
fn rotation_seeds_only_start_the_fit() {
    // Every rotating handle vertex gets its R as a seed; the fit still runs from there, so a solve that has
    // converged is the same with or without seeds. Seeds of the wrong length are refused.
    let mesh = fox();
    let options = Options::default();
    let to_model = options.to_model(&mesh);
    let model = Mesh { vertices: to_model.apply_all(&mesh.vertices), faces: mesh.faces.clone() };
    let resolved = every_ninth_turned().resolve(&mesh, &to_model).unwrap();
    let surface = Surface::new(&model);
    let mask: Vec<bool> = resolved.targets.iter().map(Option::is_some).collect();
    let arap = Arap::new(&surface, &mask, 0.0).unwrap();
    let seeds = resolved.rotation_seeds();
    assert_eq!(seeds.iter().filter(|s| s.is_some()).count(), mask.iter().filter(|&&m| m).count());
    let seeded = arap.solve_with_rotations(&resolved.targets, None, 300, &seeds).unwrap();
    let cold = arap.solve(&resolved.targets, None, 300).unwrap();
    let cold: Vec<[f64; 3]> = cold.iter().map(|p| p.map(f64::from)).collect();
    assert!(max_distance(&seeded, &cold) < 1e-5, "{}", max_distance(&seeded, &cold));
    assert!(arap.solve_with_rotations(&resolved.targets, None, 1, &seeds[1..]).is_err());
}

/// The fox's faces' unit normals.
fn normals(vertices: &[Point3], faces: &[[u32; 3]]) -> Vec<[f64; 3]> {
    faces
        .iter()
        .map(|f| {
            let p = f.map(|i| vertices[i as usize].map(f64::from));
            let (a, b) = ([0, 1, 2].map(|c| p[1][c] - p[0][c]), [0, 1, 2].map(|c| p[2][c] - p[0][c]));
            let n = [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
            let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-30);
            n.map(|c| c / l)
        })
        .collect()
}

/// The example's head turn at `degrees` (its handle file with the angle replaced) and its head entry.
fn head_turn(degrees: f64) -> (serde_json::Value, Vec<usize>, [f64; 3]) {
    let mut doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(example("turn_head_rotate.json")).unwrap()).unwrap();
    doc["handles"][0]["rotate"]["degrees"] = degrees.into();
    let head: Vec<usize> =
        doc["handles"][0]["vertices"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as usize).collect();
    let pivot = doc["handles"][0]["rotate"]["pivot"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap());
    let pivot: Vec<f64> = pivot.collect();
    (doc, head, [pivot[0], pivot[1], pivot[2]])
}

/// The same turn imitated by translations: the head cut in three slabs along y, each moved by where the turn
/// takes its centroid.
fn imitated(doc: &serde_json::Value, head: &[usize], degrees: f64, pivot: [f64; 3], mesh: &Mesh) -> HandleFile {
    let mut sorted = head.to_vec();
    sorted.sort_by(|&a, &b| mesh.vertices[a][1].total_cmp(&mesh.vertices[b][1]));
    let mut entries: Vec<serde_json::Value> = sorted
        .chunks(sorted.len().div_ceil(3))
        .map(|slab| {
            let c =
                [0, 1, 2].map(|k| slab.iter().map(|&v| mesh.vertices[v][k] as f64).sum::<f64>() / slab.len() as f64);
            let to = rotated(c.map(|x| x as f32), [0.0, 0.0, 1.0], degrees, pivot);
            let offset = [0, 1, 2].map(|k| to[k] - c[k]);
            serde_json::json!({ "vertices": slab, "offset": offset })
        })
        .collect();
    entries.extend(doc["handles"].as_array().unwrap()[1..].iter().cloned());
    handles(serde_json::json!({ "handles": entries }))
}

struct TurnQuality {
    /// Largest distance of a head vertex from the rigidly turned source (mesh units).
    head_error: f64,
    /// Faces whose normal is more than 90° from the source's.
    folded: usize,
    /// FNC against the source with its head turned rigidly (the pose asked for).
    fnc: f64,
}

fn quality(mesh: &Mesh, out: &[Point3], head: &[usize], degrees: f64, pivot: [f64; 3]) -> TurnQuality {
    let turned: Vec<[f64; 3]> =
        head.iter().map(|&v| rotated(mesh.vertices[v], [0.0, 0.0, 1.0], degrees, pivot)).collect();
    let head_out: Vec<Point3> = head.iter().map(|&v| out[v]).collect();
    let (source, output) = (normals(&mesh.vertices, &mesh.faces), normals(out, &mesh.faces));
    let mut reference = mesh.vertices.clone();
    for &v in head {
        reference[v] = rotated(mesh.vertices[v], [0.0, 0.0, 1.0], degrees, pivot).map(|c| c as f32);
    }
    let wanted = normals(&reference, &mesh.faces);
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let folded = source.iter().zip(&output).filter(|(s, o)| dot(**s, **o) < 0.0).count();
    let fnc = wanted.iter().zip(&output).map(|(w, o)| dot(*w, *o).abs()).sum::<f64>() / mesh.faces.len() as f64;
    TurnQuality { head_error: max_distance(&head_out, &turned), folded, fnc }
}

fn embedded() -> Option<Deformer> {
    if nsdp::EMBEDDED_MODEL.is_none() {
        eprintln!("skipped: this build has no embedded model (models/default.safetensors)");
        return None;
    }
    Some(Deformer::new(nsdp::load_model(None).unwrap()))
}

#[test]
fn one_rotating_handle_turns_the_fox_head_60_degrees_cleanly() {
    let Some(d) = embedded() else { return };
    let mesh = fox();
    let canonical = d.canonicalize(mesh.clone(), &Options::default()).unwrap();
    let (doc, head, pivot) = head_turn(60.0);
    let h = handles(doc);
    let refine = Refine::of_model(d.model()).unwrap();
    let out = d.deform_refined(&canonical, &h, refine).unwrap().vertices;
    let q = quality(&mesh, &out, &head, 60.0, pivot);
    eprintln!("60°: head error {:.2e}, {} folded faces, FNC {:.4}", q.head_error, q.folded, q.fnc);
    assert!(q.head_error < 1e-5, "the head is not rigid: {}", q.head_error);
    assert_eq!(q.folded, 0, "faces turned more than 90° from the source's");
}

#[test]
fn a_rotating_head_beats_translations_imitating_the_turn() {
    let Some(d) = embedded() else { return };
    let mesh = fox();
    let canonical = d.canonicalize(mesh.clone(), &Options::default()).unwrap();
    let refine = Refine::of_model(d.model()).unwrap();
    for degrees in [60.0, 90.0] {
        let (doc, head, pivot) = head_turn(degrees);
        let translations = imitated(&doc, &head, degrees, pivot, &mesh);
        let rotation = d.deform_refined(&canonical, &handles(doc), refine).unwrap().vertices;
        let imitation = d.deform_refined(&canonical, &translations, refine).unwrap().vertices;
        let (r, t) =
            (quality(&mesh, &rotation, &head, degrees, pivot), quality(&mesh, &imitation, &head, degrees, pivot));
        eprintln!(
            "{degrees}°: rotation head error {:.2e}, {} folded, FNC {:.4}; translations {:.2e}, {} folded, FNC {:.4}",
            r.head_error, r.folded, r.fnc, t.head_error, t.folded, t.fnc
        );
        assert!(r.head_error < 1e-5, "{degrees}°: head error {}", r.head_error);
        assert!(r.fnc > t.fnc && r.folded < t.folded, "{degrees}°");
    }
}

#[test]
fn bad_rotations_exit_2_with_one_line_and_write_nothing() {
    let dir = common::temp_dir("rotate-cli");
    let out = dir.join("out.obj");
    let mesh = example("fox_pose.obj");
    for (rotate, says) in [
        (serde_json::json!({ "axis": [0, 0, 0], "degrees": 30 }), "handles[0].rotate.axis: must not be zero"),
        (
            serde_json::json!({ "axis": [0, 0, 1], "degrees": "30" }),
            "handles[0].rotate.degrees: must be a finite number",
        ),
        (serde_json::json!({ "axis": [0, 0, 1] }), "handles[0].rotate: missing key \"degrees\""),
    ] {
        let file = dir.join("h.json");
        let doc = serde_json::json!({ "handles": [ { "region": "head", "rotate": rotate }, { "region": "feet" } ] });
        std::fs::write(&file, doc.to_string()).unwrap();
        let run = common::nsdp(&[
            "deform",
            "--mesh",
            mesh.to_str().unwrap(),
            "--handles",
            file.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--method",
            "arap",
        ]);
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert_eq!(run.status.code(), Some(2), "{stderr}");
        assert!(stderr.contains(says) && stderr.trim_end().lines().count() == 1, "{stderr}");
        assert!(!out.exists());
    }
}
