//! The command line's grammar: the subcommands and their options (clap), and the parsers of option values.

use std::path::PathBuf;

use clap::{Parser, Subcommand, ValueEnum};
use nsdp::pipeline::CloudSource;
use nsdp::refine::Energy;

/// Deform triangle meshes from a few dragged handles with Neural Shape Deformation Priors.
#[derive(Parser, Debug)]
#[command(name = "nsdp", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub(super) command: Command,
}

#[derive(Subcommand, Debug)]
pub(super) enum Command {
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
pub(super) struct DeformArgs {
    /// Source mesh: .obj, .ply, .gltf or .glb (polygons are triangulated, vertex order is kept).
    #[arg(long)]
    pub(super) mesh: PathBuf,
    /// Handle file (JSON, SPEC 5).
    #[arg(long)]
    pub(super) handles: PathBuf,
    /// Output mesh, its format by extension, written atomically. The input's own format keeps everything
    /// but positions and normals (UVs, materials, groups, skins, animations, other PLY properties).
    #[arg(short, long)]
    pub(super) output: PathBuf,
    /// Refine this mesh (the source's vertices deformed, same faces; e.g. a `--refine none` output) instead
    /// of running the networks: the model is used only for its `nsdp.refine`.
    #[arg(long)]
    pub(super) prediction: Option<PathBuf>,
    #[command(flatten)]
    pub(super) shared: SharedArgs,
}

#[derive(Parser, Debug)]
pub(super) struct AnimateArgs {
    /// Source mesh: .obj, .ply, .gltf or .glb.
    #[arg(long)]
    pub(super) mesh: PathBuf,
    /// Keyframe file (JSON, SPEC 5): handle motions at times; frames interpolate them.
    #[arg(long)]
    pub(super) keys: PathBuf,
    /// `OUT.glb` / `OUT.gltf`: one morph target per frame and an animation that plays them; a folder (an
    /// existing one, or a path without extension): one file per frame in the input's format.
    #[arg(short, long)]
    pub(super) output: PathBuf,
    #[command(flatten)]
    pub(super) shared: SharedArgs,
}

/// Options of every deformation (`deform`, `animate`, `batch`).
#[derive(clap::Args, Debug, Clone)]
pub(super) struct SharedArgs {
    /// Model file (safetensors); default: the embedded model.
    #[arg(long)]
    pub(super) model: Option<PathBuf>,
    /// Encoder cloud: a number of surface samples, or `vertices` to use the mesh vertices.
    #[arg(long, value_parser = parse_points)]
    pub(super) points: Option<CloudSource>,
    /// `auto`: map the mesh to model space (centroid, scale); `none`: it already is in model space.
    #[arg(long, value_enum, default_value_t = NormalizeArg::Auto)]
    pub(super) normalize: NormalizeArg,
    /// Up axis of the input (`z`: z up, head toward −y; `y`: y up, facing +z as in glTF). Default: `y` for
    /// glTF/GLB input, `z` for OBJ and PLY.
    #[arg(long, value_enum)]
    pub(super) up: Option<UpArg>,
    /// Fixed model-space scale (model units per mesh unit) instead of 0.35/σ₁ of this mesh, e.g. to deform
    /// the frames of one animation consistently (`--normalize auto` only).
    #[arg(long)]
    pub(super) scale: Option<f64>,
    /// Seed of the surface sampling.
    #[arg(long, default_value_t = 0)]
    pub(super) seed: u64,
    /// `nsdp`: the networks (then `--refine`); `arap`, `harmonic`: the geometric baselines of SPEC 8, no
    /// network and no model.
    #[arg(long, value_enum, default_value_t = MethodArg::Nsdp)]
    pub(super) method: MethodArg,
    /// `arap` (default): the network's prediction as start and data term of an ARAP solve, handles exact;
    /// `none`: the network's field as it is (SPEC 1).
    #[arg(long, value_enum)]
    pub(super) refine: Option<RefineArg>,
    /// Data-term weight λ of the refinement (default: the model's `nsdp.refine`).
    #[arg(long = "lambda")]
    pub(super) lambda: Option<f64>,
    /// Local/global iterations of the refinement (default: the model's) or of `--method arap` (default 50).
    #[arg(long)]
    pub(super) iterations: Option<usize>,
    /// ARAP energy kind of the refinement (default: the model's) or of `--method arap` (default spokes):
    /// `spokes` (each vertex's edges) or `spokes-and-rims` (every edge of the faces around it; SPEC 8).
    #[arg(long, value_parser = parse_energy)]
    pub(super) energy: Option<Energy>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub(super) threads: Option<usize>,
    /// Print nothing but errors.
    #[arg(short, long)]
    pub(super) quiet: bool,
}

#[derive(Parser, Debug)]
pub(super) struct BatchArgs {
    /// Jobs, one JSON object a line: {"mesh": IN, "handles": H.json, "output": OUT, ...deform options by
    /// their long names}; relative paths are relative to the manifest's folder.
    #[arg(long)]
    pub(super) manifest: PathBuf,
    /// Run only the jobs whose 0-based index is I modulo N (e.g. `--shard $SLURM_ARRAY_TASK_ID/4`).
    #[arg(long, value_parser = parse_shard)]
    pub(super) shard: Option<Shard>,
    /// Model file (safetensors) for every job; default: the embedded model.
    #[arg(long)]
    pub(super) model: Option<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub(super) threads: Option<usize>,
    /// Print nothing on stderr but errors (the result lines still go to stdout).
    #[arg(short, long)]
    pub(super) quiet: bool,
}

#[derive(Parser, Debug)]
pub(super) struct EvalArgs {
    /// Predicted mesh (.obj, .ply, .gltf, .glb).
    #[arg(long)]
    pub(super) pred: PathBuf,
    /// Ground-truth mesh with the same connectivity.
    #[arg(long)]
    pub(super) gt: PathBuf,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub(super) json: bool,
    /// Seed of the Chamfer-distance surface samples.
    #[arg(long, default_value_t = 0)]
    pub(super) seed: u64,
}

#[derive(Parser, Debug)]
pub(super) struct InfoArgs {
    /// Model file (safetensors); default: the embedded model.
    #[arg(long)]
    pub(super) model: Option<PathBuf>,
}

#[derive(Parser, Debug)]
pub(super) struct ServeArgs {
    /// Mesh the page opens first (.obj, .ply, .gltf, .glb); others can be opened or dropped on the page.
    #[arg(long)]
    pub(super) mesh: Option<PathBuf>,
    /// Model file (safetensors); default: the embedded model.
    #[arg(long)]
    pub(super) model: Option<PathBuf>,
    /// Address to listen on; the default lets only this machine connect.
    #[arg(long, default_value = "127.0.0.1")]
    pub(super) host: String,
    /// Port to listen on (0: any free port).
    #[arg(long, default_value_t = 8321)]
    pub(super) port: u16,
    /// Worker threads of the networks (default: all cores).
    #[arg(long)]
    pub(super) threads: Option<usize>,
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum MethodArg {
    Nsdp,
    Arap,
    Harmonic,
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum RefineArg {
    Arap,
    None,
}

#[derive(ValueEnum, Clone, Copy, Debug)]
pub(super) enum NormalizeArg {
    Auto,
    None,
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum UpArg {
    Z,
    Y,
}

pub(super) fn parse_points(s: &str) -> Result<CloudSource, String> {
    if s == "vertices" {
        return Ok(CloudSource::Vertices);
    }
    match s.parse::<usize>() {
        Ok(n) if n > 0 => Ok(CloudSource::Samples(n)),
        _ => Err(format!("`{s}` is neither a positive number of samples nor `vertices`")),
    }
}

/// `--energy`'s value.
pub(super) fn parse_energy(name: &str) -> Result<Energy, String> {
    Energy::from_name(name).ok_or_else(|| format!("`{name}`: the energy is `spokes` or `spokes-and-rims`"))
}

/// `I/N` of `--shard`.
#[derive(Clone, Copy, Debug)]
pub(super) struct Shard {
    pub(super) index: usize,
    pub(super) count: usize,
}

pub(super) fn parse_shard(s: &str) -> Result<Shard, String> {
    let bad = || format!("`{s}`: a shard is I/N with 0 ≤ I < N, e.g. 0/4");
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let (index, count) = (i.trim().parse::<usize>().map_err(|_| bad())?, n.trim().parse::<usize>().map_err(|_| bad())?);
    if count == 0 || index >= count {
        return Err(bad());
    }
    Ok(Shard { index, count })
}
