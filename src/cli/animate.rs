//! `nsdp animate`: one canonicalisation, one deformation per frame of a keyframe file (SPEC 5), written as a
//! GLB whose morph targets are the frames, or as one file per frame.

use std::path::{Path, PathBuf};
use std::time::Instant;

use nsdp::keyframes::Keyframes;
use nsdp::pipeline::{Deformation, Deformer, GeometricSource};
use nsdp::refine::Baseline;
use nsdp::{Error, Mesh, MeshSource};

use super::args::AnimateArgs;
use super::io::{output_error, read_source};
use super::options::{check_method_options, describe, refine_option, set_threads};
use super::progress::Progress;

/// Most bytes of morph-target positions one GLB animation may hold (frames × vertices × 12); beyond, the
/// frames go to a folder.
const MAX_MORPH_BYTES: usize = 1 << 31;

/// Where the frames go.
enum Output {
    /// One GLB: the source with a morph target per frame and an animation that plays them.
    Glb(PathBuf),
    /// One file per frame, `frame_0000.<ext>`, in the input's format (keeping the rest of its file).
    Folder { path: PathBuf, exists: bool },
}

fn output_kind(path: &Path) -> Result<Output, Error> {
    if path.is_dir() {
        return Ok(Output::Folder { path: path.to_path_buf(), exists: true });
    }
    let parent = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if !parent.is_dir() {
        return Err(Error::Input(format!("{}: the folder {} does not exist", path.display(), parent.display())));
    }
    match path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase()) {
        None => Ok(Output::Folder { path: path.to_path_buf(), exists: false }),
        Some(e) if e == "glb" => Ok(Output::Glb(path.to_path_buf())),
        Some(e) => Err(Error::Input(format!(
            "{}: animate writes a .glb (morph-target animation) or a folder of frames, not .{e}",
            path.display()
        ))),
    }
}

pub(super) fn animate(args: AnimateArgs) -> Result<(), Error> {
    let shared = &args.shared;
    set_threads(shared.threads)?;
    let output = output_kind(&args.output)?;
    let say = |msg: String| {
        if !shared.quiet {
            eprintln!("nsdp: {msg}");
        }
    };
    let start = Instant::now();
    let (mesh, source) = read_source(&args.mesh)?;
    let keys = Keyframes::read(&args.keys)?;
    check_method_options(shared, None)?;
    let options = shared.options(source.format)?;
    options.check()?;
    // Every frame's handles are resolved (and the keys checked) before any network runs.
    let frames = keys.frames(&mesh, &options.to_model(&mesh))?;
    if let Output::Glb(_) = output {
        let bytes = frames.len().saturating_mul(mesh.vertices.len()).saturating_mul(12);
        if bytes > MAX_MORPH_BYTES {
            return Err(Error::Input(format!(
                "{}: {} frames × {} vertices is {:.1} GB of morph targets, more than a GLB should hold; write to a \
                 folder instead (-o DIR)",
                args.output.display(),
                frames.len(),
                mesh.vertices.len(),
                bytes as f64 / 1e9
            )));
        }
    }
    say(format!(
        "{}: {} vertices; {} frames at {} fps from {} keys",
        args.mesh.display(),
        mesh.vertices.len(),
        frames.len(),
        keys.fps(),
        args.keys.display()
    ));
    // The networks (or the baseline's model space) first, so that the progress counts frames only.
    #[allow(clippy::large_enum_variant)] // one value, made once
    enum Engine {
        Network { deformer: Deformer, canonical: nsdp::pipeline::Canonical, refine: nsdp::refine::Refine },
        Geometric { source: GeometricSource, baseline: Baseline },
    }
    let engine = match shared.baseline() {
        None => {
            let deformer = Deformer::new(nsdp::load_model(shared.model.as_deref())?);
            let refine = refine_option(shared, &deformer)?;
            say(format!("refine {}", describe(refine)));
            let spinner = super::progress::Spinner::new("canonicalising", !shared.quiet);
            let canonical = deformer.canonicalize(mesh.clone(), &options)?;
            drop(spinner);
            Engine::Network { deformer, canonical, refine }
        }
        Some(baseline) => Engine::Geometric { source: GeometricSource::new(&mesh, &options)?, baseline },
    };
    let mut sink = Sink::new(&output, &source, &mesh)?;
    let mut progress = Progress::new("frames", frames.len(), !shared.quiet);
    let mut worst = 0.0f32;
    let t = Instant::now();
    for frame in &frames {
        let d: Deformation = match &engine {
            Engine::Network { deformer, canonical, refine } => deformer.deform_resolved(canonical, frame, *refine)?,
            Engine::Geometric { source, baseline } => source.deform(frame, *baseline)?,
        };
        worst = worst.max(d.after.max);
        sink.push(d.vertices)?;
        progress.step();
    }
    progress.finish();
    let per_frame = t.elapsed().as_secs_f64() / frames.len() as f64;
    sink.finish(keys.fps())?;
    say(format!(
        "wrote {} ({} frames, {:.3} s a frame, {:.2} s in all; handles miss by {:.4} at most, model units)",
        args.output.display(),
        frames.len(),
        per_frame,
        start.elapsed().as_secs_f64(),
        worst
    ));
    Ok(())
}

