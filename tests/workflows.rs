//! `nsdp animate`, `nsdp batch` and the mesh formats end to end: each agrees with `nsdp deform` on the same
//! input, bad input is exit 2 with nothing written.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::{nsdp, small_model, temp_dir};

fn fox() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/fox_pose.obj")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn ok(run: &Output) -> String {
    assert!(run.status.success(), "exit {:?}: {}", run.status.code(), String::from_utf8_lossy(&run.stderr));
    String::from_utf8_lossy(&run.stdout).into_owned()
}

fn bad(run: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(2), "{err}");
    assert!(err.contains(needle), "stderr {err:?} lacks {needle:?}");
}

/// `{"region": "head", "offset": [0, dy, dz]}` and pinned feet: one key's handles.
fn head_handles(dy: f64, dz: f64) -> serde_json::Value {
    serde_json::json!([ { "region": "head", "offset": [0.0, dy, dz] }, { "region": "feet" } ])
}

fn deform(mesh: &Path, handles: &Path, out: &Path, extra: &[&str]) -> Output {
    let model = small_model();
    let mut args = vec!["deform", "--mesh", s(mesh), "--handles", s(handles), "-o", s(out), "--model", &model, "-q"];
    args.extend_from_slice(extra);
    nsdp(&args)
}

#[test]
fn animate_frames_at_the_keys_are_the_keys_deformations() {
    let dir = temp_dir("animate");
    let keys = dir.join("keys.json");
    let doc = serde_json::json!({ "fps": 4, "keys": [
        { "time": 0.0, "handles": head_handles(0.0, 0.0) },
        { "time": 0.5, "handles": head_handles(-0.05, 0.05) },
        { "time": 1.0, "handles": head_handles(0.0, 0.08) } ] });
    std::fs::write(&keys, doc.to_string()).unwrap();
    let frames = dir.join("frames");
    let model = small_model();
    ok(&nsdp(&["animate", "--mesh", s(&fox()), "--keys", s(&keys), "-o", s(&frames), "--model", &model, "-q"]));
    let mut names: Vec<String> =
        std::fs::read_dir(&frames).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    assert_eq!(names, (0..5).map(|i| format!("frame_{i:04}.obj")).collect::<Vec<_>>());
    // Frames 0, 2 and 4 sit on the keys: each is what `deform` makes of that key's handles, byte for byte.
    for (frame, key) in [(0, 0), (2, 1), (4, 2)] {
        let handles = dir.join(format!("key{key}.json"));
        std::fs::write(&handles, serde_json::json!({ "handles": doc["keys"][key]["handles"] }).to_string()).unwrap();
        let out = dir.join(format!("key{key}.obj"));
        ok(&deform(&fox(), &handles, &out, &[]));
        let want = std::fs::read(&out).unwrap();
        let got = std::fs::read(frames.join(format!("frame_{frame:04}.obj"))).unwrap();
        assert!(got == want, "frame {frame} differs from deform with key {key}");
    }
    let (f1, f2) =
        (std::fs::read(frames.join("frame_0001.obj")).unwrap(), std::fs::read(frames.join("frame_0002.obj")));
    assert!(f1 != f2.unwrap(), "in-between frames move");

    // The same animation as a GLB: the source with one morph target per frame, played by a STEP animation.
    let glb = dir.join("anim.glb");
    ok(&nsdp(&["animate", "--mesh", s(&fox()), "--keys", s(&keys), "-o", s(&glb), "--model", &model, "-q"]));
    let bytes = std::fs::read(&glb).unwrap();
    assert_eq!(&bytes[..4], b"glTF");
    let json_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let doc: serde_json::Value = serde_json::from_slice(&bytes[20..20 + json_len]).unwrap();
    let primitive = &doc["meshes"][0]["primitives"][0];
    assert_eq!(primitive["targets"].as_array().unwrap().len(), 5, "one morph target per frame");
    assert_eq!(doc["animations"][0]["samplers"][0]["interpolation"], "STEP");
    let (base, _) = nsdp::read_mesh(&glb).unwrap();
    assert_eq!(base.faces, nsdp::read_mesh(&fox()).unwrap().0.faces, "the base is the source");
}

