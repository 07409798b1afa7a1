//! The `api` target: requests to the editor's HTTP API through [`nsdp::serve::Api`], the server's own body
//! limit, routing and handlers without sockets, on a tiny model: `POST /api/mesh` with OBJ, PLY, glTF and GLB
//! bodies, `POST /api/deform`, `/api/export` and `/api/export.obj` with JSON requests, `GET /api/info`.
//!
//! An input is a request line `METHOD PATH` and a newline, then the body. In a body, `@0` … `@3` stand for
//! the sessions opened when the target starts (the 144-vertex grid mesh as OBJ, PLY and GLB, and the skinned
//! GLB seed), so deformations reach the networks and the solvers. Uploads go to a second server of their own,
//! so they never close those sessions. Properties: no reply is a 500 (an internal error, which no request
//! should cause); every refusal is a 4xx with a JSON `{"error": message}`; an accepted upload describes a
//! mesh (indices in range); a deformation reply decodes with one finite position per vertex of its session;
//! an export parses back as a mesh with the session's faces.

use std::path::Path;

use nsdp::pipeline::Deformer;
use nsdp::refine::{Energy, Refine};
use nsdp::serve::{Api, Config, DeformReply, Reply};
use nsdp_geom::{encode_plain, parse_mesh, Format};
use nsdp_nn::Model;
use serde_json::{json, Value};

use crate::outcome::class;
use crate::targets;

/// The two servers and the sessions opened on the first.
struct State {
    /// Takes the deformations and exports (and everything but uploads).
    sessions: Api,
    /// Takes the uploads.
    uploads: Api,
    /// Per placeholder `@n`: the session id, its vertex and face counts.
    opened: Vec<(String, usize, usize)>,
}

thread_local! {
    static STATE: State = State::new();
}

impl State {
    fn new() -> State {
        let server = || {
            let model = Model::from_bytes(&nsdp_nn::portable_model_file(&targets::tiny_config(), 7))
                .expect("the tiny model loads");
            Api::new(
                Deformer::new(model),
                Config::new(Refine::Arap { lambda: 0.5, iterations: 3, energy: Energy::Spokes }),
            )
        };
        let (sessions, uploads) = (server(), server());
        let opened = session_meshes()
            .iter()
            .map(|bytes| {
                let reply = sessions.handle("POST", "/api/mesh", bytes);
                assert_eq!(reply.status(), 200, "{}", String::from_utf8_lossy(reply.body()));
                let info: Value = serde_json::from_slice(reply.body()).expect("the upload reply is JSON");
                let id = info["session"].as_str().expect("a session id").to_string();
                let count = |key: &str| info[key].as_array().map_or(0, Vec::len) / 3;
                (id, count("vertices"), count("faces"))
            })
            .collect();
        State { sessions, uploads, opened }
    }

    /// `body` with each `@n` of an opened session replaced by its id.
    fn substitute(&self, body: &[u8]) -> Vec<u8> {
        let mut out = Vec::with_capacity(body.len() + 16);
        let mut i = 0;
        while i < body.len() {
            let slot = (body[i] == b'@').then(|| body.get(i + 1)).flatten().map(|d| d.wrapping_sub(b'0') as usize);
            match slot.and_then(|n| self.opened.get(n)) {
                Some((id, _, _)) => {
                    out.extend_from_slice(id.as_bytes());
                    i += 2;
                }
                None => {
                    out.push(body[i]);
                    i += 1;
                }
            }
        }
        out
    }

    fn session(&self, id: &str) -> Option<&(String, usize, usize)> {
        self.opened.iter().find(|(s, _, _)| s == id)
    }
}

/// The meshes of the sessions `@0` … `@3`.
fn session_meshes() -> Vec<Vec<u8>> {
    let grid = targets::grid_mesh();
    let skinned = include_bytes!("../corpus/gltf/rich_skinned.glb").to_vec();
    vec![grid.to_obj_string().into_bytes(), encode_plain(Format::Ply, &grid), encode_plain(Format::Glb, &grid), skinned]
}

/// Runs one request; its outcome class.
pub(crate) fn run(input: &[u8]) -> String {
    let (line, body) = match input.iter().position(|&b| b == b'\n') {
        Some(at) => (&input[..at], &input[at + 1..]),
        None => (input, &[][..]),
    };
    let line = String::from_utf8_lossy(line);
    let (method, path) = line.split_once(' ').unwrap_or((&line, ""));
    STATE.with(|state| {
        let body = state.substitute(body);
        let server = if path.starts_with("/api/mesh") { &state.uploads } else { &state.sessions };
        let reply = server.handle(method, path, &body);
        check(state, path, &body, &reply)
    })
}