/// Receives the frames as they are deformed.
struct Sink<'a> {
    output: &'a Output,
    source: &'a MeshSource,
    rest: &'a Mesh,
    /// GLB: every frame's positions, written at the end.
    frames: Vec<Vec<[f32; 3]>>,
    /// Folder: where the frames are written now (a temporary sibling when the folder is new), and the count.
    folder: Option<PathBuf>,
    written: usize,
    extension: String,
}

impl<'a> Sink<'a> {
    fn new(output: &'a Output, source: &'a MeshSource, rest: &'a Mesh) -> Result<Sink<'a>, Error> {
        let extension = source.format.extension().to_string();
        let folder = match output {
            Output::Glb(_) => None,
            Output::Folder { path, exists: true } => Some(path.clone()),
            Output::Folder { path, exists: false } => {
                // A new folder appears whole: frames go to a hidden sibling, renamed at the end.
                let name = path.file_name().map_or("frames".into(), |n| n.to_string_lossy().into_owned());
                let temp = path.with_file_name(format!(".{name}.{}.tmp", std::process::id()));
                std::fs::create_dir(&temp).map_err(|e| Error::Output(format!("{}: {e}", temp.display())))?;
                Some(temp)
            }
        };
        Ok(Sink { output, source, rest, frames: Vec::new(), folder, written: 0, extension })
    }

    fn push(&mut self, vertices: Vec<[f32; 3]>) -> Result<(), Error> {
        match &self.folder {
            None => self.frames.push(vertices),
            Some(dir) => {
                let path = dir.join(format!("frame_{:04}.{}", self.written, self.extension));
                self.source.write(&path, self.rest, &vertices).map_err(output_error)?;
            }
        }
        self.written += 1;
        Ok(())
    }

    fn finish(&mut self, fps: f64) -> Result<(), Error> {
        match self.output {
            Output::Glb(path) => {
                let bytes =
                    self.source.encode_animation(path, self.rest, &self.frames, fps as f32).map_err(output_error)?;
                nsdp::write_atomic(path, &bytes).map_err(output_error)
            }
            Output::Folder { exists: true, .. } => Ok(()),
            Output::Folder { path, exists: false } => {
                let temp = self.folder.take().expect("a new folder has a temporary one");
                std::fs::rename(&temp, path).map_err(|e| {
                    let _ = std::fs::remove_dir_all(&temp);
                    Error::Output(format!("{}: {e}", path.display()))
                })
            }
        }
    }

    /// A failed animation into a new folder leaves nothing behind.
    fn abandon(&mut self) {
        if let Output::Folder { exists: false, .. } = self.output {
            if let Some(temp) = self.folder.take() {
                let _ = std::fs::remove_dir_all(temp);
            }
        }
    }
}

impl Drop for Sink<'_> {
    /// An animation that stopped early (an error, a panic) leaves no new folder behind.
    fn drop(&mut self) {
        self.abandon();
    }
}
