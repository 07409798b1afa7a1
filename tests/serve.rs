//! `nsdp serve` over real HTTP (SPEC 10): a server on a free port of 127.0.0.1, the golden mesh uploaded,
//! deformed with each method and compared byte for byte with `nsdp deform`; and every request the server
//! must refuse (wrong Host or Origin, oversize body, malformed JSON or OBJ, unknown session) answered with a
//! 4xx and a message while the server goes on.

mod common;

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::PathBuf;
use std::process::Command;
use std::sync::OnceLock;

use common::{golden_path, temp_dir, Golden};
use nsdp::pipeline::Deformer;
use nsdp::serve::{Config, DeformReply, Limits, Server};
use nsdp::{Format, Mesh};
use serde_json::{json, Value};

fn model_path() -> PathBuf {
    golden_path("small.model.safetensors")
}

/// Starts a server with the small golden model and `limits` on a free port; its address.
fn start(limits: Limits) -> SocketAddr {
    let deformer = Deformer::new(nsdp::load_model(Some(&model_path())).unwrap());
    let refine = nsdp::refine::Refine::of_model(deformer.model()).unwrap();
    let mut config = Config::new(refine);
    config.port = 0;
    config.limits = limits;
    config.mesh = Some(("golden.obj".into(), golden_obj().into_bytes()));
    let server = Server::bind(deformer, config).expect("bind");
    let addr = server.addr();
    assert!(addr.ip().is_loopback() && addr.port() != 0);
    std::thread::spawn(move || server.run());
    addr
}

/// The server most tests share (default limits).
fn server() -> SocketAddr {
    static ADDR: OnceLock<SocketAddr> = OnceLock::new();
    *ADDR.get_or_init(|| start(Limits::default()))
}

fn golden_obj() -> String {
    let golden = Golden::load("mesh-small.safetensors");
    let mesh = Mesh {
        vertices: golden.points("mesh.vertices"),
        faces: golden.idx("mesh.faces").chunks_exact(3).map(|f| [f[0], f[1], f[2]]).collect(),
    };
    mesh.to_obj_string()
}

fn golden_handles() -> Value {
    serde_json::from_str(&Golden::load("mesh-small.safetensors").metadata["handles_json"]).unwrap()
}

/// One HTTP/1.0 request (the reply is not chunked and the connection closes); status and body.
fn http(addr: SocketAddr, method: &str, path: &str, headers: &[(&str, String)], body: &[u8]) -> (u16, Vec<u8>) {
    let mut stream = TcpStream::connect(addr).unwrap();
    let mut head = format!("{method} {path} HTTP/1.0\r\nContent-Length: {}\r\n", body.len());
    for (name, value) in headers {
        head.push_str(&format!("{name}: {value}\r\n"));
    }
    head.push_str("\r\n");
    stream.write_all(head.as_bytes()).unwrap();
    // Written from another thread: a server that refuses a large body answers before reading it.
    let mut writer = stream.try_clone().unwrap();
    let body = body.to_vec();
    let sender = std::thread::spawn(move || {
        let _ = writer.write_all(&body);
    });
    let mut reply = Vec::new();
    let _ = stream.read_to_end(&mut reply);
    let _ = sender.join();
    let end = reply.windows(4).position(|w| w == b"\r\n\r\n").expect("a complete reply");
    let status = String::from_utf8_lossy(&reply[..end]).split(' ').nth(1).unwrap().parse().unwrap();
    (status, reply[end + 4..].to_vec())
}

fn host(addr: SocketAddr) -> Vec<(&'static str, String)> {
    vec![("Host", addr.to_string())]
}

fn post(addr: SocketAddr, path: &str, body: &[u8]) -> (u16, Vec<u8>) {
    http(addr, "POST", path, &host(addr), body)
}

fn error_of(body: &[u8]) -> String {
    let v: Value = serde_json::from_slice(body).expect("a JSON error");
    v["error"].as_str().expect("an error message").to_string()
}

fn open_session(addr: SocketAddr) -> (String, Value) {
    let (status, body) = post(addr, "/api/mesh", golden_obj().as_bytes());
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
    let reply: Value = serde_json::from_slice(&body).unwrap();
    (reply["session"].as_str().unwrap().to_string(), reply)
}

