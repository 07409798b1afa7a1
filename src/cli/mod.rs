//! Subcommands of the `nsdp` binary.

mod animate;
mod batch;
mod progress;

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::{Parser, Subcommand, ValueEnum};
use nsdp::handles::HandleFile;
use nsdp::pipeline::{refine_prediction, CloudSource, Deformation, Deformer, GeometricSource, Normalize, Options};
use nsdp::refine::{Baseline, Energy, Refine, ARAP_ITERATIONS};
use nsdp::{Error, Format, Mesh, MeshSource};
use nsdp::{GeomError, UpAxis};

/// Deform triangle meshes from a few dragged handles with Neural Shape Deformation Priors.
#[derive(Parser, Debug)]
#[command(name = "nsdp", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Deform a mesh so that its handles reach their targets.
    Deform(DeformArgs),
    /// Deform a mesh frame by frame from keyframed handles: a GLB animation or a folder of frames.
    Animate(AnimateArgs),
    /// Run the deformations of a manifest (JSON lines), resumably, optionally one shard of it.
    Batch(BatchArgs),
    /// Compare a predicted mesh with the ground truth (l2, CD, FNC of SPEC 7).
    Eval(EvalArgs),
    /// Show a model's configuration, size and metadata.
    Info(InfoArgs),
    /// Serve the editor page: open a mesh, pick and drag handles, watch it deform (SPEC 10).
    Serve(ServeArgs),
}

#[derive(Parser, Debug)]
struct DeformArgs {
    /// Source mesh: .obj, .ply, .gltf or .glb (polygons are triangulated, vertex order is kept).
    #[arg(long)]
    mesh: PathBuf,
    /// Handle file (JSON, SPEC 5).
    #[arg(long)]
    handles: PathBuf,
    /// Output mesh, its format by extension, written atomically. The input's own format keeps everything
    /// but positions and normals (UVs, materials, groups, skins, animations, other PLY properties).
    #[arg(short, long)]
    output: PathBuf,
    /// Refine this mesh (the source's vertices deformed, same faces; e.g. a `--refine none` output) instead
    /// of running the networks: the model is used only for its `nsdp.refine`.
    #[arg(long)]
    prediction: Option<PathBuf>,
    #[command(flatten)]
    shared: SharedArgs,
}

#[derive(Parser, Debug)]
struct AnimateArgs {
    /// Source mesh: .obj, .ply, .gltf or .glb.
    #[arg(long)]
    mesh: PathBuf,
    /// Keyframe file (JSON, SPEC 5): handle motions at times; frames interpolate them.
    #[arg(long)]
    keys: PathBuf,
    /// `OUT.glb` / `OUT.gltf`: one morph target per frame and an animation that plays them; a folder (an
    /// existing one, or a path without extension): one file per frame in the input's format.
    #[arg(short, long)]
    output: PathBuf,
    #[command(flatten)]
    shared: SharedArgs,
}

/// Options of every deformation (`deform`, `animate`, `batch`).
#[derive(clap::Args, Debug, Clone)]
struct SharedArgs {
    /// Model file (safetensors); default: the embedded model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Encoder cloud: a number of surface samples, or `vertices` to use the mesh vertices.
    #[arg(long, value_parser = parse_points)]
    points: Option<CloudSource>,
    /// `auto`: map the mesh to model space (centroid, scale); `none`: it already is in model space.
    #[arg(long, value_enum, default_value_t = NormalizeArg::Auto)]
    normalize: NormalizeArg,
    /// Up axis of the input (`z`: z up, head toward −y; `y`: y up, facing +z as in glTF). Default: `y` for
    /// glTF/GLB input, `z` for OBJ and PLY.
    #[arg(long, value_enum)]
    up: Option<UpArg>,
    /// Fixed model-space scale (model units per mesh unit) instead of 0.35/σ₁ of this mesh, e.g. to deform
    /// the frames of one animation consistently (`--normalize auto` only).
    #[arg(long)]
    scale: Option<f64>,
    /// Seed of the surface sampling.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// `nsdp`: the networks (then `--refine`); `arap`, `harmonic`: the geometric baselines of SPEC 8, no
    /// network and no model.
    #[arg(long, value_enum, default_value_t = MethodArg::Nsdp)]
    method: MethodArg,
    /// `arap` (default): the network's prediction as start and data term of an ARAP solve, handles exact;
    /// `none`: the network's field as it is (SPEC 1).
    #[arg(long, value_enum)]
    refine: Option<RefineArg>,
    /// Data-term weight λ of the refinement (default: the model's `nsdp.refine`).
    #[arg(long = "lambda")]
    lambda: Option<f64>,
    /// Local/global iterations of the refinement (default: the model's) or of `--method arap` (default 50).
    #[arg(long)]
    iterations: Option<usize>,
    /// ARAP energy kind of the refinement (default: the model's) or of `--method arap` (default spokes):
    /// `spokes` (each vertex's edges) or `spokes-and-rims` (every edge of the faces around it; SPEC 8).
    #[arg(long, value_parser = parse_energy)]
    energy: Option<Energy>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Print nothing but errors.
    #[arg(short, long)]
    quiet: bool,
}