/// The properties of `reply` to a request for `path` with `body`.
fn check(state: &State, path: &str, body: &[u8], reply: &Reply) -> String {
    let text = String::from_utf8_lossy(reply.body());
    assert_ne!(reply.status(), 500, "an internal error: {text}");
    let route = path.split('?').next().unwrap_or("");
    if reply.status() != 200 {
        assert!((400..500).contains(&reply.status()), "a refusal is a 4xx: {} {text}", reply.status());
        let error: Value = serde_json::from_slice(reply.body()).expect("a refusal is JSON");
        let message = error["error"].as_str().expect("a refusal says why");
        // The first words of the reason but paths: a mesh parser's or the JSON parser's details, or the path
        // of a 404, would make nearly every refused input new, and the corpus would fill with them.
        let reason =
            class(message.split_once(": ").filter(|(a, _)| a.starts_with("no such page")).map_or(message, |p| p.0));
        let reason: Vec<&str> = reason.split(' ').filter(|w| !w.contains('/')).take(6).collect();
        return format!("{} {}", reply.status(), reason.join(" "));
    }
    match route {
        "/api/mesh" => {
            let info: Value = serde_json::from_slice(reply.body()).expect("an upload reply is JSON");
            let vertices = info["vertices"].as_array().expect("vertices").len();
            let faces = info["faces"].as_array().expect("faces");
            assert!(vertices.is_multiple_of(3) && faces.len().is_multiple_of(3) && !faces.is_empty(), "flat triples");
            assert!(faces.iter().all(|f| f.as_u64().is_some_and(|i| (i as usize) < vertices / 3)), "indices in range");
            assert!(info["session"].is_string(), "a session id");
            format!("ok mesh {}", info["format"])
        }
        "/api/deform" => {
            let decoded = DeformReply::decode(reply.body()).expect("a deformation reply decodes");
            let (_, vertices, _) = requested(state, body).expect("an answered request names an opened session");
            assert_eq!(decoded.vertices.len(), *vertices, "one position per vertex");
            assert!(decoded.vertices.iter().flatten().all(|c| c.is_finite()), "finite positions");
            format!("ok deform {} {}", decoded.info["method"], decoded.info["preview"])
        }
        "/api/export" | "/api/export.obj" => {
            let format = Format::sniff(reply.body());
            let name = format!("export.{}", format.extension());
            let (mesh, _) = parse_mesh(reply.body(), format, Path::new(&name)).expect("an export parses back");
            let (_, vertices, faces) = requested(state, body).expect("an answered request names an opened session");
            assert_eq!((mesh.vertices.len(), mesh.faces.len()), (*vertices, *faces), "the session's mesh");
            format!("ok export {}", format.name())
        }
        _ => format!("ok {route}"),
    }
}

/// The opened session a deformation request names.
fn requested<'a>(state: &'a State, body: &[u8]) -> Option<&'a (String, usize, usize)> {
    let request: Value = serde_json::from_slice(body).ok()?;
    state.session(request.get("session")?.as_str()?)
}

/// Requests built from the other targets' seeds: every mesh seed uploaded, every handle file sent to each
/// session with one method after another, as previews and exports too, and the info page.
pub(crate) fn seeds(root: &Path) -> Vec<Vec<u8>> {
    let request = |line: &str, body: &[u8]| [format!("{line}\n").as_bytes(), body].concat();
    let mut out = Vec::new();
    for format in ["obj", "ply", "gltf"] {
        for mesh in targets::seeds(root, format) {
            out.push(request("POST /api/mesh", &mesh));
        }
    }
    let methods = ["nsdp", "raw", "arap", "harmonic"];
    for (i, handles) in targets::seeds(root, "handles").iter().enumerate() {
        let Ok(handles) = serde_json::from_slice::<Value>(handles) else { continue };
        for session in 0..4 {
            let method = methods[(i + session) % methods.len()];
            let body = json!({"session": format!("@{session}"), "method": method, "handles": handles});
            out.push(request("POST /api/deform", body.to_string().as_bytes()));
        }
        let preview = json!({"session": "@0", "handles": handles, "preview": true});
        out.push(request("POST /api/deform", preview.to_string().as_bytes()));
        let export = json!({"session": format!("@{}", i % 4), "method": "raw", "handles": handles});
        out.push(request("POST /api/export", export.to_string().as_bytes()));
        out.push(request("POST /api/export.obj", export.to_string().as_bytes()));
    }
    out.push(request("GET /api/info", b""));
    out
}
