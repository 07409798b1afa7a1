//! `nsdp serve` (SPEC 10): the editor page and the HTTP API behind it, on tiny_http (blocking, a handful of
//! small dependencies, no async runtime: a request is one deformation on the rayon pool, so a thread per
//! in-flight request is all the concurrency the server needs). Those threads wait for their turn to compute:
//! one request at a time, sessions in turn, a session's waiting deformations coalesced (schedule.rs; what a
//! client sees: api.rs). Memory is bounded by the limits: [`Limits::max_sessions`] meshes, and large request
//! bodies within twice [`Limits::max_body`] however many arrive at once.
//!
//! Every request passes the same gate before any work: the Host header must name this server (DNS
//! rebinding), an Origin, when sent, must be this server's, and the body must fit [`Limits::max_body`]. A
//! handler that panics answers 500 and the server goes on. No request names a file: the page is embedded,
//! and the only mesh the server reads from disk is the one given on its command line.

mod api;
mod config;
mod preview;
mod reply;
mod schedule;

use std::io::Read;
use std::net::{IpAddr, SocketAddr};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Arc, Condvar, Mutex};

use tiny_http::{Header, Method, Request};

use crate::error::Error;
use crate::pipeline::Deformer;

pub use api::DeformReply;
pub use config::{Config, Limits};
pub use reply::Reply;

/// A bound editor server; [`Server::run`] serves until the process ends.
pub struct Server {
    http: Arc<tiny_http::Server>,
    app: Arc<api::App>,
    guard: Arc<HostGuard>,
    bodies: Arc<BodyBudget>,
    addr: SocketAddr,
    workers: usize,
}

impl Server {
    /// Binds `config.host:config.port` (the port may be 0) and prepares the API.
    pub fn bind(deformer: Deformer, config: Config) -> Result<Server, Error> {
        let ip: IpAddr =
            match config.host.as_str() {
                "localhost" => IpAddr::from([127, 0, 0, 1]),
                h => h.trim_start_matches('[').trim_end_matches(']').parse().map_err(|_| {
                    Error::Input(format!("--host {h}: not an IP address (use 127.0.0.1, ::1 or 0.0.0.0)"))
                })?,
            };
        let http = tiny_http::Server::http(SocketAddr::new(ip, config.port))
            .map_err(|e| Error::Input(format!("cannot listen on {}: {e}", SocketAddr::new(ip, config.port))))?;
        let addr = http
            .server_addr()
            .to_ip()
            .ok_or_else(|| Error::Internal("the server is not bound to an IP address".into()))?;
        let workers = config.workers.max(1);
        let bodies = Arc::new(BodyBudget::new(2 * config.limits.max_body));
        Ok(Server {
            http: Arc::new(http),
            app: Arc::new(api::App::new(deformer, config)),
            guard: Arc::new(HostGuard { addr }),
            bodies,
            addr,
            workers,
        })
    }

    /// The bound address.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The page's address.
    pub fn url(&self) -> String {
        let host = if self.addr.ip().is_unspecified() { "127.0.0.1".to_string() } else { host_name(self.addr.ip()) };
        format!("http://{host}:{}/", self.addr.port())
    }

    /// Serves requests on `workers` threads until the process ends.
    pub fn run(self) {
        let threads: Vec<_> = (1..self.workers)
            .map(|_| {
                let (http, app, guard) = (self.http.clone(), self.app.clone(), self.guard.clone());
                let bodies = self.bodies.clone();
                std::thread::spawn(move || serve_loop(&http, &app, &guard, &bodies))
            })
            .collect();
        serve_loop(&self.http, &self.app, &self.guard, &self.bodies);
        for t in threads {
            let _ = t.join();
        }
    }
}

fn serve_loop(http: &tiny_http::Server, app: &api::App, guard: &HostGuard, bodies: &BodyBudget) {
    while let Ok(request) = http.recv() {
        handle(app, guard, bodies, request);
    }
}

/// The Host (and Origin) rule: a page loaded from another name cannot talk to this server, even when that
/// name resolves to 127.0.0.1 (DNS rebinding).
struct HostGuard {
    addr: SocketAddr,
}

impl HostGuard {
    /// Whether `host` (a Host header value) names this server: its address and port, `localhost` when it is
    /// bound to a loopback address or all addresses, any IP literal when it is bound to all addresses (a DNS name never).
    fn accepts(&self, host: &str) -> bool {
        let host = host.trim().to_ascii_lowercase();
        let Some((name, port)) = host.rsplit_once(':') else { return false };
        if port.parse::<u16>() != Ok(self.addr.port()) {
            return false;
        }
        let ip = self.addr.ip();
        if name == host_name(ip) {
            return true;
        }
        match name.trim_start_matches('[').trim_end_matches(']').parse::<IpAddr>() {
            Ok(literal) => ip.is_unspecified() || literal == ip,
            Err(_) => name == "localhost" && (ip.is_loopback() || ip.is_unspecified()),
        }
    }