#[derive(Parser, Debug)]
struct BatchArgs {
    /// Jobs, one JSON object a line: {"mesh": IN, "handles": H.json, "output": OUT, ...deform options by
    /// their long names}; relative paths are relative to the manifest's folder.
    #[arg(long)]
    manifest: PathBuf,
    /// Run only the jobs whose 0-based index is I modulo N (e.g. `--shard $SLURM_ARRAY_TASK_ID/4`).
    #[arg(long, value_parser = batch::parse_shard)]
    shard: Option<batch::Shard>,
    /// Model file (safetensors) for every job; default: the embedded model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Print nothing on stderr but errors (the result lines still go to stdout).
    #[arg(short, long)]
    quiet: bool,
}

#[derive(Parser, Debug)]
struct EvalArgs {
    /// Predicted mesh (.obj, .ply, .gltf, .glb).
    #[arg(long)]
    pred: PathBuf,
    /// Ground-truth mesh with the same connectivity.
    #[arg(long)]
    gt: PathBuf,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
    /// Seed of the Chamfer-distance surface samples.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

#[derive(Parser, Debug)]
struct InfoArgs {
    /// Model file (safetensors); default: the embedded model.
    #[arg(long)]
    model: Option<PathBuf>,
}

#[derive(Parser, Debug)]
struct ServeArgs {
    /// Mesh the page opens first (.obj, .ply, .gltf, .glb); others can be opened or dropped on the page.
    #[arg(long)]
    mesh: Option<PathBuf>,
    /// Model file (safetensors); default: the embedded model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Address to listen on; the default lets only this machine connect.
    #[arg(long, default_value = "127.0.0.1")]
    host: String,
    /// Port to listen on (0: any free port).
    #[arg(long, default_value_t = 8321)]
    port: u16,
    /// Worker threads of the networks (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum MethodArg {
    Nsdp,
    Arap,
    Harmonic,
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum RefineArg {
    Arap,
    None,
}

#[derive(ValueEnum, Clone, Copy, Debug)]
enum NormalizeArg {
    Auto,
    None,
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum UpArg {
    Z,
    Y,
}

/// Most worker threads `--threads` may ask for (each is an OS thread with its own stack and scratch buffers).
const MAX_THREADS: usize = 1024;

fn parse_points(s: &str) -> Result<CloudSource, String> {
    if s == "vertices" {
        return Ok(CloudSource::Vertices);
    }
    match s.parse::<usize>() {
        Ok(n) if n > 0 => Ok(CloudSource::Samples(n)),
        _ => Err(format!("`{s}` is neither a positive number of samples nor `vertices`")),
    }
}

/// Runs one parsed command line.
pub fn run(cli: Cli) -> Result<(), Error> {
    match cli.command {
        Command::Deform(args) => deform(args),
        Command::Animate(args) => animate::animate(args),
        Command::Batch(args) => batch::batch(args),
        Command::Eval(args) => eval(args),
        Command::Info(args) => info(args),
        Command::Serve(args) => serve(args),
    }
}

fn set_threads(threads: Option<usize>) -> Result<(), Error> {
    if let Some(threads) = threads {
        if threads == 0 || threads > MAX_THREADS {
            return Err(Error::Input(format!("--threads {threads}: must be between 1 and {MAX_THREADS}")));
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build_global()
            .map_err(|e| Error::Input(format!("--threads: {e}")))?;
    }
    Ok(())
}

fn serve(args: ServeArgs) -> Result<(), Error> {
    set_threads(args.threads)?;
    let mesh = match &args.mesh {
        Some(path) => {
            // Refuse a bad --mesh now rather than in the page. The page uploads the file's bytes as they are,
            // so they must parse by themselves; one that does not (a glTF whose buffers are other files) is
            // read with its folder, which also gives the error for a bad file, and goes to the page as GLB.
            let bytes = std::fs::read(path).ok();
            let alone = bytes.as_deref().zip(Format::of_path(path).ok());
            match (alone.and_then(|(b, format)| nsdp::parse_mesh(b, format, path).ok()), bytes) {
                (Some((mesh, _)), Some(bytes)) => {
                    has_surface(&mesh, path)?;
                    Some((path.file_name().map_or("mesh".into(), |n| n.to_string_lossy().into_owned()), bytes))
                }
                _ => {
                    let (mesh, _) = read_source(path)?;
                    let stem = path.file_stem().map_or("mesh".into(), |n| n.to_string_lossy().into_owned());
                    Some((format!("{stem}.glb"), nsdp::encode_plain(Format::Glb, &mesh)))
                }
            }
        }
        None => None,
    };
    let deformer = Deformer::new(nsdp::load_model(args.model.as_deref())?);
    let mut config = nsdp::serve::Config::new(Refine::of_model(deformer.model())?);
    config.host = args.host;
    config.port = args.port;
    config.mesh = mesh;
    let server = nsdp::serve::Server::bind(deformer, config)?;
    println!("nsdp: the editor is at {} (Ctrl-C stops it)", server.url());
    server.run();
    Ok(())
}

fn deform(args: DeformArgs) -> Result<(), Error> {
    set_threads(args.shared.threads)?;
    nsdp::check_output_path(&args.output)?;
    let say = |msg: String| {
        if !args.shared.quiet {
            eprintln!("nsdp: {msg}");
        }
    };
    let start = Instant::now();
    let (mesh, source) = read_source(&args.mesh)?;
    let handles = HandleFile::read(&args.handles)?;
    let options = args.shared.options(source.format)?;
    check_method_options(&args.shared, args.prediction.as_deref())?;
    options.check()?;
    // Every input is checked before any solver or network runs: bad handles fail in milliseconds. The handles
    // are resolved once, here, on the model space every path below uses.
    let resolved = handles.resolve(&mesh, &options.to_model(&mesh))?;
    let (vertices_in, faces_in) = (mesh.vertices.len(), mesh.faces.len());
    let t = Instant::now();
    match args.shared.baseline() {
        None => {
            let deformer = Deformer::new(nsdp::load_model(args.shared.model.as_deref())?);
            let refine = refine_option(&args.shared, &deformer)?;
            say(format!(
                "{}: {vertices_in} vertices, {faces_in} faces; model {}; refine {}",
                args.mesh.display(),
                args.shared.model.as_deref().map_or("embedded".to_string(), |p| p.display().to_string()),
                describe(refine)
            ));
            if let Some(path) = &args.prediction {
                let (prediction, _) = nsdp::read_mesh(path)?;
                if prediction.faces != mesh.faces {
                    return Err(Error::Input(format!("{}: not the faces of {}", path.display(), args.mesh.display())));
                }
                let deformation = refine_prediction(&mesh, &resolved, &options, &prediction.vertices, refine)?;
                report_miss(&deformation, "in the prediction", &say);
                return write_output(&args, &source, &mesh, &deformation, start, &say);
            }
            let spinner = progress::Spinner::new("canonicalising", !args.shared.quiet);
            let canonical = deformer.canonicalize(mesh, &options)?;
            drop(spinner);
            say(format!(
                "canonicalised with a {}-point cloud in {:.3} s",
                canonical.cloud_len(),
                t.elapsed().as_secs_f64()
            ));
            let t = Instant::now();
            let spinner = progress::Spinner::new("deforming", !args.shared.quiet);
            let deformation = deformer.deform_resolved(&canonical, &resolved, refine)?;
            drop(spinner);
            say(format!("deformed in {:.3} s", t.elapsed().as_secs_f64()));
            let before = "before refinement";
            report_miss(&deformation, before, &say);
            write_output(&args, &source, canonical.source(), &deformation, start, &say)
        }
        Some(baseline) => {
            let name = match baseline {
                Baseline::Harmonic => "harmonic".to_string(),
                Baseline::Arap { iterations, energy: Energy::Spokes } => format!("ARAP, {iterations} iterations"),
                Baseline::Arap { iterations, energy } => format!("ARAP ({}), {iterations} iterations", energy.name()),
            };
            say(format!("{}: {vertices_in} vertices, {faces_in} faces; {name} (no network)", args.mesh.display()));
            let deformation = GeometricSource::new(&mesh, &options)?.deform(&resolved, baseline)?;
            say(format!("deformed in {:.3} s", t.elapsed().as_secs_f64()));
            report_miss(&deformation, "in the source", &say);
            write_output(&args, &source, &mesh, &deformation, start, &say)
        }
    }
}

/// Writes the deformed mesh in the output's format (the input's own format keeps the rest of the file).
fn write_output(
    args: &DeformArgs,
    source: &MeshSource,
    rest: &Mesh,
    deformation: &Deformation,
    start: Instant,
    say: &impl Fn(String),
) -> Result<(), Error> {
    source.write(&args.output, rest, &deformation.vertices).map_err(output_error)?;
    say(format!("wrote {} ({:.2} s in all)", args.output.display(), start.elapsed().as_secs_f64()));
    Ok(())
}

impl SharedArgs {
    /// The deformation options for an input of `format` (its up axis unless `--up` says), not yet checked
    /// ([`Options::check`]).
    fn options(&self, format: Format) -> Result<Options, Error> {
        Ok(Options { points: self.points, normalize: normalize_option(self, format)?, seed: self.seed })
    }

    /// The geometric baseline `--method arap|harmonic` asks for; `None` for the networks.
    fn baseline(&self) -> Option<Baseline> {
        match self.method {
            MethodArg::Nsdp => None,
            MethodArg::Harmonic => Some(Baseline::Harmonic),
            MethodArg::Arap => Some(Baseline::Arap {
                iterations: self.iterations.unwrap_or(ARAP_ITERATIONS),
                energy: self.energy.unwrap_or_default(),
            }),
        }
    }
}

/// `--refine`, `--lambda` and `--iterations` only where they mean something.
fn check_method_options(shared: &SharedArgs, prediction: Option<&Path>) -> Result<(), Error> {
    let network_only = [
        (shared.refine.is_some(), "--refine"),
        (shared.model.is_some(), "--model"),
        (shared.points.is_some(), "--points"),
    ];
    if shared.method != MethodArg::Nsdp {
        if let Some((_, flag)) = network_only.iter().find(|(given, _)| *given) {
            return Err(Error::Input(format!("{flag} goes with --method nsdp only (the baselines use no network)")));
        }
        if shared.lambda.is_some() {
            return Err(Error::Input("--lambda goes with --method nsdp --refine arap only".into()));
        }
    }
    if shared.method == MethodArg::Harmonic && shared.iterations.is_some() {
        return Err(Error::Input("--iterations: the harmonic baseline is one solve".into()));
    }
    if shared.method == MethodArg::Harmonic && shared.energy.is_some() {
        return Err(Error::Input("--energy goes with --method arap or the ARAP refinement".into()));
    }
    if prediction.is_some() && shared.refine == Some(RefineArg::None) {
        return Err(Error::Input("--prediction is refined: it cannot go with --refine none".into()));
    }
    if shared.refine == Some(RefineArg::None)
        && (shared.lambda.is_some() || shared.iterations.is_some() || shared.energy.is_some())
    {
        return Err(Error::Input("--lambda / --iterations / --energy go with --refine arap, not --refine none".into()));
    }
    Ok(())
}

/// The refinement: the model's (`nsdp.refine`), with the command line's overrides.
fn refine_option(shared: &SharedArgs, deformer: &Deformer) -> Result<Refine, Error> {
    let arap = shared.refine.map(|r| r == RefineArg::Arap);
    nsdp::pipeline::refinement(deformer.model(), arap, shared.lambda, shared.iterations, shared.energy)
}

/// `--energy`'s value.
fn parse_energy(name: &str) -> Result<Energy, String> {
    Energy::from_name(name).ok_or_else(|| format!("`{name}`: the energy is `spokes` or `spokes-and-rims`"))
}

fn describe(refine: Refine) -> String {
    match refine {
        Refine::None => "none (the network's field)".to_string(),
        Refine::Arap { lambda, iterations, energy: Energy::Spokes } => {
            format!("arap (λ {lambda}, {iterations} iterations)")
        }
        Refine::Arap { lambda, iterations, energy } => {
            format!("arap (λ {lambda}, {iterations} iterations, {} energy)", energy.name())
        }
    }
}

fn report_miss(d: &Deformation, before: &str, say: &impl Fn(String)) {
    say(format!(
        "the {} handle vertices miss their targets by {:.4} RMS, {:.4} at most {before}; {:.4} RMS, {:.4} at most \
         in the output (model units)",
        d.after.count, d.before.rms, d.before.max, d.after.rms, d.after.max
    ));
}

/// A failure to write: the disk's is exit 1 (SPEC 6), a mesh that the output format cannot hold is bad input.
fn output_error(e: GeomError) -> Error {
    match e {
        GeomError::Io { .. } => Error::Output(e.to_string()),
        other => Error::Mesh(other),
    }
}

fn normalize_option(shared: &SharedArgs, input: Format) -> Result<Normalize, Error> {
    let up = match shared.up {
        Some(UpArg::Z) => UpAxis::Z,
        Some(UpArg::Y) => UpAxis::Y,
        None => input.default_up(),
    };
    match (shared.normalize, shared.scale) {
        (NormalizeArg::None, _) if shared.up == Some(UpArg::Y) => {
            Err(Error::Input("--up y maps axes during normalisation; it cannot go with --normalize none".into()))
        }
        (NormalizeArg::None, Some(_)) => Err(Error::Input("--scale cannot go with --normalize none".into())),
        (NormalizeArg::None, None) => Ok(Normalize::None),
        (NormalizeArg::Auto, None) => Ok(Normalize::Auto(up)),
        (NormalizeArg::Auto, Some(s)) if s.is_finite() && s > 0.0 => Ok(Normalize::FixedScale(up, s)),
        (NormalizeArg::Auto, Some(s)) => Err(Error::Input(format!("--scale {s}: must be a positive number"))),
    }
}

/// The source mesh of a deformation, read and refused (naming the file) when it has no surface
/// ([`Mesh::check_surface`]), before its handles are resolved or a network runs.
fn read_source(path: &Path) -> Result<(Mesh, MeshSource), Error> {
    let (mesh, source) = nsdp::read_mesh(path)?;
    has_surface(&mesh, path)?;
    Ok((mesh, source))
}

/// [`Mesh::check_surface`], the error naming `path`.
fn has_surface(mesh: &Mesh, path: &Path) -> Result<(), Error> {
    mesh.check_surface().map_err(|e| Error::Mesh(e.with_path(path.to_path_buf())))
}

fn eval(args: EvalArgs) -> Result<(), Error> {
    let (pred, _) = nsdp::read_mesh(&args.pred)?;
    let (gt, _) = nsdp::read_mesh(&args.gt)?;
    let m = nsdp::metrics(&pred, &gt, args.seed)?;
    if args.json {
        let json = serde_json::json!({ "l2": m.l2, "cd": m.cd, "fnc": m.fnc, "vertices": gt.vertices.len() });
        println!("{json}");
    } else {
        println!("l2  {:.6e}  (x1e-3: {:.4})", m.l2, m.l2 * 1e3);
        println!("CD  {:.6e}  (x1e-2: {:.4})", m.cd, m.cd * 1e2);
        println!("FNC {:.6}  (%: {:.2})", m.fnc, m.fnc * 1e2);
    }
    Ok(())
}

fn info(args: InfoArgs) -> Result<(), Error> {
    let model = nsdp::load_model(args.model.as_deref())?;
    let source = args.model.as_deref().map_or("embedded model".to_string(), |p| p.display().to_string());
    println!("model           {source}");
    println!("parameters      {}", model.parameters);
    let e = &model.config.encoder;
    let d = &model.config.decoder;
    println!(
        "encoder         npoints {:?}, k {}/{}, d {}/{}, {} final transformers, full_SA {}",
        e.npoints_per_layer,
        e.nneighbor,
        e.nneighbor_reduced,
        e.d_reduced,
        e.d_transformer,
        e.nfinal_transformers,
        e.full_sa
    );
    println!("decoder         dim {}, nneigh {}, hidden {}, {} blocks", d.dim, d.nneigh, d.hidden_dim, d.n_blocks);
    let mut keys: Vec<_> = model.metadata.iter().filter(|(k, _)| k.as_str() != "nsdp.config").collect();
    keys.sort();
    for (k, v) in keys {
        println!("{k:<16}{v}");
    }
    Ok(())
}
