//! The refinement of the network's prediction and the geometric baselines (SPEC 8), with the model's chosen
//! refinement (`nsdp.refine` metadata).

pub use nsdp_geom::Energy;
use nsdp_geom::{harmonic_deform, Arap, ArapOptions, GeomError, Mesh, Point3, Surface};
use nsdp_nn::Model;

use crate::error::Error;
use crate::handles::VertexHandles;

/// The metadata key holding a model's refinement, JSON `{"method": "arap", "lambda": L, "iterations": N}`
/// with an optional `"energy": "spokes" | "spokes-and-rims"` (SPEC 8; spokes when absent).
pub const METADATA_KEY: &str = "nsdp.refine";

/// The refinement of a model whose file does not say (`nsdp.refine` absent, e.g. a converted release
/// checkpoint): the values chosen on the validation split for the embedded model (docs/MODEL.md).
pub const FALLBACK: Refine =
    Refine::Arap { lambda: FALLBACK_LAMBDA, iterations: FALLBACK_ITERATIONS, energy: Energy::Spokes };

/// λ of [`FALLBACK`], also the λ of `--refine arap` on a model whose metadata says `none`.
pub const FALLBACK_LAMBDA: f64 = 0.0;

/// Iterations of [`FALLBACK`].
pub const FALLBACK_ITERATIONS: usize = 20;

/// Iterations of the ARAP baseline (`--method arap`) unless `--iterations` says otherwise.
pub const ARAP_ITERATIONS: usize = 50;

/// How the network's prediction y becomes the output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Refine {
    /// The network's field as it is (SPEC 1; the parity path).
    None,
    /// ARAP with the data term λ·d̄·Σ‖x − y‖², handles hard, started from y (SPEC 8).
    Arap { lambda: f64, iterations: usize, energy: Energy },
}

impl Refine {
    /// The model's refinement: its `nsdp.refine` metadata, or [`FALLBACK`] when it has none.
    pub fn of_model(model: &Model) -> Result<Refine, Error> {
        match model.metadata.get(METADATA_KEY) {
            None => Ok(FALLBACK),
            Some(text) => {
                Refine::parse(text).map_err(|why| Error::Input(format!("model metadata {METADATA_KEY}: {why}")))
            }
        }
    }

    /// Parses the `nsdp.refine` JSON.
    pub fn parse(text: &str) -> Result<Refine, String> {
        let value: serde_json::Value = serde_json::from_str(text).map_err(|e| e.to_string())?;
        let object = value.as_object().ok_or("expected a JSON object")?;
        if let Some(key) = object.keys().find(|k| !matches!(k.as_str(), "method" | "lambda" | "iterations" | "energy"))
        {
            return Err(format!("unknown key `{key}`"));
        }
        match object.get("method").and_then(|m| m.as_str()) {
            Some("none") => Ok(Refine::None),
            Some("arap") => {
                let lambda = object.get("lambda").and_then(|v| v.as_f64()).ok_or("`lambda` must be a number")?;
                let iterations =
                    object.get("iterations").and_then(|v| v.as_u64()).ok_or("`iterations` must be a whole number")?;
                let energy = match object.get("energy") {
                    None => Energy::Spokes,
                    Some(e) => e.as_str().and_then(Energy::from_name).ok_or(ENERGY_NAMES)?,
                };
                let refine = Refine::Arap { lambda, iterations: iterations as usize, energy };
                refine.check().map(|()| refine)
            }
            _ => Err("`method` must be \"arap\" or \"none\"".into()),
        }
    }

    /// The `nsdp.refine` JSON of this refinement.
    pub fn to_metadata(&self) -> String {
        match self {
            Refine::None => r#"{"method":"none"}"#.to_string(),
            // Spokes is written as before (no key), so existing metadata reads and writes back the same.
            Refine::Arap { lambda, iterations, energy: Energy::Spokes } => {
                serde_json::json!({"method": "arap", "lambda": lambda, "iterations": iterations}).to_string()
            }
            Refine::Arap { lambda, iterations, energy } => serde_json::json!(
                {"method": "arap", "lambda": lambda, "iterations": iterations, "energy": energy.name()}
            )
            .to_string(),
        }
    }

    /// λ finite and ≥ 0, at most [`MAX_ITERATIONS`] iterations.
    pub fn check(&self) -> Result<(), String> {
        match *self {
            Refine::Arap { lambda, .. } if !(lambda.is_finite() && lambda >= 0.0) => {
                Err(format!("λ = {lambda}: must be a finite number ≥ 0"))
            }
            Refine::Arap { iterations, .. } if iterations > MAX_ITERATIONS => {
                Err(format!("{iterations} iterations: at most {MAX_ITERATIONS}"))
            }
            _ => Ok(()),
        }
    }
}

/// What `"energy"` may be.
const ENERGY_NAMES: &str = "`energy` must be \"spokes\" or \"spokes-and-rims\"";

/// Upper bound of an iteration count (a typo guard: each iteration is a full local/global step).
pub const MAX_ITERATIONS: usize = 10_000;

/// A geometric baseline: no network, the same handles (SPEC 8).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Baseline {
    /// ARAP from the source, handles hard, λ = 0.
    Arap { iterations: usize, energy: Energy },
    /// Harmonic displacement, handles exact.
    Harmonic,
}

