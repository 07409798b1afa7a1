//! What each target runs on one input, and the properties it checks: the parsers (OBJ, PLY, glTF, handle and
//! keyframe files, models, `nsdp.refine`) and their write-back, and the seeds they start from.

use std::path::{Path, PathBuf};

use nsdp::handles::HandleFile;
use nsdp::keyframes::Keyframes;
use nsdp::refine::Refine;
use nsdp_geom::{parse_mesh, Format, Mesh, Similarity, UpAxis};
use nsdp_nn::{Config, Model};

use crate::outcome::class;

/// Runs one input; the returned string names the outcome class. Panics (the parser's, or a broken property's)
/// are what the fuzzer looks for.
pub(crate) fn run(target: &str, input: &[u8]) -> String {
    match target {
        "obj" => format!("{} {}", run_obj(&String::from_utf8_lossy(input)), run_mesh(input, Format::Obj)),
        "keys" => run_keys(&String::from_utf8_lossy(input)),
        "ply" => run_mesh(input, Format::Ply),
        // glTF JSON or GLB: the reader tells them apart by the GLB magic; the output is a GLB.
        "gltf" => run_mesh(input, Format::Glb),
        "handles" => run_handles(&String::from_utf8_lossy(input)),
        "model" => run_model(input),
        "refine" => run_refine(&String::from_utf8_lossy(input)),
        _ => unreachable!("checked in main"),
    }
}

fn run_obj(text: &str) -> String {
    match Mesh::parse_obj(text) {
        Err(e) => class(&e.to_string()),
        Ok(mesh) => {
            // Property: what we write, we read back bit for bit.
            let again = Mesh::parse_obj(&mesh.to_obj_string()).expect("a parsed mesh's OBJ text parses");
            assert_eq!(again.faces, mesh.faces, "faces round-trip");
            let bits = |m: &Mesh| m.vertices.iter().flat_map(|v| v.map(f32::to_bits)).collect::<Vec<_>>();
            assert_eq!(bits(&again), bits(&mesh), "vertices round-trip bit for bit");
            assert!(mesh.vertices.iter().flatten().all(|c| c.is_finite()), "vertices are finite");
            let n = mesh.vertices.len() as u64;
            assert!(mesh.faces.iter().flatten().all(|&i| (i as u64) < n), "face indices in range");
            format!("ok {}", mesh.faces.len().min(8))
        }
    }
}

/// A mesh file of `format` through `parse_mesh` and back: written with its own positions it reads back as the
/// same mesh (an OBJ as the same bytes), written with moved positions it reads back with those.
fn run_mesh(bytes: &[u8], format: Format) -> String {
    let name = PathBuf::from(format!("fuzz.{}", format.extension()));
    let name = name.as_path();
    match parse_mesh(bytes, format, name) {
        Err(e) => class(&e.to_string()),
        Ok((mesh, source)) => {
            assert!(!mesh.faces.is_empty() && mesh.vertices.iter().flatten().all(|c| c.is_finite()));
            let n = mesh.vertices.len() as u64;
            assert!(mesh.faces.iter().flatten().all(|&i| (i as u64) < n), "face indices in range");
            let same = source.encode(name, &mesh, &mesh.vertices).expect("a parsed file writes back");
            if format == Format::Obj {
                assert!(same == bytes, "an unchanged OBJ writes back byte for byte");
            }
            let (back, _) = parse_mesh(&same, format, name).expect("what we write reads back");
            assert_eq!(back.faces, mesh.faces, "faces survive a write");
            assert_close(&back.vertices, &mesh.vertices, "positions survive a write");
            let moved: Vec<[f32; 3]> = mesh.vertices.iter().map(|p| [p[0] + 0.25, p[1] * 0.5, p[2] - 1.0]).collect();
            let out = source.encode(name, &mesh, &moved).expect("moved positions write");
            let (back, _) = parse_mesh(&out, format, name).expect("what we write reads back");
            assert_close(&back.vertices, &moved, "moved positions survive a write");
            format!("parsed {}", mesh.faces.len().min(8))
        }
    }
}

/// Equal within f32 rounding of a transform and back (exact for OBJ and float PLY).
fn assert_close(a: &[[f32; 3]], b: &[[f32; 3]], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: vertex count");
    for (p, q) in a.iter().zip(b) {
        for k in 0..3 {
            let tolerance = 1e-4 * (1.0 + p[k].abs().max(q[k].abs()));
            assert!((p[k] - q[k]).abs() <= tolerance, "{what}: {p:?} vs {q:?}");
        }
    }
}

/// A keyframe file parsed and resolved to frames on the grid mesh: every frame has the first key's handle
/// vertices, targets finite.
fn run_keys(text: &str) -> String {
    match Keyframes::parse(text) {
        Err(e) => class(&e.to_string()),
        Ok(keys) => MESH.with(|(mesh, to_model)| {
            assert!((1..=nsdp::keyframes::MAX_FRAMES).contains(&keys.frame_count()), "frame count in range");
            // Long animations are checked by count only: resolving 10,000 frames is slow, not a bug.
            if keys.frame_count() > 200 {
                return "parsed many".to_string();
            }
            match keys.frames(mesh, to_model) {
                Err(e) => format!("parsed {}", class(&e.to_string())),
                Ok(frames) => {
                    assert_eq!(frames.len(), keys.frame_count());
                    let first: Vec<bool> = frames[0].targets.iter().map(Option::is_some).collect();
                    for f in &frames {
                        assert!(f.targets.iter().map(Option::is_some).eq(first.iter().copied()), "same handles");
                        assert!(f.targets.iter().flatten().flatten().all(|c| c.is_finite()), "finite targets");
                    }
                    format!("ok {}", frames.len().min(8))
                }
            }
        }),
    }
}

