//! The editor's API: sessions of canonicalised meshes (the backward network runs once per upload) and their
//! deformations (the forward network and the refinement, once per request).
//!
//! - `GET /api/info`: the model's refinement, the methods, the limits, the name of the `--mesh` if any.
//! - `GET /api/initial`: the `--mesh` file's bytes (404 without one).
//! - `POST /api/mesh`, a mesh file's bytes (OBJ, PLY, glTF with embedded buffers, GLB: told apart by their
//!   content, [`Format::sniff`]) → `{session, format, up, vertices, faces, regions, cloud, ms, queued_ms}` (flat arrays;
//!   `regions`: the vertex indices of each SPEC 5 region preset). The model-space up axis is the format's
//!   convention, as for `nsdp deform` without `--up`, so an exported handle file replays on the same file.
//! - `POST /api/deform`, `{session, method, handles}` (`method`: `nsdp` = network + the model's refinement,
//!   `raw` = the network's field, `arap` / `harmonic` = the baselines; `handles`: a SPEC 5 handle file) →
//!   a [`DeformReply`].
//!   With `"preview": true` (`nsdp` only, what the page sends while a handle is dragged) the network does
//!   not run: its latest prediction on the session is refined toward the new handle positions (the
//!   refinement alone, its factorisation kept while the handle set stays the same: tens of ms); the reply's
//!   `preview` says whether that happened.
//! - `POST /api/export`, the same request → the deformed mesh in the uploaded file's format, the bytes
//!   `nsdp deform --mesh FILE -o OUT.<same extension>` writes; `POST /api/export.obj` → as OBJ.
//!
//! Concurrent requests (schedule.rs): every request is checked first (JSON, keys, session, handles that
//! resolve on the mesh), and one that fails a check is answered at once. What passes computes one request at
//! a time, in turns: a session's deformations and exports in its queue, all uploads in one queue, the queues
//! served round robin, one request each, so that each request costs what it costs alone (`ms`; `queued_ms` is
//! the wait for its turn) and no editor's requests hold back the others' for longer than one round.
//! A deformation still waiting for its turn when a newer deformation of the same session arrives is
//! **superseded**: it does not compute, and is answered when the newer one is, 200 with the newer one's
//! [`DeformReply`], `"superseded": true` in its JSON part (`false` in the newer one's own answer): positions for
//! the newest handles its client sent, which is what a client that sends without waiting asks for. Every
//! well-formed request is answered; the page keeps one request in flight, so it is never superseded.
//! Exports are never superseded (an export is the file of its own handles) and keep the requests before them.

use std::collections::VecDeque;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use nsdp_geom::{parse_mesh, splitmix64, Format, Mesh, MeshSource, Point3, UpAxis};
use serde_json::{json, Value};

use super::config::{Config, Limits};
use super::preview::Previewer;
use super::reply::Reply;
use super::schedule::{Scheduler, Turn};
use crate::error::Error;
use crate::handles::{region_names, HandleFile, HandleMiss};
use crate::pipeline::{deform_geometric, Canonical, Deformation, Deformer, Normalize, Options};
use crate::refine::{Baseline, Energy, Refine, ARAP_ITERATIONS};

/// One uploaded mesh after the backward network.
pub(crate) struct Session {
    /// The id the page sends back with every deformation.
    id: String,
    /// The canonicalised source.
    canonical: Arc<Canonical>,
    /// The uploaded file, so that an export keeps the rest of it as `nsdp deform` does.
    file: MeshSource,
    /// The options of this upload (the up axis of its format).
    options: Options,
    /// The network's latest prediction on this source (model space), refined by `preview` requests.
    prediction: Mutex<Option<Vec<Point3>>>,
    /// The solver of `preview` requests, factorised once per handle set.
    previewer: Previewer,
}

/// A deformation request that passed its checks: what it asks of which session.
struct DeformRequest {
    session: Arc<Session>,
    /// The method's name, as the reply says it.
    name: &'static str,
    method: Method,
    handles: HandleFile,
    preview: bool,
}

/// The scheduler's key of uploads (a session id is 16 hex digits, so no session shares it).
const UPLOADS: &str = "uploads";