#[test]
fn animate_refuses_bad_keys_and_outputs_and_leaves_nothing() {
    let dir = temp_dir("animate-bad");
    let keys = dir.join("keys.json");
    let other = serde_json::json!([ { "region": "tail", "offset": [0.0, 0.0, 0.1] }, { "region": "feet" } ]);
    let doc = serde_json::json!({ "keys": [
        { "time": 0.0, "handles": head_handles(0.0, 0.0) }, { "time": 1.0, "handles": other } ] });
    std::fs::write(&keys, doc.to_string()).unwrap();
    let model = small_model();
    let frames = dir.join("frames");
    let run = nsdp(&["animate", "--mesh", s(&fox()), "--keys", s(&keys), "-o", s(&frames), "--model", &model]);
    bad(&run, "keys[1] selects other vertices than keys[0]");
    let good = serde_json::json!({ "keys": [{ "time": 0.0, "handles": head_handles(0.0, 0.0) }] });
    std::fs::write(&keys, good.to_string()).unwrap();
    let obj = dir.join("anim.obj");
    bad(&nsdp(&["animate", "--mesh", s(&fox()), "--keys", s(&keys), "-o", s(&obj), "--model", &model]), "not .obj");
    let leftovers: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(leftovers.len(), 1, "only the keys remain: {leftovers:?}");
}

#[test]
fn batch_runs_like_deform_resumes_and_shards() {
    let dir = temp_dir("batch");
    std::fs::copy(fox(), dir.join("fox.obj")).unwrap();
    for (name, dz) in [("a", 0.05), ("b", 0.1)] {
        let doc = serde_json::json!({ "handles": head_handles(0.0, dz) });
        std::fs::write(dir.join(format!("{name}.json")), doc.to_string()).unwrap();
    }
    std::fs::create_dir(dir.join("out")).unwrap();
    let manifest = dir.join("jobs.jsonl");
    let lines = [
        r#"{"mesh": "fox.obj", "handles": "a.json", "output": "out/a.obj"}"#,
        r#"{"mesh": "fox.obj", "handles": "b.json", "output": "out/b_arap.obj", "method": "arap", "iterations": 5}"#,
        "",
        r#"{"mesh": "fox.obj", "handles": "b.json", "output": "out/b.obj", "refine": "none"}"#,
        r#"{"mesh": "fox.obj", "handles": "missing.json", "output": "out/m.obj"}"#,
    ];
    std::fs::write(&manifest, lines.join("\n")).unwrap();
    let model = small_model();
    let run = nsdp(&["batch", "--manifest", s(&manifest), "--model", &model, "-q"]);
    assert_eq!(run.status.code(), Some(2), "a failed job makes the batch fail");
    let results: Vec<serde_json::Value> =
        String::from_utf8_lossy(&run.stdout).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(results.len(), 4);
    let status = |job: u64| results.iter().find(|r| r["job"] == job).unwrap()["status"].as_str().unwrap().to_string();
    assert_eq!([status(0), status(1), status(2), status(3)], ["ok", "ok", "ok", "failed"]);
    // Each output is what `nsdp deform` writes for the same job.
    for (out, handles, extra) in [
        ("a.obj", "a.json", vec![]),
        ("b_arap.obj", "b.json", vec!["--method", "arap", "--iterations", "5"]),
        ("b.obj", "b.json", vec!["--refine", "none"]),
    ] {
        let want = dir.join(format!("want_{out}"));
        let fox = fox();
        let mut args: Vec<&str> = vec!["deform", "--mesh", s(&fox), "--handles"];
        let h = dir.join(handles);
        args.extend([s(&h), "-o", s(&want), "-q"]);
        if extra.first() != Some(&"--method") {
            args.extend(["--model", &model]);
        }
        args.extend(extra.iter());
        ok(&nsdp(&args));
        assert!(std::fs::read(&want).unwrap() == std::fs::read(dir.join("out").join(out)).unwrap(), "{out}");
    }
    // Resume: existing outputs are skipped; a removed one (a killed run) is made again.
    std::fs::remove_file(dir.join("out/b.obj")).unwrap();
    let again = nsdp(&["batch", "--manifest", s(&manifest), "--model", &model, "-q"]);
    let text = String::from_utf8_lossy(&again.stdout);
    assert_eq!(text.matches("\"skipped\"").count(), 2, "{text}");
    assert_eq!(text.matches("\"ok\"").count(), 1, "{text}");
    // Shards partition the jobs by index.
    let jobs = |shard: &str| -> Vec<u64> {
        let run = nsdp(&["batch", "--manifest", s(&manifest), "--model", &model, "-q", "--shard", shard]);
        let text = String::from_utf8_lossy(&run.stdout).into_owned();
        let mut v: Vec<u64> = text
            .lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["job"].as_u64().unwrap())
            .collect();
        v.sort();
        v
    };
    assert_eq!(jobs("0/2"), vec![0, 2]);
    assert_eq!(jobs("1/2"), vec![1, 3]);
    bad(&nsdp(&["batch", "--manifest", s(&manifest), "--shard", "2/2"]), "0 ≤ I < N");
}