    fn check(&self, request: &Request) -> Result<(), Reply> {
        let header = |name: &str| {
            request
                .headers()
                .iter()
                .find(|h| h.field.as_str().as_str().eq_ignore_ascii_case(name))
                .map(|h| h.value.as_str().to_string())
        };
        match header("Host") {
            Some(host) if self.accepts(&host) => {}
            Some(host) => {
                return Err(Reply::error(403, format!("Host `{host}` does not name this server (open {})", self.addr)))
            }
            None => return Err(Reply::error(403, "the request has no Host header")),
        }
        if let Some(origin) = header("Origin") {
            let accepted = origin.strip_prefix("http://").is_some_and(|o| self.accepts(o));
            if !accepted {
                return Err(Reply::error(403, format!("requests from the page at `{origin}` are refused")));
            }
        }
        Ok(())
    }
}

/// `ip` as it appears in a URL or Host header (IPv6 in brackets).
fn host_name(ip: IpAddr) -> String {
    match ip {
        IpAddr::V4(v4) => v4.to_string(),
        IpAddr::V6(v6) => format!("[{v6}]"),
    }
}

fn handle(app: &api::App, guard: &HostGuard, bodies: &BodyBudget, mut request: Request) {
    let max = app.limits().max_body;
    let reply = match guard.check(&request) {
        Err(reply) => reply,
        Ok(()) => {
            // Held until the answer is computed: the body lives that long. A declared length above the limit
            // is refused unread, so it holds nothing.
            let _held = bodies.reserve(request.body_length().map_or(max, |n| if n > max { 0 } else { n }));
            match read_body(&mut request, max) {
                Err(reply) => reply,
                Ok(body) => respond(app, request.method(), request.url(), &body),
            }
        }
    };
    let mut response = reply.into_response();
    // Every answer closes its connection. tiny_http 0.12 serves each open connection on a thread of a pool of
    // its own, and two connections accepted before an idle thread of that pool wakes are both handed to it: the
    // second is read only when another connection closes, which with keep-alive may be never (an editor
    // stalled while the others drag). Closed after each answer, a connection waits at most for one answer.
    if let Ok(h) = Header::from_bytes(&b"Connection"[..], &b"close"[..]) {
        response.add_header(h);
    }
    let _ = request.respond(response);
}

/// The answer to a request that passed the gate: routed to its handler; a handler that panics answers 500.
fn respond(app: &api::App, method: &Method, url: &str, body: &[u8]) -> Reply {
    let path = url.split('?').next().unwrap_or("");
    catch_unwind(AssertUnwindSafe(|| route(app, method, path, body)))
        .unwrap_or_else(|_| Reply::error(500, api::INTERNAL))
}

/// The server's request handling without sockets, for tests and the fuzzer: the same body limit, routing and
/// handlers as [`Server`] (the Host and Origin gate aside, which needs a listening address).
pub struct Api {
    app: api::App,
}

impl Api {
    /// The API of a server with this model and configuration (its host, port and workers unused).
    pub fn new(deformer: Deformer, config: Config) -> Api {
        Api { app: api::App::new(deformer, config) }
    }

    /// The reply to `method` (`GET`, `POST`, ...) on `url` with `body`, as the server answers it.
    pub fn handle(&self, method: &str, url: &str, body: &[u8]) -> Reply {
        let max = self.app.limits().max_body;
        if body.len() > max {
            return too_large(body.len().to_string(), max);
        }
        match method.parse::<Method>() {
            Ok(method) => respond(&self.app, &method, url, body),
            Err(()) => Reply::error(400, format!("unknown HTTP method `{method}`")),
        }
    }
}

fn too_large(n: String, max: usize) -> Reply {
    Reply::error(413, format!("the request body is {n} bytes; this server takes at most {max} bytes"))
}

/// The body, or 413 when it is larger than `max` (refused from Content-Length before reading when sent).
fn read_body(request: &mut Request, max: usize) -> Result<Vec<u8>, Reply> {
    let too_large = |n: String| too_large(n, max);
    if let Some(n) = request.body_length() {
        if n > max {
            return Err(too_large(n.to_string()));
        }
    }
    // As much room as the body can need, at once: a Vec grown by doubling could hold twice the limit.
    let mut body = Vec::with_capacity(request.body_length().unwrap_or(max + 1).min(max + 1));
    request
        .as_reader()
        .take(max as u64 + 1)
        .read_to_end(&mut body)
        .map_err(|e| Reply::error(400, format!("reading the request body: {e}")))?;
    if body.len() > max {
        return Err(too_large(format!("more than {max}")));
    }
    Ok(body)
}

/// Bodies above this size count against a [`BodyBudget`] (smaller ones, deformation requests among them,
/// never wait: they are bounded by the worker threads times this).
const SMALL_BODY: usize = 1 << 20;

