//! A seeded mutation fuzzer for the inputs nsdp takes from users, on the stable toolchain (no cargo-fuzz, no
//! instrumentation). Usage: `nsdp-fuzz TARGET SECONDS [SEED]`, TARGET one of `obj`, `ply`, `gltf`, `handles`,
//! `keys`, `model`, `refine`, `api` or `all` (each target for SECONDS). See `fuzz/README.md`.
//!
//! Each input is made from the target's corpus (`fuzz/corpus/TARGET/`; for `model` tiny model files built
//! here, for `api` requests built from the other corpora) by the mutator ([`mutate`]), then run under
//! `catch_unwind` ([`targets`], [`api`]). An input whose outcome (Ok, or the error message with its digits
//! blanked) is new joins the corpus, a cheap stand-in for coverage feedback. A panic, or a broken property,
//! is a crash: the input is saved under `fuzz/crashes/TARGET/`. An input that runs longer than
//! [`INPUT_LIMIT`] is a hang: a watchdog saves it under `fuzz/hangs/TARGET/` and ends the run. Either makes
//! the exit status 1.

mod api;
mod mutate;
mod outcome;
mod targets;

use std::collections::HashSet;
use std::panic::{self, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nsdp_geom::Rng;

use mutate::{dictionary, fnv, mutate};

const TARGETS: [&str; 8] = ["obj", "ply", "gltf", "handles", "keys", "model", "refine", "api"];
/// Most inputs kept in the in-memory corpus of a target.
const MAX_CORPUS: usize = 4096;
/// Longest one input may run before it counts as a hang (the slowest seen: under 0.1 s; the margin is
/// for a loaded machine).
const INPUT_LIMIT: Duration = Duration::from_secs(5);

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: nsdp-fuzz obj|ply|gltf|handles|keys|model|refine|api|all SECONDS [SEED]";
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
    let watchdog = Watchdog::start(root, INPUT_LIMIT);
    let targets: Vec<&str> = if target == "all" { TARGETS.to_vec() } else { vec![target.as_str()] };
    let mut crashes = 0;
    for t in targets {
        let report = fuzz(root, t, Duration::from_secs_f64(seconds), seed, &watchdog);
        println!(
            "{t}: {} executions in {:.1} s ({} accepted), {} crashes, 0 hangs (limit {} s an input), slowest \
             input {:.1} ms, corpus {} -> {} inputs, {} outcomes seen",
            report.executions,
            report.elapsed.as_secs_f64(),
            report.accepted,
            report.crashes,
            INPUT_LIMIT.as_secs(),
            report.slowest.as_secs_f64() * 1e3,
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
    /// The longest one input ran.
    slowest: Duration,
}

/// The input running now, watched by a thread: one that runs past the limit is saved as a hang, and the
/// process ends with status 1 (a stuck input cannot be stopped from outside its thread).
struct Watchdog {
    current: Arc<Mutex<Option<Running>>>,
}

/// The input running now: its target, when it started, its bytes.
type Running = (String, Instant, Vec<u8>);

impl Watchdog {
    fn start(root: &Path, limit: Duration) -> Watchdog {
        let current: Arc<Mutex<Option<Running>>> = Arc::new(Mutex::new(None));
        let (watched, root) = (current.clone(), root.to_path_buf());
        std::thread::spawn(move || loop {
            std::thread::sleep(Duration::from_millis(50));
            let guard = watched.lock().unwrap_or_else(|p| p.into_inner());
            if let Some((target, start, input)) = guard.as_ref() {
                if start.elapsed() > limit {
                    let path = save_input(&root, "hangs", target, input);
                    println!(
                        "{target}: HANG: an input ran longer than {} s\n  input saved as {}",
                        limit.as_secs(),
                        path.display()
                    );
                    std::process::exit(1);
                }
            }
        });
        Watchdog { current }
    }

    /// Runs `f` on `input` under watch; how long it took.
    fn watch<T>(&self, target: &str, input: &[u8], f: impl FnOnce() -> T) -> (T, Duration) {
        let start = Instant::now();
        *self.current.lock().unwrap_or_else(|p| p.into_inner()) = Some((target.to_string(), start, input.to_vec()));
        let out = f();
        *self.current.lock().unwrap_or_else(|p| p.into_inner()) = None;
        (out, start.elapsed())
    }
}

fn fuzz(root: &Path, target: &str, budget: Duration, seed: u64, watchdog: &Watchdog) -> Report {
    let mut corpus = seeds(root, target);
    let seeds = corpus.len();
    let dictionary = dictionary(target);
    let mut rng = Rng::new(seed ^ fnv(target.as_bytes()));
    let mut outcomes = HashSet::new();
    let mut crashed = HashSet::new();
    let mut executions = 0u64;
    let mut accepted = 0u64;
    let mut slowest = Duration::ZERO;
    let start = Instant::now();
    // The seeds themselves first: each must run cleanly too.
    let mut queue: Vec<Vec<u8>> = corpus.clone();
    while start.elapsed() < budget || !queue.is_empty() {
        let input = match queue.pop() {
            Some(input) => input,
            None => mutate(&mut rng, &corpus, &dictionary, target),
        };
        executions += 1;
        let (result, took) =
            watchdog.watch(target, &input, || panic::catch_unwind(AssertUnwindSafe(|| run(target, &input))));
        slowest = slowest.max(took);
        match result {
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
                    let path = save_input(root, "crashes", target, &input);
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
        slowest,
    }
}

/// Runs one input of `target`; the returned string names the outcome class. Panics (the code's, or a broken
/// property's) are what the fuzzer looks for.
fn run(target: &str, input: &[u8]) -> String {
    match target {
        "api" => api::run(input),
        _ => targets::run(target, input),
    }
}

/// The seeds of `target`.
fn seeds(root: &Path, target: &str) -> Vec<Vec<u8>> {
    match target {
        "api" => api::seeds(root),
        _ => targets::seeds(root, target),
    }
}

/// Saves a crash or hang input (`kind`: `crashes`, `hangs`) as `fuzz/KIND/TARGET/HASH`.
fn save_input(root: &Path, kind: &str, target: &str, input: &[u8]) -> PathBuf {
    let dir = root.join(kind).join(target);
    let path = dir.join(format!("{:016x}", fnv(input)));
    if let Err(e) = std::fs::create_dir_all(&dir).and_then(|()| std::fs::write(&path, input)) {
        println!("{target}: could not save the input to {}: {e}", path.display());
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
        let watchdog = Watchdog::start(root, INPUT_LIMIT);
        for target in TARGETS {
            // A zero budget runs the seeds only.
            let report = fuzz(root, target, Duration::ZERO, 1, &watchdog);
            assert_eq!(report.crashes, 0, "{target}");
            assert_eq!(report.executions as usize, report.seeds, "{target}");
        }
        for seed in seeds(root, "model") {
            assert!(run("model", &seed).starts_with("ok"), "{}", run("model", &seed));
        }
        assert!(run("obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").starts_with("ok"));
    }
}