/// `nsdp deform` of the golden mesh and handles with `extra` arguments: the output file's bytes.
fn cli_output(name: &str, extra: &[&str]) -> Vec<u8> {
    let dir = temp_dir(&format!("serve-{name}"));
    let (mesh, handles, out) = (dir.join("mesh.obj"), dir.join("handles.json"), dir.join("out.obj"));
    std::fs::write(&mesh, golden_obj()).unwrap();
    std::fs::write(&handles, golden_handles().to_string()).unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_nsdp"))
        .args(["deform", "--mesh", mesh.to_str().unwrap(), "--handles", handles.to_str().unwrap()])
        .args(["-o", out.to_str().unwrap(), "-q"])
        .args(extra)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    std::fs::read(&out).unwrap()
}

#[test]
fn the_page_and_its_files_are_served_from_the_binary() {
    let addr = server();
    for (path, kind) in [("/", "<canvas"), ("/app.js", "requestDeform"), ("/style.css", "#panel")] {
        let (status, body) = http(addr, "GET", path, &host(addr), b"");
        assert_eq!(status, 200, "{path}");
        assert!(String::from_utf8_lossy(&body).contains(kind), "{path}");
    }
    let (status, body) = http(addr, "GET", "/api/info", &host(addr), b"");
    assert_eq!(status, 200);
    let info: Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(info["mesh"], "golden.obj");
    assert_eq!(info["methods"], json!(["nsdp", "raw", "arap", "harmonic"]));
    let (status, body) = http(addr, "GET", "/api/initial", &host(addr), b"");
    assert_eq!((status, String::from_utf8(body).unwrap()), (200, golden_obj()));
}

#[test]
fn deformations_over_http_are_the_bytes_nsdp_deform_writes() {
    let addr = server();
    let (session, opened) = open_session(addr);
    let faces = opened["faces"].as_array().unwrap().len() / 3;
    assert_eq!(
        opened["vertices"].as_array().unwrap().len() / 3,
        golden_obj().lines().filter(|l| l.starts_with("v ")).count()
    );
    assert!(opened["regions"]["head"].as_array().is_some());
    let model = model_path().display().to_string();
    for (method, extra) in [
        ("nsdp", vec!["--model", model.as_str()]),
        ("raw", vec!["--model", model.as_str(), "--refine", "none"]),
        ("arap", vec!["--method", "arap"]),
    ] {
        let request = json!({"session": session, "method": method, "handles": golden_handles()}).to_string();
        let (status, body) = post(addr, "/api/deform", request.as_bytes());
        assert_eq!(status, 200, "{method}: {}", String::from_utf8_lossy(&body));
        let reply = DeformReply::decode(&body).unwrap();
        assert_eq!(reply.info["method"], method);
        assert!(reply.info["after"]["count"].as_u64().unwrap() > 0 && reply.info["ms"].as_f64().is_some());
        let expected = cli_output(method, &extra);
        let mesh_faces = Mesh::parse_obj(&golden_obj()).unwrap().faces;
        assert_eq!(mesh_faces.len(), faces);
        let got = Mesh { vertices: reply.vertices, faces: mesh_faces }.to_obj_string();
        assert!(got.as_bytes() == expected.as_slice(), "{method}: the server's positions differ from nsdp deform's");
        let (status, exported) = post(addr, "/api/export.obj", request.as_bytes());
        assert_eq!(status, 200);
        assert!(exported == expected, "{method}: export.obj differs from nsdp deform's output");
    }
}

#[test]
fn every_format_opens_and_exports_the_bytes_nsdp_deform_writes() {
    let addr = server();
    let dir = temp_dir("serve-formats");
    let mesh = Mesh::parse_obj(&golden_obj()).unwrap();
    let handles = json!({"handles": [{"vertices": [0, 1, 2], "offset": [0.0, 0.02, 0.05]}, {"vertices": [100, 101]}]});
    let handles_path = dir.join("handles.json");
    std::fs::write(&handles_path, handles.to_string()).unwrap();
    let model = model_path().display().to_string();
    for format in [Format::Obj, Format::Ply, Format::Gltf, Format::Glb] {
        let ext = format.extension();
        let file = dir.join(format!("mesh.{ext}"));
        let bytes = nsdp::encode_plain(format, &mesh);
        std::fs::write(&file, &bytes).unwrap();
        let (status, body) = post(addr, "/api/mesh", &bytes);
        assert_eq!(status, 200, "{ext}: {}", String::from_utf8_lossy(&body));
        let opened: Value = serde_json::from_slice(&body).unwrap();
        assert_eq!(opened["format"], ext);
        let request = json!({"session": opened["session"], "method": "nsdp", "handles": handles}).to_string();
        for (path, out_ext) in [("/api/export", ext), ("/api/export.obj", "obj")] {
            let (status, exported) = post(addr, path, request.as_bytes());
            assert_eq!(status, 200, "{ext} {path}: {}", String::from_utf8_lossy(&exported));
            let out = dir.join(format!("out-{ext}.{out_ext}"));
            let run = nsdp_cli(&["deform", "--mesh", s(&file), "--handles", s(&handles_path), "-o", s(&out)], &model);
            assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
            assert!(exported == std::fs::read(&out).unwrap(), "{ext} {path}: differs from nsdp deform's {out_ext}");
        }
    }
    let (status, body) = post(addr, "/api/mesh", b"ply\nformat ascii 1.0\nelement vertex 2\n");
    assert_eq!(status, 400);
    assert!(error_of(&body).contains("not valid PLY"), "{}", error_of(&body));
}

