//! A seeded mutation fuzzer for the parsers nsdp feeds with user input, on the stable toolchain (no
//! cargo-fuzz, no instrumentation). Usage: `nsdp-fuzz TARGET SECONDS [SEED]`, TARGET one of `obj`,
//! `ply`, `gltf`, `handles`, `keys`, `model`, `refine` or `all` (each target for SECONDS). See `fuzz/README.md`.
//!
//! Each input is made from the target's corpus (`fuzz/corpus/TARGET/`, and for `model` tiny model files built
//! here) by byte flips, interesting bytes, inserts, deletes, duplications, splices and dictionary tokens, then
//! run under `catch_unwind`. An input whose outcome (Ok, or the error message with its digits blanked) is new
//! joins the corpus, a cheap stand-in for coverage feedback. A panic, or a broken property, is a crash: the
//! input is saved under `fuzz/crashes/TARGET/` and the exit status is 1.

use std::collections::HashSet;
use std::panic::{self, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use nsdp::handles::HandleFile;
use nsdp::keyframes::Keyframes;
use nsdp::refine::Refine;
use nsdp_geom::{parse_mesh, Format, Mesh, Rng, Similarity, UpAxis};
use nsdp_nn::{Config, Model};

const TARGETS: [&str; 7] = ["obj", "ply", "gltf", "handles", "keys", "model", "refine"];
/// Largest input the mutator builds (the seeds may be larger).
const MAX_LEN: usize = 64 * 1024;
/// Most inputs kept in the in-memory corpus of a target.
const MAX_CORPUS: usize = 4096;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: nsdp-fuzz obj|ply|gltf|handles|keys|model|refine|all SECONDS [SEED]";
    let (target, seconds) = match (args.first(), args.get(1).and_then(|s| s.parse::<f64>().ok())) {
        (Some(t), Some(s)) if s >= 0.0 && (t == "all" || TARGETS.contains(&t.as_str())) => (t.clone(), s),
        _ => {
            eprintln!("{usage}");
            std::process::exit(2);
        }
    };
    let seed = match args.get(2).map(|s| s.parse::<u64>()) {
        None => 1,
        Some(Ok(s)) => s,
        Some(Err(_)) => {
            eprintln!("{usage}");
            std::process::exit(2);
        }
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    quiet_panics();
    let targets: Vec<&str> = if target == "all" { TARGETS.to_vec() } else { vec![target.as_str()] };
    let mut crashes = 0;
    for t in targets {
        let report = fuzz(root, t, Duration::from_secs_f64(seconds), seed);
        println!(
            "{t}: {} executions in {:.1} s ({} accepted), {} crashes, corpus {} -> {} inputs, {} outcomes seen",
            report.executions,
            report.elapsed.as_secs_f64(),
            report.accepted,
            report.crashes,
            report.seeds,
            report.corpus,
            report.outcomes
        );
        crashes += report.crashes;
    }
    if crashes > 0 {
        std::process::exit(1);
    }
}

struct Report {
    executions: u64,
    crashes: usize,
    /// Inputs the parser accepted.
    accepted: u64,
    seeds: usize,
    corpus: usize,
    outcomes: usize,
    elapsed: Duration,
}

fn fuzz(root: &Path, target: &str, budget: Duration, seed: u64) -> Report {
    let mut corpus = seeds(root, target);
    let seeds = corpus.len();
    let dictionary = dictionary(target);
    let mut rng = Rng::new(seed ^ fnv(target.as_bytes()));
    let mut outcomes = HashSet::new();
    let mut crashed = HashSet::new();
    let mut executions = 0u64;
    let mut accepted = 0u64;
    let start = Instant::now();
    // The seeds themselves first: each must run cleanly too.
    let mut queue: Vec<Vec<u8>> = corpus.clone();
    while start.elapsed() < budget || !queue.is_empty() {
        let input = match queue.pop() {
            Some(input) => input,
            None => mutate(&mut rng, &corpus, &dictionary, target),
        };
        executions += 1;
        match panic::catch_unwind(AssertUnwindSafe(|| run(target, &input))) {
            Ok(outcome) => {
                accepted += u64::from(outcome.starts_with("ok") || outcome.starts_with("parsed"));
                if outcomes.insert(fnv(outcome.as_bytes())) && corpus.len() < MAX_CORPUS {
                    corpus.push(input);
                }
            }
            Err(payload) => {
                let message = payload
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_else(|| "(non-string panic)".into());
                let location = LAST_PANIC.with(|p| p.borrow().clone());
                if crashed.insert(location.clone()) {
                    let path = save_crash(root, target, &input);
                    println!("{target}: CRASH at {location}: {message}\n  input saved as {}", path.display());
                }
            }
        }
    }
    Report {
        executions,
        crashes: crashed.len(),
        accepted,
        seeds,
        corpus: corpus.len(),
        outcomes: outcomes.len(),
        elapsed: start.elapsed(),
    }
}

/// Runs one input; the returned string names the outcome class. Panics (the parser's, or a broken property's)
/// are what the fuzzer looks for.
fn run(target: &str, input: &[u8]) -> String {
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
fn grid_mesh() -> Mesh {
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

/// An outcome class: the message with the text between its first and last quote (``` ` ``` or `"`) dropped
/// and digit runs blanked, and what follows ` found ` dropped, so `line 3` and `line 4`, or two different bad tokens, are one class.
fn class(message: &str) -> String {
    let is_quote = |c: char| c == '`' || c == '"';
    let mut kept = match (message.find(is_quote), message.rfind(is_quote)) {
        // After the last quote, a few words only: a message may end in a printed JSON value.
        (Some(a), Some(b)) if a < b => {
            let tail: Vec<&str> = message[b..]
                .split(|c: char| !c.is_alphabetic())
                .filter(|w| w.len() >= 3 && w.len() <= 12)
                .take(4)
                .collect();
            format!("{}`{}", &message[..a + 1], tail.join(" "))
        }
        _ => message.to_string(),
    };
    // "..., found VALUE" quotes the input's JSON value unquoted.
    if let Some(at) = kept.find(" found ") {
        kept.truncate(at + " found".len());
    }
    let mut out = String::new();
    for c in kept.chars().take(160) {
        if c.is_ascii_digit() {
            if !out.ends_with('#') {
                out.push('#');
            }
        } else {
            out.push(c);
        }
    }
    out
}

fn seeds(root: &Path, target: &str) -> Vec<Vec<u8>> {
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
fn tiny_config() -> Config {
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
fn with_refine(file: &[u8], value: &str) -> Vec<u8> {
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

fn dictionary(target: &str) -> Vec<&'static [u8]> {
    let numbers: [&[u8]; 16] = [
        b"0",
        b"-1",
        b"1e39",
        b"-1e400",
        b"1e-50",
        b"nan",
        b"inf",
        b"4294967295",
        b"4294967296",
        b"18446744073709551615",
        b"18446744073709551616",
        b"9223372036854775807",
        b"-9223372036854775808",
        b"0.1",
        b"1.5e308",
        b"340282366920938463463374607431768211456",
    ];
    let json: [&[u8]; 12] = [b"{", b"}", b"[", b"]", b"\"", b",", b":", b"null", b"true", b"\\u0000", b"\\", b" "];
    let mut out: Vec<&'static [u8]> = numbers.to_vec();
    match target {
        "obj" => out.extend([
            b"v " as &[u8],
            b"f ",
            b"/",
            b"//",
            b"\n",
            b"\r",
            b"\t",
            b" ",
            b"#",
            b"vt ",
            b"vn ",
            b"f 1 2 3\n",
            b"f -1 -2 -3\n",
            b"v 1 2 3\n",
            b"\xc3\xa9",
        ]),
        "ply" => out.extend([
            b"ply\n" as &[u8],
            b"format ascii 1.0\n",
            b"format binary_little_endian 1.0\n",
            b"format binary_big_endian 1.0\n",
            b"element vertex ",
            b"element face ",
            b"property float ",
            b"property double ",
            b"property uchar ",
            b"property list uchar int vertex_indices\n",
            b"property list int uint vertex_index\n",
            b"end_header\n",
            b"comment ",
            b" nx\n",
            b"\n",
            b"\xff\xff\xff\x7f",
            b"\x00\x00\x80\x7f",
            b"\x03",
        ]),
        "gltf" => {
            out.extend(json);
            out.extend([
                b"\"accessors\"" as &[u8],
                b"\"bufferView\"",
                b"\"byteOffset\"",
                b"\"byteStride\"",
                b"\"count\"",
                b"\"componentType\"",
                b"5126",
                b"5125",
                b"5123",
                b"5121",
                b"\"VEC3\"",
                b"\"SCALAR\"",
                b"\"indices\"",
                b"\"POSITION\"",
                b"\"NORMAL\"",
                b"\"mode\"",
                b"\"nodes\"",
                b"\"children\"",
                b"\"matrix\"",
                b"\"scale\"",
                b"\"rotation\"",
                b"\"translation\"",
                b"\"skin\"",
                b"\"sparse\"",
                b"\"extensionsRequired\"",
                b"\"KHR_mesh_quantization\"",
                b"\"normalized\"",
                b"\"targets\"",
                b"\"data:application/octet-stream;base64,AAAA\"",
            ]);
        }
        "keys" => {
            out.extend(json);
            out.extend([
                b"\"fps\"" as &[u8],
                b"\"keys\"",
                b"\"time\"",
                b"\"handles\"",
                b"\"space\"",
                b"\"region\"",
                b"\"head\"",
                b"\"vertices\"",
                b"\"offset\"",
                b"[0, 0, 0]",
                b"1000",
                b"0.001",
            ]);
        }
        "handles" => {
            out.extend(json);
            out.extend([
                b"\"space\"" as &[u8],
                b"\"mesh\"",
                b"\"model\"",
                b"\"handles\"",
                b"\"vertices\"",
                b"\"region\"",
                b"\"sphere\"",
                b"\"center\"",
                b"\"radius\"",
                b"\"offset\"",
                b"\"target\"",
                b"\"head\"",
                b"\"tail\"",
                b"\"feet\"",
                b"\"back-right-foot\"",
                b"[0, 0, 0]",
                b"[143]",
                b"{\"vertices\": [1]}",
            ]);
        }
        "refine" => {
            out.extend(json);
            out.extend([
                b"\"method\"" as &[u8],
                b"\"arap\"",
                b"\"none\"",
                b"\"lambda\"",
                b"\"iterations\"",
                b"10000",
                b"10001",
            ]);
        }
        "model" => {
            out.extend(json);
            out.extend([
                b"\"dtype\"" as &[u8],
                b"\"F32\"",
                b"\"F16\"",
                b"\"BF16\"",
                b"\"F64\"",
                b"\"I64\"",
                b"\"shape\"",
                b"\"data_offsets\"",
                b"\"__metadata__\"",
                b"\"nsdp.format\"",
                b"\"nsdp.config\"",
                b"\"nsdp.output\"",
                b"\"nsdp.refine\"",
                b"\\\"",
                b"1000000000",
                b"[]",
                b"[0, 0]",
            ]);
        }
        _ => {}
    }
    out
}

fn mutate(rng: &mut Rng, corpus: &[Vec<u8>], dictionary: &[&[u8]], target: &str) -> Vec<u8> {
    let data = corpus[below(rng, corpus.len())].clone();
    if target == "ply" && below(rng, 2) == 0 {
        // Half the inputs keep the header and edit the body, so the edits reach the records.
        let marker = b"end_header\n";
        if let Some(at) = data.windows(marker.len()).position(|w| w == marker) {
            let split = at + marker.len();
            let body = data[split..].to_vec();
            let end = body.len();
            let mut out = data[..split].to_vec();
            out.extend(mutate_bytes(rng, body, end, corpus, dictionary, target));
            return out;
        }
    }
    if target == "gltf" && data.len() >= 20 && &data[..4] == b"glTF" && below(rng, 3) != 0 {
        // Most GLB inputs: edit the JSON chunk alone and write the chunk and file lengths back, so the edit
        // reaches the document instead of failing the container's checks.
        let json_len = u32::from_le_bytes(data[12..16].try_into().expect("4 bytes")) as usize;
        let end = 20usize.saturating_add(json_len).min(data.len());
        let mut json = mutate_bytes(rng, data[20..end].to_vec(), end - 20, corpus, dictionary, target);
        while !json.len().is_multiple_of(4) {
            json.push(b' ');
        }
        let mut out = data[..20].to_vec();
        out[12..16].copy_from_slice(&(json.len() as u32).to_le_bytes());
        out.extend_from_slice(&json);
        out.extend_from_slice(&data[end..]);
        let total = out.len() as u32;
        out[8..12].copy_from_slice(&total.to_le_bytes());
        return out;
    }
    if target != "model" || data.len() < 8 || below(rng, 4) == 0 {
        let end = data.len();
        return mutate_bytes(rng, data, end, corpus, dictionary, target);
    }
    // Model files are mostly tensor bytes. Most inputs: mutate the JSON header alone and write its length back,
    // so the edit reaches the metadata and tensor table instead of failing the length check.
    let n = u64::from_le_bytes(data[..8].try_into().expect("8 bytes"));
    let end = n.saturating_add(8).min(data.len() as u64) as usize;
    if below(rng, 3) == 0 {
        return mutate_bytes(rng, data, end, corpus, dictionary, target);
    }
    let header = mutate_bytes(rng, data[8..end].to_vec(), end - 8, corpus, dictionary, "header");
    let mut out = (header.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&header);
    out.extend_from_slice(&data[end..]);
    out
}

/// Byte-level edits of `data`, most of them before `header_end` (the model's header; else the whole input).
fn mutate_bytes(
    rng: &mut Rng,
    mut data: Vec<u8>,
    header_end: usize,
    corpus: &[Vec<u8>],
    dictionary: &[&[u8]],
    target: &str,
) -> Vec<u8> {
    let rounds = 1 + below(rng, 4) + if below(rng, 8) == 0 { below(rng, 16) } else { 0 };
    for _ in 0..rounds {
        let limit = if below(rng, 10) < 9 { header_end.min(data.len()) } else { data.len() };
        let pos = |rng: &mut Rng, len: usize| if len == 0 { 0 } else { below(rng, len + 1) };
        match below(rng, 9) {
            0 if !data.is_empty() && limit > 0 => {
                let i = below(rng, limit);
                data[i] ^= 1 << below(rng, 8);
            }
            1 if !data.is_empty() && limit > 0 => {
                let i = below(rng, limit);
                const INTERESTING: [u8; 14] =
                    [0, 0xff, 0x7f, 0x80, b'0', b'9', b'-', b'+', b'.', b'e', b'"', b'\n', b' ', b'/'];
                data[i] =
                    if below(rng, 2) == 0 { INTERESTING[below(rng, INTERESTING.len())] } else { rng.next_u64() as u8 };
            }
            2 => {
                let at = pos(rng, limit);
                let n = 1 + below(rng, 8);
                let bytes: Vec<u8> = (0..n).map(|_| rng.next_u64() as u8).collect();
                data.splice(at..at, bytes);
            }
            3 if !data.is_empty() => {
                let at = below(rng, limit.max(1)).min(data.len() - 1);
                let n = (1 + below(rng, 16)).min(data.len() - at);
                data.drain(at..at + n);
            }
            4 if !data.is_empty() => {
                // Duplicate a range somewhere else.
                let a = below(rng, data.len());
                let n = (1 + below(rng, 64)).min(data.len() - a);
                let piece = data[a..a + n].to_vec();
                let at = pos(rng, limit);
                data.splice(at..at, piece);
            }
            5 => {
                // Splice: our head, another input's tail.
                let other = &corpus[below(rng, corpus.len())];
                let a = pos(rng, data.len());
                let b = pos(rng, other.len());
                data.truncate(a);
                data.extend_from_slice(&other[b..]);
            }
            6 | 7 => {
                let token = dictionary[below(rng, dictionary.len())];
                let at = pos(rng, limit);
                if below(rng, 2) == 0 || data.is_empty() {
                    data.splice(at..at, token.iter().copied());
                } else {
                    // Overwrite a run of digits or letters at `at` with the token.
                    let at = at.min(data.len() - 1);
                    let end = data[at..].iter().position(|c| !c.is_ascii_alphanumeric()).map_or(data.len(), |e| at + e);
                    data.splice(at..end.max(at + 1).min(data.len()), token.iter().copied());
                }
            }
            _ => {
                if target == "model" && data.len() >= 8 {
                    // Nudge the header length.
                    let n = u64::from_le_bytes(data[..8].try_into().expect("8 bytes"));
                    let choices = [n.wrapping_add(1), n.wrapping_sub(1), n.wrapping_add(8), 0, u64::MAX, 1 << 40];
                    let v = choices[below(rng, choices.len())];
                    data[..8].copy_from_slice(&v.to_le_bytes());
                } else if !data.is_empty() {
                    data.truncate(below(rng, data.len()));
                }
            }
        }
        data.truncate(MAX_LEN.max(header_end));
    }
    data
}

fn below(rng: &mut Rng, n: usize) -> usize {
    if n == 0 {
        0
    } else {
        (rng.next_u64() % n as u64) as usize
    }
}

fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

fn save_crash(root: &Path, target: &str, input: &[u8]) -> PathBuf {
    let dir = root.join("crashes").join(target);
    let path = dir.join(format!("{:016x}", fnv(input)));
    if let Err(e) = std::fs::create_dir_all(&dir).and_then(|()| std::fs::write(&path, input)) {
        println!("{target}: could not save the crash input to {}: {e}", path.display());
    }
    path
}

thread_local! {
    static LAST_PANIC: std::cell::RefCell<String> = const { std::cell::RefCell::new(String::new()) };
}

/// Panics are expected here: record where, print nothing.
fn quiet_panics() {
    panic::set_hook(Box::new(|info| {
        let location = info.location().map(|l| format!("{}:{}", l.file(), l.line())).unwrap_or_default();
        LAST_PANIC.with(|p| *p.borrow_mut() = location);
    }));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_seed_runs_clean_and_the_model_seeds_load() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        for target in TARGETS {
            // A zero budget runs the seeds only.
            let report = fuzz(root, target, Duration::ZERO, 1);
            assert_eq!(report.crashes, 0, "{target}");
            assert_eq!(report.executions as usize, report.seeds, "{target}");
        }
        for seed in seeds(root, "model") {
            assert!(run("model", &seed).starts_with("ok"), "{}", run("model", &seed));
        }
        assert!(run("obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").starts_with("ok"));
    }

    #[test]
    fn outcome_classes_ignore_numbers_and_quoted_text() {
        assert_eq!(class("line 3: vertex coordinate `x` is not a number"), "line #: vertex coordinate ``not number");
        assert_eq!(
            class("line 44: vertex coordinate `y``z` is not a number"),
            class("line 4: vertex coordinate `x` is not a number")
        );
    }
}
