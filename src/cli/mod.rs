//! Subcommands of the `nsdp` binary: `deform`, `eval`, `info` and `serve` here, `animate` and `batch` in their
//! files.
//!
//! What depends on what (no file uses one above it): this file -> animate, batch -> options, io, progress,
//! args; options -> args. The options' grammar (args), how they become the library's options (options), and
//! the source mesh's reading (io) sit below every subcommand that shares them.

mod animate;
mod args;
mod batch;
mod io;
mod options;
mod progress;

use std::time::Instant;

use nsdp::handles::HandleFile;
use nsdp::pipeline::{refine_prediction, Deformation, Deformer, GeometricSource};
use nsdp::refine::{Baseline, Energy, Refine};
use nsdp::{Error, Format, Mesh, MeshSource};

pub use args::Cli;
use args::{Command, DeformArgs, EvalArgs, InfoArgs, ServeArgs};
use io::{has_surface, output_error, read_source};
use options::{check_method_options, describe, refine_option, set_threads};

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

fn report_miss(d: &Deformation, before: &str, say: &impl Fn(String)) {
    say(format!(
        "the {} handle vertices miss their targets by {:.4} RMS, {:.4} at most {before}; {:.4} RMS, {:.4} at most \
         in the output (model units)",
        d.after.count, d.before.rms, d.before.max, d.after.rms, d.after.max
    ));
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