#[test]
fn a_textured_obj_keeps_its_lines_and_deforms_as_the_plain_one() {
    let dir = temp_dir("textured");
    let plain = std::fs::read_to_string(fox()).unwrap();
    // The fox with a UV per vertex, a group, a material and faces that name their UVs.
    let mut textured = String::from("mtllib fox.mtl\no fox\n");
    let mut uv = 0;
    for line in plain.lines() {
        if let Some(rest) = line.strip_prefix("f ") {
            let corners: Vec<String> = rest.split_whitespace().map(|i| format!("{i}/{i}")).collect();
            textured.push_str(&format!("f {}\n", corners.join(" ")));
        } else {
            textured.push_str(line);
            textured.push('\n');
            if line.starts_with("v ") {
                uv += 1;
                textured.push_str(&format!("vt {} 0.5\n", uv as f32 / 6000.0));
            }
        }
        if line.starts_with("v ") && uv == 1 {
            textured.push_str("g body\nusemtl fur\ns 1\n");
        }
    }
    let mesh = dir.join("fox_textured.obj");
    std::fs::write(&mesh, &textured).unwrap();
    let handles = dir.join("h.json");
    std::fs::write(&handles, serde_json::json!({ "handles": head_handles(0.0, 0.05) }).to_string()).unwrap();
    let (a, b) = (dir.join("plain.obj"), dir.join("textured.obj"));
    ok(&deform(&fox(), &handles, &a, &[]));
    ok(&deform(&mesh, &handles, &b, &[]));
    let read = |p: &Path| nsdp_geom::Mesh::read_obj(p).unwrap();
    assert_eq!(read(&a).vertices, read(&b).vertices, "UVs and groups change nothing in the deformation");
    let out = std::fs::read_to_string(&b).unwrap();
    let keep = |t: &str| t.lines().filter(|l| !l.starts_with("v ")).map(str::to_string).collect::<Vec<_>>();
    assert_eq!(keep(&out), keep(&textured), "every line but the positions is kept");
}

/// The fox as every format nsdp reads; each deforms to the same positions as the OBJ, and each output is
/// in its input's format.
#[test]
fn every_format_deforms_as_the_obj_does() {
    let dir = temp_dir("formats");
    let (mesh, _) = nsdp::read_mesh(&fox()).unwrap();
    let handles = dir.join("h.json");
    std::fs::write(&handles, serde_json::json!({ "handles": head_handles(0.02, 0.05) }).to_string()).unwrap();
    let reference = dir.join("ref.obj");
    ok(&deform(&fox(), &handles, &reference, &[]));
    let want = nsdp::read_mesh(&reference).unwrap().0.vertices;
    for ext in FORMATS {
        let input = dir.join(format!("fox.{ext}"));
        nsdp::write_mesh(&input, &mesh).unwrap();
        let (back, _) = nsdp::read_mesh(&input).unwrap();
        assert_eq!(back, mesh, "{ext}: the plain file reads back as the mesh");
        let out = dir.join(format!("out.{ext}"));
        // glTF is y-up by convention; this mesh is z-up like the OBJ.
        ok(&deform(&input, &handles, &out, &["--up", "z"]));
        let got = nsdp::read_mesh(&out).unwrap().0.vertices;
        assert_eq!(got.len(), want.len(), "{ext}");
        let worst = got.iter().zip(&want).map(|(a, b)| nsdp_geom::squared_distance(*a, *b).sqrt()).fold(0.0, f32::max);
        assert!(worst <= 1e-6, "{ext}: output differs from the OBJ's by {worst}");
    }
}

const FORMATS: [&str; 3] = ["ply", "glb", "gltf"];
