//! What a server is configured with: its address, first mesh, options, limits and threads.

use crate::pipeline::Options;
use crate::refine::Refine;

/// Size limits of the server: requests, meshes and sessions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Largest request body, bytes (an OBJ upload is the largest).
    pub max_body: usize,
    /// Most vertices of an uploaded mesh.
    pub max_vertices: usize,
    /// Most triangles of an uploaded mesh (after triangulation).
    pub max_faces: usize,
    /// Canonicalised meshes kept; the least recently used goes first.
    pub max_sessions: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits { max_body: 64 << 20, max_vertices: 500_000, max_faces: 1_000_000, max_sessions: 8 }
    }
}

/// What a server serves besides its model.
#[derive(Debug, Clone)]
pub struct Config {
    /// Address to bind (default 127.0.0.1: only this machine can connect).
    pub host: String,
    /// Port; 0 picks a free one (the bound server's `addr` tells which).
    pub port: u16,
    /// The mesh the page opens first: its file name and bytes (OBJ, PLY, GLB, or glTF with embedded buffers).
    pub mesh: Option<(String, Vec<u8>)>,
    /// How meshes are brought to model space and sampled (as `nsdp deform`'s defaults, so that an exported
    /// handle file replays exactly); with `Normalize::Auto`, the up axis is each upload's format convention.
    pub options: Options,
    /// The refinement of `method: "nsdp"`.
    pub refine: Refine,
    /// Request, mesh and session limits.
    pub limits: Limits,
    /// Threads taking requests. They wait there for their turn to compute (one request computes at a time,
    /// schedule.rs), so there are more than sessions: a request beyond them waits unseen by the scheduler.
    pub workers: usize,
}

impl Config {
    /// The defaults of `nsdp serve`: 127.0.0.1:8321, no mesh, `nsdp deform`'s options, `refine`.
    pub fn new(refine: Refine) -> Config {
        Config {
            host: "127.0.0.1".into(),
            port: 8321,
            mesh: None,
            options: Options::default(),
            refine,
            limits: Limits::default(),
            workers: 16,
        }
    }
}
