//! nsdp: deform triangle meshes from a few dragged handles with Neural Shape Deformation Priors
//! (Tang et al., NeurIPS 2022), on the CPU. See `SPEC.md` of the project for the contract.
//!
//! ```no_run
//! use nsdp::{handles::HandleFile, pipeline::{Deformer, Options}, Mesh};
//! let deformer = Deformer::new(nsdp::load_model(None)?);
//! let mesh = Mesh::read_obj("fox.obj".as_ref())?;
//! let canonical = deformer.canonicalize(mesh, &Options::default())?;    // backward network, once
//! let handles = HandleFile::read("lift.json".as_ref())?;
//! let out = deformer.deform(&canonical, &handles)?;   // forward network + the model's refinement, per edit
//! out.write_obj("out.obj".as_ref())?;
//! # Ok::<(), nsdp::Error>(())
//! ```

pub mod cloud;
pub mod error;
pub mod handles;
pub mod keyframes;
pub mod pipeline;
pub mod refine;
pub mod serve;

use std::path::Path;

pub use error::Error;
pub use nsdp_geom::{
    encode_plain, metrics, parse_mesh, read_mesh, write_atomic, write_mesh, write_morph_animation, Format, GeomError,
    Mesh, MeshSource, Metrics, UpAxis,
};
pub use nsdp_nn::Model;

/// The model embedded in the binary (`models/default.safetensors` at build time), if it was present.
pub const EMBEDDED_MODEL: Option<&[u8]> = embedded();

#[cfg(nsdp_default_model)]
const fn embedded() -> Option<&'static [u8]> {
    Some(include_bytes!("../models/default.safetensors"))
}

#[cfg(not(nsdp_default_model))]
const fn embedded() -> Option<&'static [u8]> {
    None
}

/// Loads a model file, or the embedded default model when `path` is `None`.
pub fn load_model(path: Option<&Path>) -> Result<Model, Error> {
    match path {
        Some(p) => {
            let bytes = std::fs::read(p).map_err(|e| Error::Input(format!("{}: {e}", p.display())))?;
            Model::from_bytes(&bytes).map_err(|error| Error::Model { source: p.display().to_string(), error })
        }
        None => {
            let bytes = EMBEDDED_MODEL.ok_or_else(|| {
                Error::Input("this nsdp was built without an embedded model: pass --model FILE.safetensors".into())
            })?;
            Model::from_bytes(bytes).map_err(|error| Error::Model { source: "embedded model".into(), error })
        }
    }
}

/// Refuses an output path before anything runs (`nsdp deform -o`, the Python package's `deform_file`): its
/// folder must exist, it must not be a folder, and its extension must name a mesh format.
pub fn check_output_path(output: &Path) -> Result<(), Error> {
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
    Format::of_path(output)?;
    Ok(())
}