/// Runs `refine` on the prediction `y` (model space) of `mesh`'s vertices with `handles` hard: the output
/// positions, in model space. `surface` is the welded surface of `mesh` in model space. A rotating handle's
/// vertices start the rotation fit at its R (SPEC 5).
pub fn refine(
    surface: &Surface,
    handles: &VertexHandles,
    y: Vec<Point3>,
    refine: Refine,
) -> Result<Vec<Point3>, Error> {
    match refine {
        Refine::None => Ok(y),
        Refine::Arap { lambda, iterations, energy } => {
            let options = ArapOptions { energy, ..ArapOptions::default() };
            let arap = Arap::with_options(surface, &handle_mask(handles), lambda, options).map_err(internal)?;
            // y is the start and the data term; what nothing anchors keeps it (follows the network).
            arap_solve(&arap, handles, Some(&y), iterations)
        }
    }
}

/// The welded surface of `model_mesh` that [`refine`] needs for `refine` (its faces kept for the
/// spokes-and-rims energy).
pub fn surface(model_mesh: &Mesh, refine: Refine) -> Surface {
    match refine {
        Refine::Arap { energy: Energy::SpokesAndRims, .. } => Surface::with_faces(model_mesh),
        _ => Surface::new(model_mesh),
    }
}

/// Runs a geometric baseline on `model_mesh` (already in model space) with `handles` hard.
pub fn baseline(model_mesh: &Mesh, handles: &VertexHandles, baseline: Baseline) -> Result<Vec<Point3>, Error> {
    let surface = match baseline {
        Baseline::Arap { energy: Energy::SpokesAndRims, .. } => Surface::with_faces(model_mesh),
        _ => Surface::new(model_mesh),
    };
    match baseline {
        Baseline::Harmonic => harmonic_deform(&surface, &handles.targets).map_err(internal),
        Baseline::Arap { iterations, energy } => {
            let options = ArapOptions { energy, ..ArapOptions::default() };
            let arap = Arap::with_options(&surface, &handle_mask(handles), 0.0, options).map_err(internal)?;
            arap_solve(&arap, handles, None, iterations)
        }
    }
}

/// Which vertices `handles` holds (the handle set an [`Arap`] is factorised for).
pub fn handle_mask(handles: &VertexHandles) -> Vec<bool> {
    handles.targets.iter().map(Option::is_some).collect()
}

/// `arap` solved for `handles`' targets, the rotations of a rotating handle's vertices seeded with its R.
pub fn arap_solve(
    arap: &Arap<'_>,
    handles: &VertexHandles,
    data: Option<&[Point3]>,
    iterations: usize,
) -> Result<Vec<Point3>, Error> {
    arap.solve_with_rotations(&handles.targets, data, iterations, &handles.rotation_seeds()).map_err(internal)
}

fn internal(e: GeomError) -> Error {
    Error::Internal(e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Found by `fuzz/run.sh refine`: without serde_json's correctly rounded float parsing, a λ with more digits
    /// than an f64 holds parsed one ulp off, and writing it back and reading it again gave a different λ.
    #[test]
    fn long_lambda_round_trips() {
        let digits = "0.009223372036854775807";
        let r = Refine::parse(&format!(r#"{{"method":"arap","lambda":{digits},"iterations":20}}"#)).unwrap();
        // std's parse is correctly rounded.
        assert_eq!(r, Refine::Arap { lambda: digits.parse().unwrap(), iterations: 20, energy: Energy::Spokes });
        assert_eq!(Refine::parse(&r.to_metadata()).unwrap(), r);
    }

    #[test]
    fn refine_metadata_round_trips_and_bad_values_are_refused() {
        let r = Refine::Arap { lambda: 0.003, iterations: 20, energy: Energy::Spokes };
        assert_eq!(Refine::parse(&r.to_metadata()).unwrap(), r);
        assert_eq!(Refine::parse(r#"{"method":"none"}"#).unwrap(), Refine::None);
        let rims = Refine::Arap { lambda: 0.0, iterations: 20, energy: Energy::SpokesAndRims };
        assert_eq!(rims.to_metadata(), r#"{"energy":"spokes-and-rims","iterations":20,"lambda":0.0,"method":"arap"}"#);
        assert_eq!(Refine::parse(&rims.to_metadata()).unwrap(), rims);
        let spokes = r#"{"method":"arap","lambda":0,"iterations":20,"energy":"spokes"}"#;
        assert_eq!(
            Refine::parse(spokes).unwrap(),
            Refine::Arap { lambda: 0.0, iterations: 20, energy: Energy::Spokes }
        );
        for bad in [
            r#"{"method":"arap","lambda":0.1,"iterations":3,"energy":"rims"}"#,
            r#"{"method":"arap","lambda":0.1,"iterations":3,"energy":1}"#,
            r#"{"method":"arap","lambda":-1,"iterations":3}"#,
            r#"{"method":"arap","lambda":0.1}"#,
            r#"{"method":"arap","lambda":0.1,"iterations":3,"extra":1}"#,
            r#"{"method":"laplace"}"#,
            "[1]",
            "not json",
        ] {
            assert!(Refine::parse(bad).is_err(), "{bad}");
        }
    }
}