fn s(p: &std::path::Path) -> &str {
    p.to_str().unwrap()
}

/// The `nsdp` binary with `args` and the small golden model, quietly.
fn nsdp_cli(args: &[&str], model: &str) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_nsdp")).args(args).args(["--model", model, "-q"]).output().unwrap()
}

#[test]
fn requests_from_other_hosts_or_origins_are_refused() {
    let addr = server();
    let rebound = vec![("Host", format!("attacker.example:{}", addr.port()))];
    let (status, body) = http(addr, "GET", "/", &rebound, b"");
    assert_eq!(status, 403);
    assert!(error_of(&body).contains("does not name this server"));
    let (status, _) = http(addr, "GET", "/api/info", &[], b"");
    assert_eq!(status, 403, "no Host header");
    let (status, _) = http(addr, "GET", "/", &[("Host", format!("localhost:{}", addr.port()))], b"");
    assert_eq!(status, 200, "localhost names a loopback server");
    let mut cross = host(addr);
    cross.push(("Origin", "http://attacker.example".into()));
    let (status, body) = http(addr, "POST", "/api/mesh", &cross, golden_obj().as_bytes());
    assert_eq!(status, 403);
    assert!(error_of(&body).contains("attacker.example"));
}

#[test]
fn bad_requests_get_a_4xx_with_a_message_and_the_server_goes_on() {
    let addr = server();
    let (session, _) = open_session(addr);
    let deform = |request: &str| {
        let (status, body) = post(addr, "/api/deform", request.as_bytes());
        (status, error_of(&body))
    };
    let handles = golden_handles();
    let cases = [
        ("{not json".to_string(), 400, "not valid JSON"),
        ("[1, 2]".to_string(), 400, "JSON object"),
        (json!({"session": session, "handles": handles, "path": "/etc/passwd"}).to_string(), 400, "unknown key `path`"),
        (json!({"session": session, "method": "magic", "handles": handles}).to_string(), 400, "`method`"),
        (json!({"session": session}).to_string(), 400, "missing `handles`"),
        (
            json!({"session": session, "handles": {"handles": [{"vertices": [999999]}]}}).to_string(),
            400,
            "out of range",
        ),
        (json!({"session": session, "handles": {"handles": [{"region": "wings"}]}}).to_string(), 400, "unknown region"),
        (json!({"session": "0123456789abcdef", "handles": handles}).to_string(), 404, "unknown session"),
    ];
    for (request, want, says) in cases {
        let (status, message) = deform(&request);
        assert_eq!(status, want, "{request}: {message}");
        assert!(message.contains(says), "{request}: `{message}` lacks `{says}`");
    }
    let (status, body) = post(addr, "/api/mesh", b"v 0 0 0\nf 1 2 3\n");
    assert_eq!(status, 400);
    assert!(error_of(&body).contains("not valid OBJ"));
    let (status, _) = http(addr, "GET", "/api/deform", &host(addr), b"");
    assert_eq!(status, 405);
    let (status, body) = http(addr, "GET", "/../Cargo.toml", &host(addr), b"");
    assert_eq!(status, 404, "{}", String::from_utf8_lossy(&body));
    // Still serving.
    let (status, _) = post(addr, "/api/deform", json!({"session": session, "handles": handles}).to_string().as_bytes());
    assert_eq!(status, 200);
}

