//! The `nsdp` binary end to end: a deform run against the PyTorch reference, determinism, and every bad
//! input of SPEC sections 3, 5 and 6 (exit 2, one line on stderr, no output file).

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use common::{golden_path, max_abs_error, nsdp, small_model, temp_dir, Golden};

/// Writes the golden mesh case as an OBJ and a handle file; returns their paths.
fn mesh_case(dir: &Path) -> (PathBuf, PathBuf, Golden) {
    let golden = Golden::load("mesh-small.safetensors");
    let mut obj = String::new();
    for v in golden.points("mesh.vertices") {
        obj.push_str(&format!("v {} {} {}\n", v[0], v[1], v[2]));
    }
    let faces = golden.idx("mesh.faces");
    for f in faces.chunks_exact(3) {
        obj.push_str(&format!("f {} {} {}\n", f[0] + 1, f[1] + 1, f[2] + 1));
    }
    let (mesh, handles) = (dir.join("mesh.obj"), dir.join("handles.json"));
    std::fs::write(&mesh, obj).unwrap();
    std::fs::write(&handles, &golden.metadata["handles_json"]).unwrap();
    (mesh, handles, golden)
}

fn read_vertices(path: &Path) -> Vec<f32> {
    nsdp_geom::Mesh::read_obj(path).expect("output OBJ").vertices.into_iter().flatten().collect()
}

/// `nsdp deform` of `mesh` with `handles` into `out` with the small golden model, plus `extra` arguments.
fn deform(mesh: &Path, handles: &Path, out: &Path, extra: &[&str]) -> Output {
    let (m, h, o, model) = (mesh.to_str().unwrap(), handles.to_str().unwrap(), out.to_str().unwrap(), small_model());
    let mut args = vec!["deform", "--mesh", m, "--handles", h, "-o", o, "--model", &model];
    args.extend_from_slice(extra);
    nsdp(&args)
}