/// The server's state: the model, the options every session uses, the sessions (least recently used first).
pub(crate) struct App {
    deformer: Deformer,
    options: Options,
    refine: Refine,
    limits: Limits,
    mesh: Option<(String, Vec<u8>)>,
    sessions: Mutex<VecDeque<Arc<Session>>>,
    counter: AtomicU64,
    /// The order requests compute in (schedule.rs).
    scheduler: Scheduler<Reply>,
}

/// How a deformation request is answered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Method {
    /// The networks, then the model's refinement (`nsdp deform`'s default).
    Nsdp,
    /// The networks' field (`--refine none`).
    Raw,
    /// The ARAP baseline (`--method arap`).
    Arap,
    /// The harmonic baseline (`--method harmonic`).
    Harmonic,
}

const METHODS: [(&str, Method); 4] =
    [("nsdp", Method::Nsdp), ("raw", Method::Raw), ("arap", Method::Arap), ("harmonic", Method::Harmonic)];

/// The answer to `POST /api/deform`, little-endian: a u32 byte length `n`, `n` bytes of JSON
/// (`{vertices, method, preview, superseded, before, after, ms, queued_ms}`: `before`/`after` = [`HandleMiss`]
/// before and after the refinement, model units; `superseded`: this answers an older request, see the module
/// doc), zero padding to a multiple of 4 bytes, then `3·vertices` f32 positions in the
/// mesh's units. Binary because a drag sends one per frame: 70 KB for the 5.8k-vertex fox, no parsing.
#[derive(Debug, Clone, PartialEq)]
pub struct DeformReply {
    /// The JSON part.
    pub info: Value,
    /// The deformed vertices, in the source's units.
    pub vertices: Vec<Point3>,
}

impl DeformReply {
    /// The bytes of this reply.
    pub fn encode(&self) -> Vec<u8> {
        let text = self.info.to_string();
        let header = 4 + text.len().div_ceil(4) * 4;
        let mut out = Vec::with_capacity(header + self.vertices.len() * 12);
        out.extend_from_slice(&(text.len() as u32).to_le_bytes());
        out.extend_from_slice(text.as_bytes());
        out.resize(header, 0);
        for c in self.vertices.iter().flatten() {
            out.extend_from_slice(&c.to_le_bytes());
        }
        out
    }

    /// Parses the bytes of a reply.
    pub fn decode(bytes: &[u8]) -> Result<DeformReply, String> {
        let n = bytes.get(..4).ok_or("shorter than its length field")?;
        let n = u32::from_le_bytes(n.try_into().unwrap()) as usize;
        let text = bytes.get(4..4 + n).ok_or("shorter than its JSON part")?;
        let info: Value = serde_json::from_slice(text).map_err(|e| e.to_string())?;
        let floats = bytes.get(4 + n.div_ceil(4) * 4..).ok_or("no positions")?;
        if floats.len() % 12 != 0 {
            return Err(format!("{} bytes of positions: not a multiple of 12", floats.len()));
        }
        let f = |b: &[u8]| f32::from_le_bytes(b.try_into().unwrap());
        let vertices = floats.chunks_exact(12).map(|v| [f(&v[0..4]), f(&v[4..8]), f(&v[8..12])]).collect();
        Ok(DeformReply { info, vertices })
    }
}

impl App {
    pub(crate) fn new(deformer: Deformer, config: Config) -> App {
        App {
            deformer,
            options: config.options,
            refine: config.refine,
            limits: config.limits,
            mesh: config.mesh,
            sessions: Mutex::new(VecDeque::new()),
            counter: AtomicU64::new(0),
            scheduler: Scheduler::new(Reply::error(500, INTERNAL)),
        }
    }

    pub(crate) fn limits(&self) -> &Limits {
        &self.limits
    }

    /// The ARAP baseline's energy: the refinement's, spokes when the model does not refine with ARAP.
    fn arap_energy(&self) -> Energy {
        match self.refine {
            Refine::Arap { energy, .. } => energy,
            Refine::None => Energy::Spokes,
        }
    }

