//! From the parsed options to the library's: the deformation options, the baseline or refinement, the worker
//! threads, and the rules on which options go together.

use std::path::Path;

use nsdp::pipeline::{Deformer, Method, MethodOptions, Normalize, Options, Spelling};
use nsdp::refine::{Baseline, Energy, Refine};
use nsdp::{Error, Format, UpAxis};

use super::args::{MethodArg, NormalizeArg, RefineArg, SharedArgs, UpArg};

/// Most worker threads `--threads` may ask for (each is an OS thread with its own stack and scratch buffers).
const MAX_THREADS: usize = 1024;

pub(super) fn set_threads(threads: Option<usize>) -> Result<(), Error> {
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

impl SharedArgs {
    /// The deformation options for an input of `format` (its up axis unless `--up` says), not yet checked
    /// ([`Options::check`]).
    pub(super) fn options(&self, format: Format) -> Result<Options, Error> {
        Ok(Options { points: self.points, normalize: normalize_option(self, format)?, seed: self.seed })
    }

    /// `--method`, `--refine`, `--lambda`, `--iterations` and `--energy` for the library's rule and defaults.
    pub(super) fn method_options(&self) -> MethodOptions {
        let method = match self.method {
            MethodArg::Nsdp => Method::Nsdp,
            MethodArg::Arap => Method::Arap,
            MethodArg::Harmonic => Method::Harmonic,
        };
        let refine = self.refine.map(|r| r == RefineArg::Arap);
        MethodOptions { method, refine, lambda: self.lambda, iterations: self.iterations, energy: self.energy }
    }

    /// The geometric baseline `--method arap|harmonic` asks for; `None` for the networks.
    pub(super) fn baseline(&self) -> Option<Baseline> {
        self.method_options().baseline()
    }
}

/// The method options only where they mean something ([`MethodOptions::check`], which the Python package
/// runs too), `--model` and `--points` with the networks only, and `--prediction` refined.
pub(super) fn check_method_options(shared: &SharedArgs, prediction: Option<&Path>) -> Result<(), Error> {
    let network_only = [(shared.model.is_some(), "model"), (shared.points.is_some(), "points")];
    let given: Vec<&str> = network_only.iter().filter(|(given, _)| *given).map(|(_, name)| *name).collect();
    shared.method_options().check(Spelling::CLI, &given)?;
    if prediction.is_some() && shared.refine == Some(RefineArg::None) {
        return Err(Error::Input("--prediction is refined: it cannot go with --refine none".into()));
    }
    Ok(())
}

/// The refinement: the model's (`nsdp.refine`), with the command line's overrides.
pub(super) fn refine_option(shared: &SharedArgs, deformer: &Deformer) -> Result<Refine, Error> {
    shared.method_options().refinement(deformer.model())
}

/// The refinement as the log line names it.
pub(super) fn describe(refine: Refine) -> String {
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