#[test]
fn deform_matches_the_pytorch_reference_end_to_end() {
    let dir = temp_dir("e2e");
    let (mesh, handles, golden) = mesh_case(&dir);
    let out = dir.join("out.obj");
    let run = deform(&mesh, &handles, &out, &["--points", "vertices", "--normalize", "none", "--refine", "none"]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let e = max_abs_error(&read_vertices(&out), golden.f("mesh.output"));
    println!("deform vs reference: max abs error {e:.2e}");
    assert!(e <= 1e-4, "max abs error {e:e}");
}

#[test]
fn deform_on_the_portable_kernels_matches_the_reference_too() {
    // NSDP_PORTABLE=1 rules the AVX-512 and AVX2 kernels out (on a CPU without them the default run is this one).
    let dir = temp_dir("portable");
    let (mesh, handles, golden) = mesh_case(&dir);
    let out = dir.join("out.obj");
    let (m, h, o, model) = (mesh.to_str().unwrap(), handles.to_str().unwrap(), out.to_str().unwrap(), small_model());
    let args = ["deform", "--mesh", m, "--handles", h, "-o", o, "--model", &model, "--points", "vertices"];
    let extra = ["--normalize", "none", "--refine", "none"];
    let run = Command::new(env!("CARGO_BIN_EXE_nsdp"))
        .args(args.iter().chain(&extra))
        .env("NSDP_PORTABLE", "1")
        .output()
        .expect("run nsdp");
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let e = max_abs_error(&read_vertices(&out), golden.f("mesh.output"));
    println!("deform (NSDP_PORTABLE=1) vs reference: max abs error {e:.2e}");
    assert!(e <= 1e-4, "max abs error {e:e}");
}

#[test]
fn deform_is_byte_identical_across_runs_and_thread_counts() {
    let dir = temp_dir("determinism");
    let (mesh, handles, _) = mesh_case(&dir);
    // Each kernel path on its own: the CPU's fastest (NSDP_PORTABLE empty), then the portable one.
    for portable in ["", "1"] {
        let mut outputs = Vec::new();
        for (i, threads) in ["1", "2", "2"].iter().enumerate() {
            let out = dir.join(format!("out{i}.obj"));
            let (m, h, o, model) =
                (mesh.to_str().unwrap(), handles.to_str().unwrap(), out.to_str().unwrap(), small_model());
            let run = Command::new(env!("CARGO_BIN_EXE_nsdp"))
                .args(["deform", "--mesh", m, "--handles", h, "-o", o, "--model", &model])
                .args(["--points", "600", "--seed", "3", "--threads", threads, "-q"])
                .env("NSDP_PORTABLE", portable)
                .output()
                .expect("run nsdp");
            assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
            assert!(run.stderr.is_empty(), "--quiet printed {}", String::from_utf8_lossy(&run.stderr));
            outputs.push(std::fs::read(&out).unwrap());
        }
        assert_eq!(outputs[0], outputs[1], "1 vs 2 threads (NSDP_PORTABLE={portable:?})");
        assert_eq!(outputs[1], outputs[2], "two runs with 2 threads (NSDP_PORTABLE={portable:?})");
    }
}

/// Surface centroid μ and largest covariance eigenvalue σ₁² of a triangle mesh, exact over the triangles
/// (SPEC 4), computed here independently of `nsdp_geom::normalize`.
fn surface_moments(vertices: &[[f32; 3]], faces: &[u32]) -> ([f64; 3], f64) {
    let (mut area, mut first, mut second) = (0.0f64, [0.0f64; 3], [[0.0f64; 3]; 3]);
    for f in faces.chunks_exact(3) {
        let [a, b, c] = [f[0], f[1], f[2]].map(|i| vertices[i as usize].map(f64::from));
        let (u, v) = ([0, 1, 2].map(|k| b[k] - a[k]), [0, 1, 2].map(|k| c[k] - a[k]));
        let cross = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
        let w = 0.5 * cross.iter().map(|x| x * x).sum::<f64>().sqrt();
        let s = [0, 1, 2].map(|k| a[k] + b[k] + c[k]);
        area += w;
        for i in 0..3 {
            first[i] += w * s[i] / 3.0;
            for j in 0..3 {
                second[i][j] += w * (a[i] * a[j] + b[i] * b[j] + c[i] * c[j] + s[i] * s[j]) / 12.0;
            }
        }
    }
    let mu = first.map(|x| x / area);
    let cov: Vec<Vec<f64>> = (0..3).map(|i| (0..3).map(|j| second[i][j] / area - mu[i] * mu[j]).collect()).collect();
    // Largest eigenvalue of the symmetric 3×3 covariance by power iteration (it is positive definite).
    let mut x = [1.0f64, 1.0, 1.0];
    let mut lambda = 0.0;
    for _ in 0..500 {
        let y: Vec<f64> = (0..3).map(|i| (0..3).map(|j| cov[i][j] * x[j]).sum()).collect();
        let n = y.iter().map(|v| v * v).sum::<f64>().sqrt();
        lambda = (0..3).map(|i| x[i] * y[i]).sum::<f64>() / x.iter().map(|v| v * v).sum::<f64>();
        x = [y[0] / n, y[1] / n, y[2] / n];
    }
    (mu, lambda)
}

fn write_mesh(path: &Path, vertices: &[[f32; 3]], faces: &[u32]) {
    let faces: Vec<[u32; 3]> = faces.chunks_exact(3).map(|f| [f[0], f[1], f[2]]).collect();
    nsdp_geom::Mesh { vertices: vertices.to_vec(), faces }.write_obj(path).unwrap();
}

#[test]
fn sampling_and_normalisation_match_a_hand_normalised_run() {
    // No PyTorch golden covers `--points N --normalize auto` (tests/golden has vertices-cloud, model-space
    // cases only), so the auto path is checked against the SPEC 4 transform recomputed here: a moved and
    // scaled copy of the golden mesh, deformed with `--normalize auto`, must equal the same mesh normalised by
    // hand and deformed with `--normalize none` (same samples: sampling happens in model space), mapped back.
    let dir = temp_dir("normalise");
    let (_, handles, golden) = mesh_case(&dir);
    let faces = golden.idx("mesh.faces");
    let moved: Vec<[f32; 3]> = golden
        .points("mesh.vertices")
        .iter()
        .map(|v| [v[0] * 3.1 + 1.5, v[1] * 3.1 - 2.25, v[2] * 3.1 + 0.75])
        .collect();
    let (mu, var) = surface_moments(&moved, &faces);
    let k = 0.35 / var.sqrt();
    let by_hand: Vec<[f32; 3]> =
        moved.iter().map(|v| [0, 1, 2].map(|i| ((f64::from(v[i]) - mu[i]) * k) as f32)).collect();
    let (moved_obj, hand_obj) = (dir.join("moved.obj"), dir.join("by-hand.obj"));
    write_mesh(&moved_obj, &moved, &faces);
    write_mesh(&hand_obj, &by_hand, &faces);
    // The golden handles are in model space; the same motions in the moved mesh's units.
    let mut json: serde_json::Value = serde_json::from_str(&golden.metadata["handles_json"]).unwrap();
    assert_eq!(json["space"], "model");
    json["space"] = "mesh".into();
    for h in json["handles"].as_array_mut().unwrap() {
        if let Some(offset) = h.get_mut("offset") {
            *offset = offset.as_array().unwrap().iter().map(|o| o.as_f64().unwrap() / k).collect();
        }
    }
    let mesh_handles = dir.join("handles-mesh.json");
    std::fs::write(&mesh_handles, json.to_string()).unwrap();

    for refine in ["none", "arap"] {
        let common = ["--points", "600", "--seed", "3", "--refine", refine];
        let reference = dir.join("by-hand.out.obj");
        let run = deform(&hand_obj, &handles, &reference, &[&common[..], &["--normalize", "none"]].concat());
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
        let expected: Vec<f32> = read_vertices(&reference);
        for (name, h) in [("model-space handles", &handles), ("mesh-space handles", &mesh_handles)] {
            let out = dir.join("moved.out.obj");
            let run = deform(&moved_obj, h, &out, &[&common[..], &["--normalize", "auto"]].concat());
            assert!(run.status.success(), "{name}: {}", String::from_utf8_lossy(&run.stderr));
            // Back into model space by the hand transform, to compare in model units.
            let got: Vec<f32> = read_vertices(&out)
                .chunks_exact(3)
                .flat_map(|v| [0, 1, 2].map(|i| ((f64::from(v[i]) - mu[i]) * k) as f32))
                .collect();
            let e = max_abs_error(&got, &expected);
            println!("--refine {refine}, --normalize auto ({name}) vs hand-normalised none: max abs error {e:.2e}");
            assert!(e <= 1e-4, "--refine {refine}, {name}: max abs error {e:e}");
        }
    }
}

/// Runs a command that must fail with exit 2, one line on stderr and no output file.
fn assert_bad_input(args: &[&str], out: &Path, expect: &str) {
    let run = nsdp(args);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(2), "{args:?}: stderr {stderr}");
    assert_eq!(stderr.trim_end().lines().count(), 1, "{args:?}: not one line: {stderr}");
    assert!(stderr.contains(expect), "{args:?}: `{stderr}` lacks `{expect}`");
    assert!(!out.exists(), "{args:?}: wrote an output file");
    let leftovers: Vec<_> = std::fs::read_dir(out.parent().unwrap())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with(".out"))
        .collect();
    assert!(leftovers.is_empty(), "{args:?}: left a temporary file");
}

