//! Meshes without a surface (every face degenerate) are bad input everywhere: `deform` (network and
//! baselines), `animate`, a `batch` job, `serve --mesh` and an upload to the server's API each refuse them with
//! one line, exit 2 (400 for the server) and no output; a partly degenerate mesh, and one whose only real
//! triangle is tiny beside its degenerate faces, still deform.

mod common;

use std::path::{Path, PathBuf};

use common::{nsdp, small_model, temp_dir};
use nsdp::pipeline::Deformer;
use nsdp::serve::{Api, Config};
use nsdp::Mesh;

/// The meshes of issue 29: ten faces at one point, and one collinear triangle.
const POINT: &str =
    "v 1 2 3\nf 1 1 1\nf 1 1 1\nf 1 1 1\nf 1 1 1\nf 1 1 1\nf 1 1 1\nf 1 1 1\nf 1 1 1\nf 1 1 1\nf 1 1 1\n";
const LINE: &str = "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n";
/// Degenerate faces 100 long and one real triangle 0.01 across.
const TINY: &str = "v 0 0 0\nv 0.01 0 0\nv 0 0.01 0\nv 100 0 0\nv 50 0 0\nf 1 4 5\nf 4 4 4\nf 1 2 3\n";
const HANDLES: &str = r#"{"handles": [{"vertices": [0], "offset": [0, 0, 0.001]}]}"#;

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `args` fail with exit 2 and one line naming `mesh` and saying it has no surface, and `out` is not written.
fn refused(args: &[&str], mesh: &Path, out: &Path) {
    let run = nsdp(args);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(2), "{args:?}: {stderr}");
    assert_eq!(stderr.trim_end().lines().count(), 1, "{args:?}: not one line: {stderr}");
    assert!(stderr.contains(&format!("{}: the mesh has no surface", mesh.display())), "{args:?}: {stderr}");
    assert!(!out.exists(), "{args:?} wrote {}", out.display());
}

#[test]
fn deform_and_animate_refuse_a_mesh_without_surface() {
    let dir = temp_dir("no-surface");
    let handles = write(&dir, "h.json", HANDLES);
    let keys = write(&dir, "k.json", r#"{"keys": [{"time": 0, "handles": [{"vertices": [0]}]}]}"#);
    let model = small_model();
    for (name, text) in [("point.obj", POINT), ("line.obj", LINE)] {
        let mesh = write(&dir, name, text);
        let out = dir.join("out.obj");
        let deform = ["deform", "--mesh", s(&mesh), "--handles", s(&handles), "-o", s(&out), "--model", &model];
        refused(&deform, &mesh, &out);
        for method in ["arap", "harmonic"] {
            let baseline = ["deform", "--mesh", s(&mesh), "--handles", s(&handles), "-o", s(&out), "--method", method];
            refused(&baseline, &mesh, &out);
        }
        let glb = dir.join("anim.glb");
        refused(&["animate", "--mesh", s(&mesh), "--keys", s(&keys), "-o", s(&glb), "--model", &model], &mesh, &glb);
    }
    let leftovers: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(leftovers.len(), 4, "only the inputs remain: {leftovers:?}");
}

#[test]
fn a_batch_job_on_a_mesh_without_surface_fails_with_its_reason() {
    let dir = temp_dir("no-surface-batch");
    write(&dir, "h.json", HANDLES);
    write(&dir, "line.obj", LINE);
    write(&dir, "tiny.obj", TINY);
    let manifest = write(
        &dir,
        "jobs.jsonl",
        "{\"mesh\": \"line.obj\", \"handles\": \"h.json\", \"output\": \"line_out.obj\"}\n\
         {\"mesh\": \"tiny.obj\", \"handles\": \"h.json\", \"output\": \"tiny_out.obj\", \"method\": \"arap\"}\n",
    );
    let run = nsdp(&["batch", "--manifest", s(&manifest), "--model", &small_model(), "-q"]);
    assert_eq!(run.status.code(), Some(2), "{}", String::from_utf8_lossy(&run.stderr));
    let results: Vec<serde_json::Value> =
        String::from_utf8_lossy(&run.stdout).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let job = |n: u64| results.iter().find(|r| r["job"] == n).expect("a result line per job");
    assert_eq!(job(0)["status"], "failed");
    assert!(job(0)["error"].as_str().unwrap().contains("line.obj: the mesh has no surface"), "{:?}", job(0));
    assert_eq!(job(1)["status"], "ok", "{:?}", job(1));
    assert!(!dir.join("line_out.obj").exists() && dir.join("tiny_out.obj").exists());
}

#[test]
fn partly_degenerate_meshes_and_one_tiny_real_triangle_still_deform() {
    let dir = temp_dir("some-surface");
    let handles = write(&dir, "h.json", HANDLES);
    // A triangle with a degenerate face beside it, and the tiny triangle among long degenerate faces.
    let partly = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nf 1 2 3\nf 1 2 4\nf 3 3 3\n";
    for (name, text) in [("partly.obj", partly), ("tiny.obj", TINY)] {
        let mesh = write(&dir, name, text);
        let out = dir.join(format!("out_{name}"));
        let run = nsdp(&[
            "deform",
            "--mesh",
            s(&mesh),
            "--handles",
            s(&handles),
            "-o",
            s(&out),
            "--model",
            &small_model(),
            "-q",
        ]);
        assert_eq!(run.status.code(), Some(0), "{name}: {}", String::from_utf8_lossy(&run.stderr));
        let (back, _) = nsdp::read_mesh(&out).unwrap();
        assert_eq!(back.faces.len(), text.matches("\nf ").count(), "{name}");
        assert!(back.vertices.iter().flatten().all(|c| c.is_finite()), "{name}");
    }
}

#[test]
fn serve_refuses_a_mesh_without_surface() {
    let dir = temp_dir("no-surface-serve");
    let line = write(&dir, "line.obj", LINE);
    let model = small_model();
    let run = nsdp(&["serve", "--mesh", s(&line), "--model", &model, "--port", "0"]);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(2), "{stderr}");
    assert!(stderr.trim_end().lines().count() == 1 && stderr.contains("line.obj: the mesh has no surface"), "{stderr}");

    let deformer = Deformer::new(nsdp::load_model(Some(model.as_ref())).unwrap());
    let api = Api::new(deformer, Config::new(nsdp::refine::Refine::None));
    let ply = nsdp::encode_plain(nsdp::Format::Ply, &Mesh::parse_obj(POINT).unwrap());
    for body in [POINT.as_bytes(), LINE.as_bytes(), &ply] {
        let reply = api.handle("POST", "/api/mesh", body);
        let text = String::from_utf8_lossy(reply.body());
        assert_eq!(reply.status(), 400, "{text}");
        assert!(text.contains("the mesh has no surface"), "{text}");
    }
    let reply = api.handle("POST", "/api/mesh", TINY.as_bytes());
    assert_eq!(reply.status(), 200, "{}", String::from_utf8_lossy(reply.body()));
}