thread_local! {
    static MESH: (Mesh, Similarity) = {
        let mesh = grid_mesh();
        let to_model = nsdp_geom::model_space(&mesh, UpAxis::Z);
        (mesh, to_model)
    };
}

/// A closed 12 × 12 vertex box-like surface (a UV sphere squashed towards a box), 144 vertices, so the seed
/// handle files' indices and regions select something.
pub(crate) fn grid_mesh() -> Mesh {
    let (nu, nv) = (12usize, 12usize);
    let mut vertices = Vec::new();
    for j in 0..nv {
        let theta = std::f32::consts::PI * (j as f32 + 0.5) / nv as f32;
        for i in 0..nu {
            let phi = 2.0 * std::f32::consts::PI * i as f32 / nu as f32;
            vertices.push([theta.sin() * phi.cos() * 0.3, theta.sin() * phi.sin(), theta.cos() * 0.5]);
        }
    }
    let mut faces = Vec::new();
    for j in 0..nv - 1 {
        for i in 0..nu {
            let a = (j * nu + i) as u32;
            let b = (j * nu + (i + 1) % nu) as u32;
            let (c, d) = (a + nu as u32, b + nu as u32);
            faces.push([a, b, d]);
            faces.push([a, d, c]);
        }
    }
    Mesh { vertices, faces }
}

fn run_handles(text: &str) -> String {
    match HandleFile::parse(text) {
        Err(e) => class(&e.to_string()),
        Ok(file) => MESH.with(|(mesh, to_model)| {
            let mut out = String::from("parsed");
            for transform in [to_model, &Similarity::identity()] {
                match file.resolve(mesh, transform) {
                    Err(e) => out.push_str(&class(&e.to_string())),
                    Ok(handles) => {
                        assert_eq!(handles.targets.len(), mesh.vertices.len(), "one slot per vertex");
                        assert!(
                            handles.targets.iter().flatten().flatten().all(|c| c.is_finite()),
                            "resolved targets are finite"
                        );
                        out.push_str(&format!(" ok {}", handles.count().min(8)));
                    }
                }
            }
            out
        }),
    }
}

fn run_model(bytes: &[u8]) -> String {
    match Model::from_bytes(bytes) {
        Err(e) => class(&e.to_string()),
        Ok(model) => match model.metadata.get(nsdp::refine::METADATA_KEY) {
            None => "ok".into(),
            Some(text) => format!("ok {}", run_refine(text)),
        },
    }
}

fn run_refine(text: &str) -> String {
    match Refine::parse(text) {
        Err(e) => class(&e),
        Ok(refine) => {
            refine.check().expect("a parsed refinement passes its own check");
            let again = Refine::parse(&refine.to_metadata()).expect("to_metadata parses");
            assert_eq!(again, refine, "nsdp.refine round-trips");
            format!("ok {:?}", std::mem::discriminant(&refine))
        }
    }
}

pub(crate) fn seeds(root: &Path, target: &str) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    if let Ok(dir) = std::fs::read_dir(root.join("corpus").join(target)) {
        let mut paths: Vec<PathBuf> = dir.filter_map(|e| e.ok().map(|e| e.path())).collect();
        paths.sort();
        out.extend(paths.iter().filter_map(|p| std::fs::read(p).ok()));
    }
    if target == "model" {
        // Built, not committed: the golden models are megabytes; this one is a few KB.
        let file = nsdp_nn::portable_model_file(&tiny_config(), 7);
        out.push(with_refine(&file, r#"{"method":"arap","lambda":0.5,"iterations":3}"#));
        out.push(file);
    }
    assert!(!out.is_empty(), "no seeds for {target}: fuzz/corpus/{target}/ is empty");
    out
}

/// The smallest configuration `Config::from_json` accepts with every layer kind present.
pub(crate) fn tiny_config() -> Config {
    let mut config = Config::released();
    let e = &mut config.encoder;
    e.npoints_per_layer = vec![16, 8, 4];
    e.nneighbor = 2;
    e.nneighbor_reduced = 2;
    e.nfinal_transformers = 1;
    e.d_transformer = 4;
    e.d_reduced = 2;
    let d = &mut config.decoder;
    d.dim_inp = 4;
    d.dim = 2;
    d.nneigh = 2;
    d.hidden_dim = 2;
    d.n_blocks = 1;
    config
}

/// `file` (a safetensors model file) with metadata `nsdp.refine` = `value`: the header rewritten by hand so this
/// crate needs no safetensors dependency of its own.
pub(crate) fn with_refine(file: &[u8], value: &str) -> Vec<u8> {
    let n = u64::from_le_bytes(file[..8].try_into().expect("8 bytes")) as usize;
    let header = std::str::from_utf8(&file[8..8 + n]).expect("UTF-8 header");
    let key = "\"__metadata__\":{";
    let at = header.find(key).expect("metadata present") + key.len();
    let entry = format!("\"nsdp.refine\":{},", quote(value));
    let mut new = format!("{}{}{}", &header[..at], entry, &header[at..]);
    while new.len() % 8 != 0 {
        new.push(' ');
    }
    let mut out = (new.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(new.as_bytes());
    out.extend_from_slice(&file[8 + n..]);
    out
}

fn quote(s: &str) -> String {
    format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
}