#[test]
fn bad_inputs_exit_2_with_one_line_and_no_output() {
    let dir = temp_dir("bad");
    let (mesh, handles, _) = mesh_case(&dir);
    let out = dir.join("out.obj");
    let (m, h, o) = (mesh.to_str().unwrap(), handles.to_str().unwrap(), out.to_str().unwrap());
    let model = small_model();
    let write = |name: &str, text: &[u8]| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_string()
    };
    let base = |mesh: &str, handles: &str, model: &str| -> Vec<String> {
        ["deform", "--mesh", mesh, "--handles", handles, "-o", o, "--model", model, "--points", "vertices"]
            .iter()
            .map(|s| s.to_string())
            .collect()
    };
    let run = |args: Vec<String>, expect: &str| {
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        assert_bad_input(&refs, &out, expect);
    };

    // SPEC 6: usage.
    assert_bad_input(&["deform", "--mesh", m], &out, "required");
    assert_bad_input(&["frobnicate"], &out, "unrecognized subcommand");
    let mut args = base(m, h, &model);
    args[10] = "many".into();
    run(args, "many");
    let mut args = base(m, h, &model);
    args.extend(["--threads".into(), "0".into()]);
    run(args, "--threads");
    // Absurd sizes: refused before anything is allocated or spawned (they aborted with exit 134, or hung).
    let mut args = base(m, h, &model);
    args[10] = "20000000000000".into();
    run(args, "--points 20000000000000: at most 10000000 surface samples");
    let mut args = base(m, h, &model);
    args.extend(["--threads".into(), "1000000".into()]);
    run(args, "--threads 1000000: must be between 1 and 1024");
    run(base(m, h, "/nonexistent/model.safetensors"), "/nonexistent/model.safetensors");
    let mut args = base(m, h, &model);
    args.extend(["--normalize".into(), "none".into(), "--up".into(), "y".into()]);
    run(args, "--normalize none");
    let mut args = base(m, h, &model);
    args.extend(["--scale".into(), "0".into()]);
    run(args, "--scale");
    let mut args = base(m, h, &model);
    args[6] = dir.join("no/such/dir/out.obj").display().to_string();
    run(args, "does not exist");

    // Meshes.
    run(base("/nonexistent.obj", h, &model), "/nonexistent.obj");
    run(base(&write("garbage.obj", b"v 1 2\nf 1 2 3\n"), h, &model), "garbage.obj");
    run(base(&write("nofaces.obj", b"v 0 0 0\nv 1 0 0\n"), h, &model), "no faces");
    run(base(&write("badidx.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n"), h, &model), "badidx.obj");

    // SPEC 3: model files.
    run(base(m, h, &write("notst.safetensors", b"hello, I am not a model")), "notst.safetensors");
    let bytes = std::fs::read(golden_path("small.model.safetensors")).unwrap();
    run(base(m, h, &write("truncated.safetensors", &bytes[..bytes.len() / 2])), "truncated.safetensors");
    let wrong = nsdp_nn::portable_model_file(&small_config_with(|c| c.decoder.hidden_dim = 16), 1);
    let mislabelled = relabel(&wrong);
    run(base(m, h, &write("shape.safetensors", &mislabelled)), "expected shape");

    // SPEC 5: handle files.
    let bad_handles: [(&str, &str); 6] = [
        (r#"{"handles": [{"region": "head", "ofset": [0, 0, 1]}]}"#, "ofset"),
        (r#"{"handles": [{"vertices": [99999], "offset": [0, 0, 1]}]}"#, "out of range"),
        (r#"{"handles": [{"sphere": {"center": [9, 9, 9], "radius": 0.01}}]}"#, "selects no vertex"),
        (r#"{"handles": [{"vertices": [1, 2], "target": [0, 0, 1]}]}"#, "target"),
        (r#"{"handles": [{"vertices": [1], "offset": [0, 1e999, 0]}]}"#, "number out of range"),
        (r#"{"handles": [{"vertices": [1], "offset": [0, 0, 1]}, {"vertices": [1]}]}"#, "different motions"),
    ];
    for (i, (json, expect)) in bad_handles.iter().enumerate() {
        run(base(m, &write(&format!("h{i}.json"), json.as_bytes()), &model), expect);
    }
    run(base(m, &write("notjson.json", b"{nope"), &model), "notjson.json");
}

fn small_config_with(change: impl Fn(&mut nsdp_nn::Config)) -> nsdp_nn::Config {
    let golden = Golden::load("small.safetensors");
    let mut config = nsdp_nn::Config::from_json(&golden.metadata["config"]).unwrap();
    change(&mut config);
    config
}

/// A model file whose tensors are `bytes`' but whose `nsdp.config` claims the small golden config.
fn relabel(bytes: &[u8]) -> Vec<u8> {
    with_metadata(bytes, "nsdp.config", &Golden::load("small.safetensors").metadata["config"])
}

/// `bytes` (a safetensors file) with the metadata `key` set to `value`.
fn with_metadata(bytes: &[u8], key: &str, value: &str) -> Vec<u8> {
    let file = safetensors::SafeTensors::deserialize(bytes).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes).unwrap();
    let mut metadata = header.metadata().clone().unwrap();
    metadata.insert(key.into(), value.into());
    let tensors: Vec<(String, safetensors::tensor::TensorView)> =
        file.iter().map(|(n, v)| (n.to_string(), v)).collect();
    safetensors::tensor::serialize(tensors, Some(metadata)).unwrap()
}

/// The small golden model with `nsdp.refine` set to `value`.
fn with_refine(value: &str) -> Vec<u8> {
    with_metadata(&std::fs::read(small_model()).unwrap(), "nsdp.refine", value)
}

#[test]
fn the_models_refinement_is_used_and_a_bad_one_refused() {
    let dir = temp_dir("model-refine");
    let (mesh, handles, _) = mesh_case(&dir);
    let out = dir.join("out.obj");
    let [m, h, o] = [&mesh, &handles, &out].map(|p| p.to_str().unwrap());
    let good = dir.join("good.safetensors");
    std::fs::write(&good, with_refine(r#"{"method":"arap","lambda":0.25,"iterations":3}"#)).unwrap();
    let run = nsdp(&["deform", "--mesh", m, "--handles", h, "-o", o, "--model", good.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    assert!(stderr.contains("refine arap (λ 0.25, 3 iterations)"), "{stderr}");
    let none = dir.join("none.safetensors");
    std::fs::write(&none, with_refine(r#"{"method":"none"}"#)).unwrap();
    let run = nsdp(&["deform", "--mesh", m, "--handles", h, "-o", o, "--model", none.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&run.stderr).contains("refine none"), "a model may ship unrefined");
    std::fs::remove_file(&out).unwrap();
    let bad = dir.join("bad.safetensors");
    std::fs::write(&bad, with_refine(r#"{"method":"arap","lambda":"big"}"#)).unwrap();
    assert_bad_input(
        &["deform", "--mesh", m, "--handles", h, "-o", o, "--model", bad.to_str().unwrap()],
        &out,
        "nsdp.refine",
    );
}

#[test]
fn info_shows_config_and_metadata() {
    let run = nsdp(&["info", "--model", &small_model()]);
    assert!(run.status.success());
    let text = String::from_utf8_lossy(&run.stdout);
    assert!(text.contains("npoints [512, 128, 32]"), "{text}");
    assert!(text.contains("nsdp.trained_on"), "{text}");
}

#[test]
fn eval_reports_zero_error_for_identical_meshes() {
    let dir = temp_dir("eval");
    let (mesh, _, _) = mesh_case(&dir);
    let run = nsdp(&["eval", "--pred", mesh.to_str().unwrap(), "--gt", mesh.to_str().unwrap(), "--json"]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let v: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert_eq!(v["l2"], 0.0);
    assert_eq!(v["cd"], 0.0);
    assert!((v["fnc"].as_f64().unwrap() - 1.0).abs() < 1e-12);
}

#[test]
fn refinement_and_baselines_are_deterministic_and_put_the_handles_on_their_targets() {
    let dir = temp_dir("refine");
    let mesh_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/fox_pose.obj");
    let mesh = nsdp_geom::Mesh::read_obj(&mesh_path).unwrap();
    let handles = dir.join("handles.json");
    let doc = serde_json::json!({ "handles": [
        { "vertices": (0..40).collect::<Vec<_>>(), "offset": [0.0, 0.0, 0.05] }, { "vertices": [3000] } ] });
    std::fs::write(&handles, doc.to_string()).unwrap();
    let runs: [(&str, &[&str]); 6] = [
        ("refine1", &["--threads", "1"]),
        ("refine2", &["--threads", "2"]),
        ("arap1", &["--method", "arap", "--iterations", "20", "--threads", "1"]),
        ("arap2", &["--method", "arap", "--iterations", "20", "--threads", "2"]),
        ("harmonic", &["--method", "harmonic"]),
        ("lambda", &["--lambda", "0.1", "--iterations", "3"]),
    ];
    for (name, extra) in runs {
        let out = dir.join(format!("{name}.obj"));
        // The baselines need no model: run them without --model.
        let run = if extra.contains(&"--method") {
            let (m, h, o) = (mesh_path.to_str().unwrap(), handles.to_str().unwrap(), out.to_str().unwrap());
            nsdp(&[&["deform", "--mesh", m, "--handles", h, "-o", o, "-q"][..], extra].concat())
        } else {
            deform(&mesh_path, &handles, &out, &[&["-q"][..], extra].concat())
        };
        assert!(run.status.success(), "{name}: {}", String::from_utf8_lossy(&run.stderr));
        let got = nsdp_geom::Mesh::read_obj(&out).unwrap().vertices;
        for i in (0..40).chain([3000]) {
            let mut t = mesh.vertices[i];
            if i < 40 {
                t[2] += 0.05;
            }
            assert!(nsdp_geom::squared_distance(t, got[i]).sqrt() < 1e-5, "{name}: handle {i}: {:?} vs {t:?}", got[i]);
        }
    }
    let read = |name: &str| std::fs::read(dir.join(format!("{name}.obj"))).unwrap();
    assert_eq!(read("refine1"), read("refine2"), "refinement: 1 vs 2 threads");
    assert_eq!(read("arap1"), read("arap2"), "ARAP: 1 vs 2 threads");
    assert_ne!(read("refine1"), read("lambda"), "--lambda changes the result");
}

#[test]
fn method_options_that_do_not_fit_are_refused() {
    let dir = temp_dir("method-options");
    let (mesh, handles, _) = mesh_case(&dir);
    let out = dir.join("out.obj");
    let [m, h, o] = [&mesh, &handles, &out].map(|p| p.to_str().unwrap());
    let base = ["deform", "--mesh", m, "--handles", h, "-o", o];
    for (extra, expect) in [
        (&["--method", "arap", "--refine", "none"][..], "--refine goes with --method nsdp only"),
        (&["--method", "harmonic", "--model", "x.safetensors"][..], "--model goes with --method nsdp only"),
        (&["--method", "arap", "--lambda", "0.1"][..], "--lambda goes with"),
        (&["--method", "harmonic", "--iterations", "3"][..], "one solve"),
        (&["--method", "arap", "--iterations", "100000000"][..], "--iterations: 100000000 iterations: at most 10000"),
        (&["--refine", "none", "--lambda", "0.1"][..], "not --refine none"),
        (&["--lambda=-1"][..], "must be a finite number"),
        (&["--method", "laplace"][..], "laplace"),
    ] {
        assert_bad_input(&[&base[..], extra].concat(), &out, expect);
    }
}

#[test]
fn deform_reports_how_far_the_handles_are_from_their_targets() {
    let dir = temp_dir("miss");
    let mesh_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/fox_pose.obj");
    let mesh = nsdp_geom::Mesh::read_obj(&mesh_path).unwrap();
    let handles = dir.join("handles.json");
    let doc = serde_json::json!({ "space": "model", "handles": [
        { "vertices": (0..40).collect::<Vec<_>>(), "offset": [0.0, 0.0, 0.05] }, { "vertices": [3000] } ] });
    std::fs::write(&handles, doc.to_string()).unwrap();
    let out = dir.join("out.obj");
    // In model space (--normalize none) the printed distances are distances between the OBJs' coordinates;
    // the network's field (--refine none) is the output, so "before" and "in the output" agree.
    let run = deform(&mesh_path, &handles, &out, &["--normalize", "none", "--refine", "none"]);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    let numbers: Vec<f32> = stderr
        .split("the 41 handle vertices miss their targets by ")
        .nth(1)
        .unwrap_or_else(|| panic!("no handle miss in {stderr}"))
        .split([' ', ','])
        .filter_map(|w| w.parse().ok())
        .take(2)
        .collect();
    let got = nsdp_geom::Mesh::read_obj(&out).unwrap().vertices;
    let d2: Vec<f32> = (0..40)
        .map(|i| {
            let t = [mesh.vertices[i][0], mesh.vertices[i][1], mesh.vertices[i][2] + 0.05];
            nsdp_geom::squared_distance(t, got[i])
        })
        .chain([nsdp_geom::squared_distance(mesh.vertices[3000], got[3000])])
        .collect();
    let rms = (d2.iter().sum::<f32>() / 41.0).sqrt();
    let max = d2.iter().cloned().fold(0.0, f32::max).sqrt();
    assert!(rms > 1e-3, "the small random model should miss: {rms}");
    assert!((numbers[0] - rms).abs() < 1e-4 && (numbers[1] - max).abs() < 1e-4, "{numbers:?} vs {rms} {max}");
    // Refined (the default), the same network miss is reported before, and none remains.
    let run = deform(&mesh_path, &handles, &out, &["--normalize", "none"]);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    let expected =
        format!("by {:.4} RMS, {:.4} at most before refinement; 0.0000 RMS, 0.0000 at most in the output", rms, max);
    assert!(stderr.contains(&expected), "`{stderr}` lacks `{expected}`");
}
