//! `nsdp batch`: many deformations from a manifest, one JSON object a line, for pipelines.
//!
//! A job is `{"mesh": IN, "handles": H.json, "output": OUT, ...options}` with the options of `nsdp deform`
//! by their long names (`"method": "arap"`, `"points": "vertices"`, `"lambda": 0.1`, `"up": "y"`, ...), parsed
//! exactly as the command line parses them; relative paths are relative to the manifest's folder. Blank lines
//! and lines starting with `#` are not jobs. Jobs that share a source (same mesh file and the options that
//! shape its canonicalisation) are run together and the source is canonicalised once. A job whose output
//! exists is skipped (outputs are written atomically, so an existing one is complete): a killed batch resumes
//! where it stopped. `--shard I/N` runs the jobs whose index (0-based, in manifest order) is I modulo N. One
//! JSON result line a job on stdout; a failed job is reported and the rest go on.

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Parser;
use nsdp::handles::HandleFile;
use nsdp::pipeline::{Canonical, Deformer, GeometricSource};
use nsdp::{Error, Mesh, MeshSource};
use serde_json::{json, Value};

use super::args::{BatchArgs, MethodArg, Shard, SharedArgs};
use super::io::{output_error, read_source};
use super::options::{check_method_options, refine_option, set_threads};
use super::progress::Progress;

/// One manifest line as the command line would have it.
#[derive(Parser, Debug)]
#[command(name = "job", no_binary_name = true, disable_help_flag = true, disable_version_flag = true)]
struct JobArgs {
    #[arg(long)]
    mesh: PathBuf,
    #[arg(long)]
    handles: PathBuf,
    #[arg(long)]
    output: PathBuf,
    #[command(flatten)]
    shared: SharedArgs,
}

/// Keys a job may not set: they belong to the whole batch.
const BATCH_ONLY: [&str; 3] = ["model", "threads", "quiet"];

/// A job of the manifest: its 1-based line and what it asks for (or why it cannot be read).
struct Job {
    line: usize,
    index: usize,
    args: Result<JobArgs, String>,
}

fn parse_job(value: &str, base: &Path) -> Result<JobArgs, String> {
    let value: Value = serde_json::from_str(value).map_err(|e| format!("invalid JSON: {e}"))?;
    let object = value.as_object().ok_or("a job must be a JSON object")?;
    let mut argv: Vec<String> = Vec::new();
    let command = <JobArgs as clap::CommandFactory>::command();
    let known: Vec<String> = command
        .get_arguments()
        .filter_map(|a| a.get_long())
        .filter(|k| !BATCH_ONLY.contains(k))
        .map(str::to_string)
        .collect();
    for (key, v) in object {
        if BATCH_ONLY.contains(&key.as_str()) {
            return Err(format!("\"{key}\" is an option of the whole batch (nsdp batch --{key}), not of a job"));
        }
        if !known.iter().any(|k| k == key) {
            return Err(format!("unknown key \"{key}\" (a job has: {})", known.join(", ")));
        }
        let text = match v {
            Value::String(s) => s.clone(),
            Value::Number(n) => n.to_string(),
            other => return Err(format!("\"{key}\" must be a string or a number, found {other}")),
        };
        // `--key=value`, so that a negative number is a value, not a flag.
        argv.push(format!("--{key}={text}"));
    }
    let mut job = JobArgs::try_parse_from(argv).map_err(|e| {
        let text = e.to_string();
        let first = text.lines().next().unwrap_or("").trim_start_matches("error: ").to_string();
        first.replace("'--", "'").replace("--", "")
    })?;
    for path in [&mut job.mesh, &mut job.handles, &mut job.output] {
        if path.is_relative() {
            *path = base.join(&*path);
        }
    }
    Ok(job)
}

/// What decides a canonicalisation: the same key, the same [`Canonical`].
fn source_key(job: &JobArgs) -> String {
    let s = &job.shared;
    let nsdp = s.method == MethodArg::Nsdp;
    format!("{}|{:?}|{:?}|{:?}|{:?}|{}|{}", job.mesh.display(), s.points, s.normalize, s.up, s.scale, s.seed, nsdp)
}