#[test]
fn oversize_bodies_and_meshes_are_refused_and_old_sessions_closed() {
    let limits = Limits { max_body: 128 << 10, max_vertices: 100_000, max_faces: 200_000, max_sessions: 1 };
    let addr = start(limits);
    let (status, body) = post(addr, "/api/mesh", &vec![b' '; 300 << 10]);
    assert_eq!(status, 413);
    assert!(error_of(&body).contains("at most 131072 bytes"), "{}", error_of(&body));
    let small = Limits { max_vertices: 10, ..limits };
    let addr_small = start(small);
    let (status, body) = post(addr_small, "/api/mesh", golden_obj().as_bytes());
    assert_eq!(status, 413);
    assert!(error_of(&body).contains("at most 10"), "{}", error_of(&body));
    // One session kept: opening a second closes the first.
    let (first, _) = open_session(addr);
    let (second, _) = open_session(addr);
    let request = |s: &str| json!({"session": s, "method": "raw", "handles": golden_handles()}).to_string();
    assert_eq!(post(addr, "/api/deform", request(&first).as_bytes()).0, 404);
    assert_eq!(post(addr, "/api/deform", request(&second).as_bytes()).0, 200);
}

#[test]
fn nsdp_serve_prints_its_url_and_refuses_bad_options() {
    let dir = temp_dir("serve-cli");
    let (mesh, bad) = (dir.join("mesh.obj"), dir.join("bad.obj"));
    std::fs::write(&mesh, golden_obj()).unwrap();
    std::fs::write(&bad, "v 0 0 0\nf 1 2 3\n").unwrap();
    let model = model_path();
    let mut child = Command::new(env!("CARGO_BIN_EXE_nsdp"))
        .args(["serve", "--port", "0", "--mesh", mesh.to_str().unwrap(), "--model", model.to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufRead::read_line(&mut std::io::BufReader::new(child.stdout.take().unwrap()), &mut line).unwrap();
    let url = line.split_whitespace().find(|w| w.starts_with("http://127.0.0.1:")).expect(&line).to_string();
    let addr: SocketAddr = url.trim_start_matches("http://").trim_end_matches('/').parse().unwrap();
    let (status, body) = http(addr, "GET", "/api/info", &host(addr), b"");
    let _ = child.kill();
    let _ = child.wait();
    assert_eq!(status, 200);
    assert_eq!(serde_json::from_slice::<Value>(&body).unwrap()["mesh"], "mesh.obj");
    for (args, says) in [
        (vec!["serve", "--mesh", bad.to_str().unwrap()], "bad.obj"),
        (vec!["serve", "--host", "example.com", "--port", "0"], "not an IP address"),
    ] {
        let run = Command::new(env!("CARGO_BIN_EXE_nsdp")).args(&args).output().unwrap();
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert_eq!(run.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(says) && stderr.trim_end().lines().count() == 1, "{args:?}: {stderr}");
    }
}

#[test]
fn a_preview_refines_the_last_prediction_without_the_network() {
    let addr = server();
    let (session, _) = open_session(addr);
    let deform = |method: &str, preview: bool| {
        let request = json!({"session": session, "method": method, "handles": golden_handles(), "preview": preview});
        let (status, body) = post(addr, "/api/deform", request.to_string().as_bytes());
        assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
        DeformReply::decode(&body).unwrap()
    };
    // No prediction yet: the network runs.
    let first = deform("nsdp", true);
    assert_eq!(first.info["preview"], false);
    let full = deform("nsdp", false);
    assert_eq!(full.vertices, first.vertices);
    // The same handles refined from the cached prediction: the full result, without the network.
    let preview = deform("nsdp", true);
    assert_eq!(preview.info["preview"], true);
    assert_eq!(preview.vertices, full.vertices);
    assert_eq!(deform("nsdp", true).vertices, full.vertices, "again, on the factorisation kept from the first");
    assert_eq!(deform("raw", true).info["preview"], false, "only nsdp has a refinement to preview");
    let (status, body) = post(
        addr,
        "/api/deform",
        json!({"session": session, "handles": golden_handles(), "preview": 1}).to_string().as_bytes(),
    );
    assert_eq!(status, 400);
    assert!(error_of(&body).contains("`preview`"));
}

#[test]
fn a_rotating_handle_previews_and_exports_what_nsdp_deform_writes() {
    let addr = server();
    let (session, _) = open_session(addr);
    let handles = json!({"space": "mesh", "handles": [
        {"region": "head", "offset": [0.0, 0.0, 0.01], "rotate": {"axis": [0, 0.2, 1], "degrees": 50}},
        {"region": "tail"}]});
    let request = |preview: bool| json!({"session": session, "method": "nsdp", "handles": handles, "preview": preview});
    let deform = |preview: bool| {
        let (status, body) = post(addr, "/api/deform", request(preview).to_string().as_bytes());
        assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
        DeformReply::decode(&body).unwrap()
    };
    let full = deform(false);
    // The drag path (the refinement alone, on the kept factorisation) seeds the same rotations.
    let preview = deform(true);
    assert_eq!(preview.info["preview"], true);
    assert_eq!(preview.vertices, full.vertices);
    let dir = temp_dir("serve-rotate");
    let (mesh, file, out) = (dir.join("mesh.obj"), dir.join("handles.json"), dir.join("out.obj"));
    std::fs::write(&mesh, golden_obj()).unwrap();
    std::fs::write(&file, handles.to_string()).unwrap();
    let model = model_path();
    let run = nsdp_cli(&["deform", "--mesh", s(&mesh), "--handles", s(&file), "-o", s(&out)], s(&model));
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let (status, exported) = post(addr, "/api/export.obj", request(false).to_string().as_bytes());
    assert_eq!(status, 200);
    assert!(exported == std::fs::read(&out).unwrap(), "export.obj of a rotating handle differs from nsdp deform's");
}

/// Deformations sent at once to one session of the socket-free API (serve::Api, the server's own handlers and
/// scheduler), each from a thread of its own: every one is answered 200; one that ran is the deformation of its
/// own handles (as a lone request computes it), one that waited while a newer one arrived is that newer one's
/// deformation, flagged `superseded` (SPEC 10, src/serve/schedule.rs).
#[test]
fn concurrent_deformations_are_answered_alone_or_with_a_newer_request_of_their_session() {
    let api = || {
        let deformer = Deformer::new(nsdp::load_model(Some(&model_path())).unwrap());
        let refine = nsdp::refine::Refine::of_model(deformer.model()).unwrap();
        nsdp::serve::Api::new(deformer, Config::new(refine))
    };
    let open = |api: &nsdp::serve::Api| {
        let reply = api.handle("POST", "/api/mesh", golden_obj().as_bytes());
        assert_eq!(reply.status(), 200, "{}", String::from_utf8_lossy(reply.body()));
        let info: Value = serde_json::from_slice(reply.body()).unwrap();
        info["session"].as_str().unwrap().to_string()
    };
    let request = |session: &str, i: usize| {
        let mut handles = golden_handles();
        handles["handles"][0]["offset"][1] = json!(-0.05 * (1.0 + i as f64 / 10.0));
        json!({"session": session, "method": "nsdp", "handles": handles}).to_string()
    };
    let deformed = |reply: &nsdp::serve::Reply| {
        assert_eq!(reply.status(), 200, "{}", String::from_utf8_lossy(reply.body()));
        DeformReply::decode(reply.body()).unwrap()
    };
    const N: usize = 8;
    let (alone, alone_session) = {
        let api = api();
        let session = open(&api);
        (api, session)
    };
    let expected: Vec<_> = (0..N)
        .map(|i| deformed(&alone.handle("POST", "/api/deform", request(&alone_session, i).as_bytes())).vertices)
        .collect();
    let together = api();
    let session = open(&together);
    let replies: Vec<_> = std::thread::scope(|scope| {
        let sent: Vec<_> = (0..N)
            .map(|i| {
                let body = request(&session, i);
                let api = &together;
                scope.spawn(move || api.handle("POST", "/api/deform", body.as_bytes()))
            })
            .collect();
        sent.into_iter().map(|t| t.join().unwrap()).collect()
    });
    let mut ran = 0;
    for (i, reply) in replies.iter().enumerate() {
        let reply = deformed(reply);
        if reply.info["superseded"] == json!(false) {
            assert_eq!(reply.vertices, expected[i], "request {i} ran: its own handles' deformation");
            ran += 1;
        } else {
            assert_eq!(reply.info["superseded"], json!(true));
            let by = expected.iter().position(|e| *e == reply.vertices);
            assert!(by.is_some_and(|j| j != i), "request {i} was superseded: another request's deformation");
        }
    }
    assert!(ran >= 1, "the newest request of the session runs");
}
