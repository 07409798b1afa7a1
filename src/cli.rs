//! Subcommands of the `nsdp` binary.

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::{Parser, Subcommand, ValueEnum};
use nsdp::handles::HandleFile;
use nsdp::pipeline::{CloudSource, Deformer, Normalize, Options};
use nsdp::{Error, Mesh};
use nsdp_geom::UpAxis;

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
    /// Compare a predicted mesh with the ground truth (l2, CD, FNC of SPEC 7).
    Eval(EvalArgs),
    /// Show a model's configuration, size and metadata.
    Info(InfoArgs),
}

#[derive(Parser, Debug)]
struct DeformArgs {
    /// Source mesh (OBJ; polygons are triangulated, vertex order is kept).
    #[arg(long)]
    mesh: PathBuf,
    /// Handle file (JSON, SPEC 5).
    #[arg(long)]
    handles: PathBuf,
    /// Output mesh (OBJ), written atomically.
    #[arg(short, long)]
    output: PathBuf,
    /// Model file (safetensors); default: the embedded model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Encoder cloud: a number of surface samples, or `vertices` to use the mesh vertices.
    #[arg(long, value_parser = parse_points)]
    points: Option<CloudSource>,
    /// `auto`: map the mesh to model space (centroid, scale); `none`: it already is in model space.
    #[arg(long, value_enum, default_value_t = NormalizeArg::Auto)]
    normalize: NormalizeArg,
    /// Up axis of the input (`z`: z up, head toward −y; `y`: y up, facing +z as in glTF).
    #[arg(long, value_enum, default_value_t = UpArg::Z)]
    up: UpArg,
    /// Fixed model-space scale (model units per mesh unit) instead of 0.35/σ₁ of this mesh, e.g. to deform
    /// the frames of one animation consistently (`--normalize auto` only).
    #[arg(long)]
    scale: Option<f64>,
    /// Seed of the surface sampling.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Put every handle vertex exactly on its target and spread the network's residual there smoothly over
    /// the rest of the mesh (harmonic extension); without it the output is the network's field (SPEC 1).
    #[arg(long)]
    exact_handles: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Print nothing but errors.
    #[arg(short, long)]
    quiet: bool,
}

#[derive(Parser, Debug)]
struct EvalArgs {
    /// Predicted mesh (OBJ).
    #[arg(long)]
    pred: PathBuf,
    /// Ground-truth mesh (OBJ) with the same connectivity.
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
        Command::Eval(args) => eval(args),
        Command::Info(args) => info(args),
    }
}

fn deform(args: DeformArgs) -> Result<(), Error> {
    if let Some(threads) = args.threads {
        if threads == 0 {
            return Err(Error::Input("--threads must be at least 1".into()));
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build_global()
            .map_err(|e| Error::Input(format!("--threads: {e}")))?;
    }
    check_output_dir(&args.output)?;
    let say = |msg: String| {
        if !args.quiet {
            eprintln!("nsdp: {msg}");
        }
    };
    let start = Instant::now();
    let mesh = Mesh::read_obj(&args.mesh)?;
    let handles = HandleFile::read(&args.handles)?;
    let deformer = Deformer::new(nsdp::load_model(args.model.as_deref())?);
    let options = Options { points: args.points, normalize: normalize_option(&args)?, seed: args.seed };
    // Every input is checked before the networks run: bad handles fail in milliseconds.
    handles.resolve(&mesh, &options.to_model(&mesh))?;
    say(format!(
        "{}: {} vertices, {} faces; model {}",
        args.mesh.display(),
        mesh.vertices.len(),
        mesh.faces.len(),
        args.model.as_deref().map_or("embedded".to_string(), |p| p.display().to_string())
    ));
    let t = Instant::now();
    let canonical = deformer.canonicalize(mesh, &options)?;
    say(format!("canonicalised with a {}-point cloud in {:.3} s", canonical.cloud_len(), t.elapsed().as_secs_f64()));
    let t = Instant::now();
    let vertices = if args.exact_handles {
        let (vertices, fit) = deformer.deform_vertices_exact(&canonical, &handles)?;
        say(format!(
            "deformed in {:.3} s; exact handles: network residual up to {:.4} model units, spread over {} free \
             vertices ({} solver iterations)",
            t.elapsed().as_secs_f64(),
            fit.max_residual,
            fit.corrected,
            fit.iterations
        ));
        if !fit.converged {
            eprintln!("nsdp: warning: the harmonic solve of --exact-handles stopped before its tolerance");
        }
        vertices
    } else {
        let (vertices, miss) = deformer.deform_vertices(&canonical, &handles)?;
        say(format!(
            "deformed in {:.3} s; the {} handle vertices miss their targets by {:.4} RMS, {:.4} at most (model \
             units; --exact-handles puts them there)",
            t.elapsed().as_secs_f64(),
            miss.count,
            miss.rms,
            miss.max
        ));
        vertices
    };
    nsdp_geom::write_obj(&args.output, &vertices, &canonical.source().faces)
        .map_err(|e| Error::Output(e.to_string()))?;
    say(format!("wrote {} ({:.2} s in all)", args.output.display(), start.elapsed().as_secs_f64()));
    Ok(())
}

fn normalize_option(args: &DeformArgs) -> Result<Normalize, Error> {
    let up = match args.up {
        UpArg::Z => UpAxis::Z,
        UpArg::Y => UpAxis::Y,
    };
    match (args.normalize, args.scale) {
        (NormalizeArg::None, _) if args.up != UpArg::Z => {
            Err(Error::Input("--up y maps axes during normalisation; it cannot go with --normalize none".into()))
        }
        (NormalizeArg::None, Some(_)) => Err(Error::Input("--scale cannot go with --normalize none".into())),
        (NormalizeArg::None, None) => Ok(Normalize::None),
        (NormalizeArg::Auto, None) => Ok(Normalize::Auto(up)),
        (NormalizeArg::Auto, Some(s)) if s.is_finite() && s > 0.0 => Ok(Normalize::FixedScale(up, s)),
        (NormalizeArg::Auto, Some(s)) => Err(Error::Input(format!("--scale {s}: must be a positive number"))),
    }
}

fn check_output_dir(output: &Path) -> Result<(), Error> {
    let dir = match output.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if !dir.is_dir() {
        return Err(Error::Input(format!("{}: the output folder {} does not exist", output.display(), dir.display())));
    }
    if output.is_dir() {
        return Err(Error::Input(format!("{}: is a folder, not an output file", output.display())));
    }
    Ok(())
}

fn eval(args: EvalArgs) -> Result<(), Error> {
    let pred = Mesh::read_obj(&args.pred)?;
    let gt = Mesh::read_obj(&args.gt)?;
    let m = nsdp_geom::metrics(&pred, &gt, args.seed)?;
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