    pub(crate) fn info(&self) -> Reply {
        let refine = match self.refine {
            Refine::None => json!({"method": "none"}),
            Refine::Arap { lambda, iterations, energy } => {
                json!({"method": "arap", "lambda": lambda, "iterations": iterations, "energy": energy.name()})
            }
        };
        Reply::json(&json!({
            "mesh": self.mesh.as_ref().map(|(name, _)| name),
            "refine": refine,
            "methods": METHODS.iter().map(|(name, _)| *name).collect::<Vec<_>>(),
            "regions": region_names().collect::<Vec<_>>(),
            "limits": {
                "max_body": self.limits.max_body,
                "max_vertices": self.limits.max_vertices,
                "max_faces": self.limits.max_faces,
                "max_sessions": self.limits.max_sessions,
            },
        }))
    }

    pub(crate) fn initial_mesh(&self) -> Reply {
        match &self.mesh {
            Some((_, bytes)) => Reply::bytes("application/octet-stream", bytes.clone()),
            None => Reply::error(404, "the server was started without --mesh"),
        }
    }

    /// `POST /api/mesh`: parse, check the limits, canonicalise (in the uploads' turn), keep the session.
    pub(crate) fn open_mesh(&self, body: &[u8]) -> Reply {
        let format = Format::sniff(body);
        let (mesh, file) = match parse_mesh(body, format, Path::new(&format!("mesh.{}", format.extension()))) {
            Ok(parsed) => parsed,
            Err(e) => return Reply::error(400, format!("the mesh is not valid {}: {e}", format.name())),
        };
        let mut options = self.options.clone();
        if let Normalize::Auto(_) = options.normalize {
            options.normalize = Normalize::Auto(format.default_up());
        }
        let (v, f, limits) = (mesh.vertices.len(), mesh.faces.len(), &self.limits);
        if v > limits.max_vertices || f > limits.max_faces {
            return Reply::error(
                413,
                format!(
                    "the mesh has {v} vertices and {f} triangles; this server takes at most {} and {}",
                    limits.max_vertices, limits.max_faces
                ),
            );
        }
        let queued = Instant::now();
        // Uploads take their turns as one key: however many arrive, the sessions' drags go on in between.
        self.scheduler.run(UPLOADS, false, || self.canonicalize(mesh, file, options, queued)).into_inner()
    }

    /// The canonicalisation of an upload, its session kept: the reply of `POST /api/mesh`.
    fn canonicalize(&self, mesh: Mesh, file: MeshSource, options: Options, queued: Instant) -> Reply {
        let start = Instant::now();
        let canonical = match self.deformer.canonicalize(mesh, &options) {
            Ok(c) => c,
            Err(e) => return error_reply(&e),
        };
        // The welded surface of the refinement, now rather than on the first drag.
        canonical.surface();
        let ms = start.elapsed().as_secs_f64() * 1e3;
        let source = canonical.source();
        let regions: serde_json::Map<String, Value> =
            region_names().map(|name| (name.to_string(), json!(region_vertices(&canonical, name)))).collect();
        let up = match options.normalize {
            Normalize::Auto(UpAxis::Y) | Normalize::FixedScale(UpAxis::Y, _) => "y",
            _ => "z",
        };
        let mut reply = json!({
            "format": file.format.extension(),
            "up": up,
            "vertices": source.vertices.iter().flatten().collect::<Vec<_>>(),
            "faces": source.faces.iter().flatten().collect::<Vec<_>>(),
            "regions": regions,
            "cloud": canonical.cloud_len(),
            "ms": ms,
            "queued_ms": (start - queued).as_secs_f64() * 1e3,
        });
        reply["session"] = json!(self.keep(canonical, file, options));
        Reply::json(&reply)
    }

    /// `POST /api/deform`: in its session's turn; a request still waiting when a newer one of its session
    /// arrives is answered with the newer one's deformation, `"superseded": true` in its JSON part.
    pub(crate) fn deform(&self, body: &[u8]) -> Reply {
        let request = match self.parse_deformation(body) {
            Ok(r) => r,
            Err(reply) => return reply,
        };
        let queued = Instant::now();
        let deformed = || match self.deformation(&request) {
            Ok((deformation, ms, preview)) => {
                let info = json!({
                    "vertices": deformation.vertices.len(),
                    "method": request.name,
                    "preview": preview,
                    "superseded": false,
                    "before": miss_json(&deformation.before),
                    "after": miss_json(&deformation.after),
                    "ms": ms,
                    "queued_ms": queued.elapsed().as_secs_f64() * 1e3 - ms,
                });
                Reply::bytes("application/octet-stream", DeformReply { info, vertices: deformation.vertices }.encode())
            }
            Err(reply) => reply,
        };
        match self.scheduler.run(&request.session.id, true, deformed) {
            Turn::Ran(reply) => reply,
            Turn::Superseded(reply) => superseded(reply),
        }
    }