/// The bytes of large request bodies in memory, bounded: a body that does not fit waits until the bodies
/// before it are answered (one always fits when none is held), so that uploads arriving at once hold at most
/// the budget (twice [`Limits::max_body`]) instead of one body per worker thread.
struct BodyBudget {
    held: Mutex<usize>,
    freed: Condvar,
    capacity: usize,
}

/// A reservation of [`BodyBudget`] bytes, given back when dropped.
struct Held<'a> {
    budget: &'a BodyBudget,
    bytes: usize,
}

impl BodyBudget {
    fn new(capacity: usize) -> BodyBudget {
        BodyBudget { held: Mutex::new(0), freed: Condvar::new(), capacity }
    }

    /// Room for a body of at most `bytes`, once there is.
    fn reserve(&self, bytes: usize) -> Held<'_> {
        if bytes <= SMALL_BODY {
            return Held { budget: self, bytes: 0 };
        }
        let mut held = self.held.lock().unwrap_or_else(|p| p.into_inner());
        while *held > 0 && *held + bytes > self.capacity {
            held = self.freed.wait(held).unwrap_or_else(|p| p.into_inner());
        }
        *held += bytes;
        Held { budget: self, bytes }
    }
}

impl Drop for Held<'_> {
    fn drop(&mut self) {
        if self.bytes > 0 {
            *self.budget.held.lock().unwrap_or_else(|p| p.into_inner()) -= self.bytes;
            self.budget.freed.notify_all();
        }
    }
}

/// The page's files, embedded at build time.
const PAGE: [(&str, &str, &str); 3] = [
    ("/", "text/html; charset=utf-8", include_str!("../../web/index.html")),
    ("/app.js", "text/javascript; charset=utf-8", include_str!("../../web/app.js")),
    ("/style.css", "text/css; charset=utf-8", include_str!("../../web/style.css")),
];

fn route(app: &api::App, method: &Method, path: &str, body: &[u8]) -> Reply {
    if let Some((_, content_type, text)) =
        PAGE.iter().find(|(p, _, _)| *p == path || (path == "/index.html" && *p == "/"))
    {
        return match method {
            Method::Get | Method::Head => Reply::bytes(content_type, text.as_bytes().to_vec()),
            _ => Reply::error(405, format!("{path} takes GET")),
        };
    }
    let post = |f: &dyn Fn() -> Reply| match method {
        Method::Post => f(),
        _ => Reply::error(405, format!("{path} takes POST")),
    };
    let get = |f: &dyn Fn() -> Reply| match method {
        Method::Get | Method::Head => f(),
        _ => Reply::error(405, format!("{path} takes GET")),
    };
    match path {
        "/api/info" => get(&|| app.info()),
        "/api/initial" => get(&|| app.initial_mesh()),
        "/api/mesh" => post(&|| app.open_mesh(body)),
        "/api/deform" => post(&|| app.deform(body)),
        "/api/export" => post(&|| app.export(body, false)),
        "/api/export.obj" => post(&|| app.export(body, true)),
        _ => Reply::error(404, format!("no such page or API: {path}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn large_bodies_wait_for_room_and_small_ones_never_do() {
        let budget = BodyBudget::new(4 * SMALL_BODY);
        let first = budget.reserve(3 * SMALL_BODY);
        let small = budget.reserve(SMALL_BODY);
        std::thread::scope(|scope| {
            let second = scope.spawn(|| drop(budget.reserve(2 * SMALL_BODY)));
            std::thread::sleep(std::time::Duration::from_millis(100));
            assert!(!second.is_finished(), "no room for it: it waits");
            drop(first);
            second.join().unwrap();
        });
        drop(small);
        assert_eq!(*budget.held.lock().unwrap(), 0);
        // One body fits when none is held, even one larger than the budget.
        drop(budget.reserve(10 * SMALL_BODY));
    }

    #[test]
    fn host_guard_accepts_only_this_servers_names() {
        let local = HostGuard { addr: "127.0.0.1:8321".parse().unwrap() };
        for ok in ["127.0.0.1:8321", "localhost:8321", "LOCALHOST:8321"] {
            assert!(local.accepts(ok), "{ok}");
        }
        for bad in ["127.0.0.1:80", "evil.example:8321", "127.0.0.1", "", "10.0.0.1:8321", "localhost.evil:8321"] {
            assert!(!local.accepts(bad), "{bad}");
        }
        let any = HostGuard { addr: "0.0.0.0:9000".parse().unwrap() };
        assert!(any.accepts("192.168.1.5:9000") && any.accepts("[::1]:9000"));
        assert!(any.accepts("localhost:9000") && !any.accepts("rebound.example:9000"));
        let v6 = HostGuard { addr: "[::1]:9000".parse().unwrap() };
        assert!(v6.accepts("[::1]:9000") && v6.accepts("localhost:9000") && !v6.accepts("127.0.0.1:9000"));
    }
}