pub(super) fn batch(args: BatchArgs) -> Result<(), Error> {
    set_threads(args.threads)?;
    let text = std::fs::read_to_string(&args.manifest)
        .map_err(|e| Error::Input(format!("{}: {e}", args.manifest.display())))?;
    let base = args.manifest.parent().map(Path::to_path_buf).unwrap_or_default();
    let mut jobs = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line_text = line.trim();
        if line_text.is_empty() || line_text.starts_with('#') {
            continue;
        }
        let index = jobs.len();
        jobs.push(Job { line: n + 1, index, args: parse_job(line_text, &base) });
    }
    let shard = args.shard.unwrap_or(Shard { index: 0, count: 1 });
    let mine: Vec<&Job> = jobs.iter().filter(|j| j.index % shard.count == shard.index).collect();
    let say = |msg: String| {
        if !args.quiet {
            eprintln!("nsdp: {msg}");
        }
    };
    say(format!(
        "{}: {} jobs, shard {}/{}: {} of them",
        args.manifest.display(),
        jobs.len(),
        shard.index,
        shard.count,
        mine.len()
    ));
    let deformer = if mine.iter().any(|j| j.args.as_ref().is_ok_and(|a| a.shared.method == MethodArg::Nsdp)) {
        Some(Deformer::new(nsdp::load_model(args.model.as_deref())?))
    } else {
        None
    };
    // Jobs of one source run together, sources in order of first appearance, jobs in manifest order.
    let mut order: Vec<String> = Vec::new();
    let mut groups: HashMap<String, Vec<&Job>> = HashMap::new();
    for job in &mine {
        let key = job.args.as_ref().map_or_else(|_| format!("#{}", job.line), source_key);
        if !groups.contains_key(&key) {
            order.push(key.clone());
        }
        groups.entry(key).or_default().push(job);
    }
    let start = Instant::now();
    let mut progress = Progress::new("jobs", mine.len(), !args.quiet);
    let (mut done, mut skipped, mut failed, mut worst_exit) = (0usize, 0usize, 0usize, 0i32);
    let stdout = std::io::stdout();
    for key in &order {
        let mut loaded: Option<Loaded> = None;
        for job in &groups[key] {
            let t = Instant::now();
            let outcome = run_job(job, deformer.as_ref(), &mut loaded);
            let mut result = json!({ "line": job.line, "job": job.index });
            if let Ok(a) = &job.args {
                result["output"] = json!(a.output.display().to_string());
            }
            match outcome {
                Ok(Some(miss)) => {
                    done += 1;
                    result["status"] = json!("ok");
                    result["seconds"] = json!((t.elapsed().as_secs_f64() * 1e3).round() / 1e3);
                    result["handle_miss"] = json!(miss);
                }
                Ok(None) => {
                    skipped += 1;
                    result["status"] = json!("skipped");
                    result["reason"] = json!("the output exists");
                }
                Err(e) => {
                    failed += 1;
                    worst_exit = worst_exit.max(e.exit_code());
                    result["status"] = json!("failed");
                    result["error"] = json!(e.to_string());
                }
            }
            progress.step();
            let mut out = stdout.lock();
            let _ = writeln!(out, "{result}");
            let _ = out.flush();
        }
    }
    progress.finish();
    say(format!(
        "{done} done, {skipped} skipped (output exists), {failed} failed in {:.2} s",
        start.elapsed().as_secs_f64()
    ));
    match worst_exit {
        0 => Ok(()),
        code => Err(Error::Batch { failed, code }),
    }
}

/// The source of the group being run: the mesh, its file, and (for the networks) its canonicalisation.
struct Loaded {
    mesh: Mesh,
    source: MeshSource,
    canonical: Option<Canonical>,
}

/// Runs one job: `Ok(Some(handle miss))` done, `Ok(None)` skipped (its output exists).
fn run_job(job: &Job, deformer: Option<&Deformer>, loaded: &mut Option<Loaded>) -> Result<Option<f32>, Error> {
    let args = job.args.as_ref().map_err(|why| Error::Input(format!("line {}: {why}", job.line)))?;
    if args.output.is_file() {
        return Ok(None);
    }
    nsdp::check_output_path(&args.output)?;
    let shared = &args.shared;
    check_method_options(shared, None)?;
    if loaded.is_none() {
        let (mesh, source) = read_source(&args.mesh)?;
        *loaded = Some(Loaded { mesh, source, canonical: None });
    }
    let l = loaded.as_mut().expect("loaded above");
    let options = shared.options(l.source.format)?;
    options.check()?;
    let handles = HandleFile::read(&args.handles)?;
    let resolved = handles.resolve(&l.mesh, &options.to_model(&l.mesh))?;
    let deformation = match shared.baseline() {
        None => {
            let deformer = deformer.expect("a model is loaded when a job uses the networks");
            let refine = refine_option(shared, deformer)?;
            if l.canonical.is_none() {
                l.canonical = Some(deformer.canonicalize(l.mesh.clone(), &options)?);
            }
            deformer.deform_resolved(l.canonical.as_ref().expect("canonicalised above"), &resolved, refine)?
        }
        Some(baseline) => GeometricSource::new(&l.mesh, &options)?.deform(&resolved, baseline)?,
    };
    l.source.write(&args.output, &l.mesh, &deformation.vertices).map_err(output_error)?;
    Ok(Some(deformation.after.max))
}