    /// `POST /api/export` (`as_obj`: false, the upload's format) and `POST /api/export.obj` (true), in the
    /// session's turn (never superseded: an export is the file of its own handles).
    pub(crate) fn export(&self, body: &[u8], as_obj: bool) -> Reply {
        let request = match self.parse_deformation(body) {
            Ok(r) => r,
            Err(reply) => return reply,
        };
        let exported = || {
            let deformation = match self.deformation(&request) {
                Ok((deformation, _, _)) => deformation,
                Err(reply) => return reply,
            };
            let session = &request.session;
            let format = if as_obj { Format::Obj } else { session.file.format };
            let name = format!("deformed.{}", format.extension());
            let content_type = match format {
                Format::Obj => "text/plain; charset=utf-8",
                Format::Ply => "application/octet-stream",
                Format::Gltf => "model/gltf+json",
                Format::Glb => "model/gltf-binary",
            };
            match session.file.encode(Path::new(&name), session.canonical.source(), &deformation.vertices) {
                Ok(bytes) => Reply::bytes(content_type, bytes)
                    .with_header("Content-Disposition", format!("attachment; filename=\"{name}\"")),
                Err(e) => Reply::error(500, e.to_string()),
            }
        };
        self.scheduler.run(&request.session.id, false, exported).into_inner()
    }

    /// A deformation request checked against its session (its handles resolve on the mesh), so that what
    /// waits for a turn can only fail inside the server.
    fn parse_deformation(&self, body: &[u8]) -> Result<DeformRequest, Reply> {
        let request: Value = serde_json::from_slice(body)
            .map_err(|e| Reply::error(400, format!("the request is not valid JSON: {e}")))?;
        let object = request.as_object().ok_or_else(|| Reply::error(400, "the request must be a JSON object"))?;
        if let Some(key) = object.keys().find(|k| !matches!(k.as_str(), "session" | "method" | "handles" | "preview")) {
            return Err(Reply::error(
                400,
                format!("unknown key `{key}` (the keys are session, method, handles, preview)"),
            ));
        }
        let preview = match object.get("preview") {
            None => false,
            Some(p) => p.as_bool().ok_or_else(|| Reply::error(400, "`preview` must be true or false"))?,
        };
        let id = object
            .get("session")
            .and_then(Value::as_str)
            .ok_or_else(|| Reply::error(400, "`session` must be a string"))?;
        let (name, method) = match object.get("method") {
            None => METHODS[0],
            Some(m) => *METHODS.iter().find(|(name, _)| Some(*name) == m.as_str()).ok_or_else(|| {
                let names: Vec<&str> = METHODS.iter().map(|(n, _)| *n).collect();
                Reply::error(400, format!("`method` {m}: one of {}", names.join(", ")))
            })?,
        };
        let handles =
            object.get("handles").ok_or_else(|| Reply::error(400, "missing `handles` (a SPEC 5 handle file)"))?;
        let handles = HandleFile::parse(&handles.to_string()).map_err(|e| error_reply(&Error::Handles(e)))?;
        let session = self.session(id).ok_or_else(|| {
            Reply::error(
                404,
                format!("unknown session `{id}` (it may have been closed for a newer one: open the mesh again)"),
            )
        })?;
        session.canonical.resolve(&handles).map_err(|e| error_reply(&e))?;
        Ok(DeformRequest { session, name, method, handles, preview })
    }

    /// Runs a deformation request: the deformation, milliseconds, and whether it was a preview.
    fn deformation(&self, request: &DeformRequest) -> Result<(Deformation, f64, bool), Reply> {
        let DeformRequest { session, method, handles, .. } = request;
        let start = Instant::now();
        let canonical = &session.canonical;
        let cached = match (method, request.preview) {
            (Method::Nsdp, true) => session.prediction.lock().unwrap_or_else(|p| p.into_inner()).clone(),
            _ => None,
        };
        let preview = cached.is_some();
        let deformation = match (method, cached) {
            (Method::Nsdp, Some(y)) => {
                canonical.resolve(handles).and_then(|vertex_handles| session.previewer.finish(&vertex_handles, y))
            }
            (Method::Nsdp | Method::Raw, _) => {
                self.deformer.predict(canonical, handles).and_then(|(vertex_handles, y)| {
                    *session.prediction.lock().unwrap_or_else(|p| p.into_inner()) = Some(y.clone());
                    match method {
                        // The kept factorisation serves the release too (the same bytes as a fresh one).
                        Method::Nsdp => session.previewer.finish(&vertex_handles, y),
                        _ => canonical.finish(&vertex_handles, y, Refine::None),
                    }
                })
            }
            (Method::Arap, _) => deform_geometric(
                canonical.source(),
                handles,
                &session.options,
                Baseline::Arap { iterations: ARAP_ITERATIONS, energy: self.arap_energy() },
            ),
            (Method::Harmonic, _) => {
                deform_geometric(canonical.source(), handles, &session.options, Baseline::Harmonic)
            }
        }
        .map_err(|e| error_reply(&e))?;
        Ok((deformation, start.elapsed().as_secs_f64() * 1e3, preview))
    }

    /// Keeps `canonical` as a new session, closing the least recently used beyond the limit; its id.
    fn keep(&self, canonical: Canonical, file: MeshSource, options: Options) -> String {
        let n = self.counter.fetch_add(1, Ordering::Relaxed);
        let nanos = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
        let id = format!("{:016x}", splitmix64(nanos ^ splitmix64(n)));
        let canonical = Arc::new(canonical);
        let previewer = Previewer::new(canonical.clone(), self.refine);
        let session = Session { id: id.clone(), canonical, file, options, prediction: Mutex::new(None), previewer };
        let mut sessions = self.sessions.lock().unwrap_or_else(|p| p.into_inner());
        sessions.push_back(Arc::new(session));
        while sessions.len() > self.limits.max_sessions.max(1) {
            sessions.pop_front();
        }
        id
    }

    /// The session `id`, now the most recently used.
    fn session(&self, id: &str) -> Option<Arc<Session>> {
        let mut sessions = self.sessions.lock().unwrap_or_else(|p| p.into_inner());
        let at = sessions.iter().position(|s| s.id == id)?;
        let session = sessions.remove(at)?;
        sessions.push_back(session.clone());
        Some(session)
    }
}

/// The vertices a region preset selects on the source (empty when it selects none).
fn region_vertices(canonical: &Canonical, name: &str) -> Vec<u32> {
    let file = HandleFile::parse(&json!({"handles": [{"region": name}]}).to_string());
    let resolved = file.ok().and_then(|f| f.resolve(canonical.source(), canonical.to_model()).ok());
    resolved.map_or_else(Vec::new, |h| {
        h.targets.iter().enumerate().filter(|(_, t)| t.is_some()).map(|(i, _)| i as u32).collect()
    })
}

fn miss_json(miss: &HandleMiss) -> Value {
    json!({"count": miss.count, "rms": miss.rms, "max": miss.max})
}

/// The answer of a request that panicked (the server log has the panic).
pub(crate) const INTERNAL: &str = "internal error while handling the request (see the server log)";

/// A deformation reply as the answer of a request it superseded: `"superseded": true` in its JSON part.
fn superseded(reply: Reply) -> Reply {
    match DeformReply::decode(reply.body()) {
        Ok(mut decoded) if reply.status() == 200 => {
            decoded.info["superseded"] = json!(true);
            Reply::bytes("application/octet-stream", decoded.encode())
        }
        _ => reply,
    }
}

/// Bad input → 400 with the library's message; anything else → 500.
fn error_reply(e: &Error) -> Reply {
    Reply::error(if e.exit_code() == 2 { 400 } else { 500 }, e.to_string())
}
