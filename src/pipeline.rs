//! The deformation pipeline (SPEC 1): normalise → sample the encoder cloud → backward encoding →
//! canonicalise samples and vertices → transfer handles → forward encoding → decode vertices → de-normalise.
//!
//! [`Deformer::canonicalize`] does everything that depends only on the source mesh, so one [`Canonical`] can be
//! deformed many times with different handles without running the backward network again.

use std::sync::OnceLock;

use ndarray::Array2;
use nsdp_geom::{model_space, Mesh, Point3, Similarity, Surface, UpAxis};
use nsdp_nn::{Model, TdNet};

pub use crate::cloud::CloudSource;
use crate::cloud::{CloudPoints, EncoderCloud};
use crate::error::Error;
use crate::handles::{HandleFile, HandleMiss, VertexHandles};
use crate::refine::{self, Baseline, Energy, Refine, ARAP_ITERATIONS, FALLBACK_ITERATIONS, FALLBACK_LAMBDA};

/// Most surface samples an encoder cloud may have ([`CloudSource::Samples`]). The networks are trained on a few
/// thousand, and each sample holds about 1 KB through the encoders (200,000 samples: 0.2 GB peak with the
/// embedded model), so this is about 10 GB; a larger request is refused before anything is allocated instead
/// of aborting on a failed allocation.
pub const MAX_CLOUD_SAMPLES: usize = 10_000_000;

/// How the source mesh is brought into model space (SPEC 4).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Normalize {
    /// Centroid and scale from the mesh's surface moments, with the given axis convention.
    Auto(UpAxis),
    /// Centroid from the surface moments, a fixed scale (model units per mesh unit), e.g. to deform the frames
    /// of an animation at one scale.
    FixedScale(UpAxis, f64),
    /// The mesh is already in model space.
    None,
}

/// Options of a deformation.
#[derive(Debug, Clone, PartialEq)]
pub struct Options {
    /// The encoder cloud; `None` = `Samples(npoints_per_layer[0])` of the model.
    pub points: Option<CloudSource>,
    /// Model-space mapping.
    pub normalize: Normalize,
    /// Seed of the surface sampling.
    pub seed: u64,
}

impl Options {
    /// The source mesh's model-space transform under these options.
    pub fn to_model(&self, mesh: &Mesh) -> Similarity {
        match self.normalize {
            Normalize::Auto(up) => model_space(mesh, up),
            Normalize::FixedScale(up, scale) => Similarity::new(model_space(mesh, up).center(), scale, up),
            Normalize::None => Similarity::identity(),
        }
    }

    /// Refuses options no mesh can satisfy: more than [`MAX_CLOUD_SAMPLES`] samples.
    pub fn check(&self) -> Result<(), Error> {
        match self.points {
            Some(CloudSource::Samples(n)) if n > MAX_CLOUD_SAMPLES => Err(Error::Input(format!(
                "--points {n}: at most {MAX_CLOUD_SAMPLES} surface samples (each takes about 1 KB of memory in the \
                 encoders)"
            ))),
            _ => Ok(()),
        }
    }
}

impl Default for Options {
    fn default() -> Self {
        Options { points: None, normalize: Normalize::Auto(UpAxis::Z), seed: 0 }
    }
}

/// A source mesh after the backward network: everything a deformation needs that does not depend on handles.
pub struct Canonical {
    source: Mesh,
    to_model: Similarity,
    /// The source in model space.
    model_mesh: Mesh,
    /// The encoder clouds' points.
    points: CloudPoints,
    /// Ω_b of every sample (empty for a vertex cloud).
    canonical_samples: Vec<Point3>,
    canonical_vertices: Vec<Point3>,
    /// The welded surface in model space, built on the first refinement.
    surface: OnceLock<Surface>,
    /// The same with its faces, for the spokes-and-rims energy.
    surface_with_faces: OnceLock<Surface>,
}

impl Canonical {
    /// The source mesh, in its own units.
    pub fn source(&self) -> &Mesh {
        &self.source
    }

    /// The source's model-space transform.
    pub fn to_model(&self) -> &Similarity {
        &self.to_model
    }

    /// Ω_b of every source vertex, in model space.
    pub fn canonical_vertices(&self) -> &[Point3] {
        &self.canonical_vertices
    }

    /// Number of points in the backward encoder's cloud.
    pub fn cloud_len(&self) -> usize {
        self.points.len(self.source.vertices.len())
    }

    /// `handles` resolved on this source, targets in model space.
    pub fn resolve(&self, handles: &HandleFile) -> Result<VertexHandles, Error> {
        Ok(handles.resolve(&self.source, &self.to_model)?)
    }

    /// A prediction `y` of the source's vertices (model space) finished by `refine` for `handles` (resolved on
    /// this source): y is the start and the data term of the refinement (SPEC 8), the output in the source's
    /// units. `y` may come from other handles than these (the editor refines the last prediction while a
    /// handle is dragged).
    pub fn finish(&self, handles: &VertexHandles, y: Vec<Point3>, refine: Refine) -> Result<Deformation, Error> {
        let before = handles.miss(&y);
        // The parity path (`Refine::None`) never builds the welded surface.
        let vertices = match refine {
            Refine::None => y,
            _ => refine::refine(self.surface_for(refine), handles, y, refine)?,
        };
        Ok(measured(handles, before, vertices, &self.to_model))
    }

    /// The welded surface of the source in model space (SPEC 8), built once.
    pub fn surface(&self) -> &Surface {
        self.surface.get_or_init(|| Surface::new(&self.model_mesh))
    }

    /// The welded surface [`refine`] needs for `refine` (with its faces for the spokes-and-rims energy), built
    /// once.
    pub fn surface_for(&self, refine: Refine) -> &Surface {
        match refine {
            Refine::Arap { energy: Energy::SpokesAndRims, .. } => {
                self.surface_with_faces.get_or_init(|| Surface::with_faces(&self.model_mesh))
            }
            _ => self.surface(),
        }
    }
}

/// The forward network's input for one set of handles: points in model space, canonical positions, handles.
pub struct ForwardInput {
    /// The encoder cloud with mask and masked targets, in the source's model space.
    pub cloud: EncoderCloud,
    /// Ω_b of every cloud point.
    pub canonical: Vec<Point3>,
    /// The handles resolved on the source's vertices (targets in model space).
    pub handles: VertexHandles,
}

impl ForwardInput {
    /// The forward encoder's `[N, 7]` input: canonical xyz, target·mask, mask (SPEC 2).
    pub fn matrix(&self) -> Array2<f32> {
        let cloud = &self.cloud;
        Array2::from_shape_fn((self.canonical.len(), 7), |(i, c)| match c {
            0..=2 => self.canonical[i][c],
            3..=5 => cloud.targets[i][c - 3] * cloud.mask[i],
            _ => cloud.mask[i],
        })
    }
}

/// One deformation's result.
#[derive(Debug, Clone)]
pub struct Deformation {
    /// The output vertex positions, in the source's units (the faces are the source's).
    pub vertices: Vec<Point3>,
    /// How far the handle vertices are from their targets before the refinement (the network's miss; for a
    /// baseline, the source's), model units.
    pub before: HandleMiss,
    /// How far they are in the output.
    pub after: HandleMiss,
}

/// A model ready to deform meshes.
pub struct Deformer {
    model: Model,
}

impl Deformer {
    /// Wraps a loaded model.
    pub fn new(model: Model) -> Self {
        Deformer { model }
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Normalises the source, samples the encoder cloud, runs the backward encoder and canonicalises the cloud
    /// and every vertex. The mesh is kept in the result ([`Canonical::source`]).
    pub fn canonicalize(&self, mesh: Mesh, options: &Options) -> Result<Canonical, Error> {
        check_source(&mesh)?;
        options.check()?;
        let to_model = options.to_model(&mesh);
        let model_mesh = Mesh { vertices: to_model.apply_all(&mesh.vertices), faces: mesh.faces.clone() };
        let config = &self.model.config;
        let source = options.points.unwrap_or(CloudSource::Samples(config.encoder.npoints_per_layer[0]));
        let points = CloudPoints::choose(&model_mesh, source, options.seed);
        let cloud = points.positions(&model_mesh);
        let needed = config.min_cloud_points();
        if cloud.len() < needed {
            return Err(Error::Input(format!(
                "the encoder cloud has {} points, this model needs at least {needed} (--points)",
                cloud.len()
            )));
        }
        let backward = self.model.backward.encode(points_matrix(&cloud).view(), None);
        let canonical_vertices = self.model.backward.decode(&backward, &model_mesh.vertices);
        let canonical_samples = match points {
            CloudPoints::Samples(_) => self.model.backward.decode(&backward, &cloud),
            CloudPoints::Vertices(_) => Vec::new(),
        };
        Ok(Canonical {
            source: mesh,
            to_model,
            model_mesh,
            points,
            canonical_samples,
            canonical_vertices,
            surface: OnceLock::new(),
            surface_with_faces: OnceLock::new(),
        })
    }

    /// The forward network's input for `handles` on a canonicalised source (SPEC 5 transfer).
    pub fn forward_input(&self, canonical: &Canonical, handles: &HandleFile) -> Result<ForwardInput, Error> {
        Ok(self.forward_input_resolved(canonical, canonical.resolve(handles)?))
    }

    /// [`Deformer::forward_input`] for handles already resolved on this source ([`Canonical::resolve`]).
    pub fn forward_input_resolved(&self, canonical: &Canonical, vertex_handles: VertexHandles) -> ForwardInput {
        let c = canonical;
        let cap = self.model.config.encoder.npoints_per_layer[0];
        let (cloud, canonical) =
            c.points.forward(&c.model_mesh, &c.canonical_vertices, &c.canonical_samples, &vertex_handles, cap);
        ForwardInput { cloud, canonical, handles: vertex_handles }
    }

    /// Deforms a canonicalised source with `handles` as `nsdp deform` does by default: the network, then the
    /// model's refinement (`nsdp.refine`, SPEC 8). The output mesh is in the source's units.
    pub fn deform(&self, canonical: &Canonical, handles: &HandleFile) -> Result<Mesh, Error> {
        let refine = Refine::of_model(&self.model)?;
        let vertices = self.deform_refined(canonical, handles, refine)?.vertices;
        Ok(Mesh { vertices, faces: canonical.source.faces.clone() })
    }

    /// The network's field (SPEC 1, no refinement) at every vertex, in the source's units (the faces are the
    /// source's), and how far the handle vertices are from their targets (model units).
    pub fn deform_vertices(
        &self,
        canonical: &Canonical,
        handles: &HandleFile,
    ) -> Result<(Vec<Point3>, HandleMiss), Error> {
        let (vertex_handles, vertices) = self.predict(canonical, handles)?;
        let miss = vertex_handles.miss(&vertices);
        Ok((canonical.to_model.inverse_all(&vertices), miss))
    }

    /// The network's deformation finished by `refine` (SPEC 8): with [`Refine::Arap`] the prediction is the
    /// start and the data term of an ARAP solve on the welded source, handles hard.
    pub fn deform_refined(
        &self,
        canonical: &Canonical,
        handles: &HandleFile,
        refine: Refine,
    ) -> Result<Deformation, Error> {
        self.deform_resolved(canonical, &canonical.resolve(handles)?, refine)
    }

    /// The network's prediction for `handles` at every vertex, in model space, and the handles resolved on
    /// the source; [`Canonical::finish`] makes it a [`Deformation`].
    pub fn predict(&self, canonical: &Canonical, handles: &HandleFile) -> Result<(VertexHandles, Vec<Point3>), Error> {
        let vertex_handles = canonical.resolve(handles)?;
        let predicted = self.predict_resolved(canonical, &vertex_handles);
        Ok((vertex_handles, predicted))
    }

    /// The network's prediction at every vertex (model space) for handles resolved on this source.
    fn predict_resolved(&self, canonical: &Canonical, handles: &VertexHandles) -> Vec<Point3> {
        let input = self.forward_input_resolved(canonical, handles.clone());
        self.deform_model_space(&input, &canonical.canonical_vertices)
    }

    /// The network's deformation for handles resolved on this source, finished by `refine`: what
    /// [`Deformer::deform_refined`] does after resolving (`nsdp animate` resolves every frame's handles once).
    pub fn deform_resolved(
        &self,
        canonical: &Canonical,
        handles: &VertexHandles,
        refine: Refine,
    ) -> Result<Deformation, Error> {
        canonical.finish(handles, self.predict_resolved(canonical, handles), refine)
    }

    /// Ω_f of `queries` (canonical positions) conditioned on `input`, in model space.
    pub fn deform_model_space(&self, input: &ForwardInput, queries: &[Point3]) -> Vec<Point3> {
        let forward: &TdNet = &self.model.forward;
        let encoded = forward.encode(input.matrix().view(), None);
        forward.decode(&encoded, queries)
    }
}

/// What a deformation runs (`--method`, SPEC 8): the networks (then their refinement), or a geometric baseline.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Method {
    #[default]
    Nsdp,
    Arap,
    Harmonic,
}

/// The method options of one deformation as a front end was given them, before any default: the CLI's
/// `--method`, `--refine`, `--lambda`, `--iterations` and `--energy`, the Python package's `method=`,
/// `refine=`, `lambda_=`, `iterations=` and `energy=`. [`MethodOptions::check`] holds the one rule on which of
/// them go together, for both.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MethodOptions {
    pub method: Method,
    /// `Some(true)`: `arap`, `Some(false)`: `none` (the network's field), `None`: the model's choice.
    pub refine: Option<bool>,
    pub lambda: Option<f64>,
    pub iterations: Option<usize>,
    pub energy: Option<Energy>,
}

/// How a front end writes its options in error messages ([`MethodOptions::check`]).
#[derive(Clone, Copy)]
pub struct Spelling {
    /// An option by its command-line long name (`lambda`): `--lambda` on the command line.
    pub option: fn(&str) -> String,
    /// An option set to a value (`method`, `nsdp`): `--method nsdp` on the command line.
    pub setting: fn(&str, &str) -> String,
    /// Between two settings (`--method nsdp --refine arap`).
    pub and: &'static str,
}

impl Spelling {
    /// The command line's: `--lambda`, `--method nsdp`.
    pub const CLI: Spelling =
        Spelling { option: |name| format!("--{name}"), setting: |name, value| format!("--{name} {value}"), and: " " };
}

impl MethodOptions {
    /// Refuses options that mean nothing with the others (`--lambda` with a baseline, `--iterations` with the
    /// harmonic one, ...) and a baseline's iteration count out of range, in `spelling`. `network_only`: other
    /// options given that only the networks use (the CLI's `model`, `points`), by their long names.
    pub fn check(&self, spelling: Spelling, network_only: &[&str]) -> Result<(), Error> {
        let Spelling { option, setting, and } = spelling;
        let refuse = |message: String| Err(Error::Input(message));
        if self.method != Method::Nsdp {
            if let Some(name) = self.refine.map(|_| "refine").into_iter().chain(network_only.iter().copied()).next() {
                let nsdp = setting("method", "nsdp");
                return refuse(format!("{} goes with {nsdp} only (the baselines use no network)", option(name)));
            }
            if self.lambda.is_some() {
                let (nsdp, arap) = (setting("method", "nsdp"), setting("refine", "arap"));
                return refuse(format!("{} goes with {nsdp}{and}{arap} only", option("lambda")));
            }
        }
        if self.method == Method::Harmonic && self.iterations.is_some() {
            return refuse(format!("{}: the harmonic baseline is one solve", option("iterations")));
        }
        if self.method == Method::Harmonic && self.energy.is_some() {
            let arap = setting("method", "arap");
            return refuse(format!("{} goes with {arap} or the ARAP refinement", option("energy")));
        }
        if self.refine == Some(false) && (self.lambda.is_some() || self.iterations.is_some() || self.energy.is_some()) {
            let (lambda, iterations, energy) = (option("lambda"), option("iterations"), option("energy"));
            let (arap, none) = (setting("refine", "arap"), setting("refine", "none"));
            return refuse(format!("{lambda} / {iterations} / {energy} go with {arap}, not {none}"));
        }
        if let Some(Baseline::Arap { iterations, energy }) = self.baseline() {
            let refine = Refine::Arap { lambda: 0.0, iterations, energy };
            refine.check().or_else(|why| refuse(format!("{}: {why}", option("iterations"))))?;
        }
        Ok(())
    }

    /// The geometric baseline `--method arap|harmonic` asks for (ARAP: [`ARAP_ITERATIONS`] unless
    /// `iterations`); `None` for the networks.
    pub fn baseline(&self) -> Option<Baseline> {
        match self.method {
            Method::Nsdp => None,
            Method::Harmonic => Some(Baseline::Harmonic),
            Method::Arap => Some(Baseline::Arap {
                iterations: self.iterations.unwrap_or(ARAP_ITERATIONS),
                energy: self.energy.unwrap_or_default(),
            }),
        }
    }

    /// The networks' refinement with `model` ([`refinement`]).
    pub fn refinement(&self, model: &Model) -> Result<Refine, Error> {
        refinement(model, self.refine, self.lambda, self.iterations, self.energy)
    }
}

/// The refinement a deformation with the networks runs (`--refine`, `--lambda`, `--iterations`; SPEC 8): the
/// model's `nsdp.refine` with `lambda`, `iterations` and `energy` overriding its values. `arap`: `Some(false)` asks for the
/// network's field (`--refine none`), `Some(true)` for a refinement even where the model says `none`, `None`
/// for the model's choice. The CLI and the Python package both use it, so their outputs are the same.
pub fn refinement(
    model: &Model,
    arap: Option<bool>,
    lambda: Option<f64>,
    iterations: Option<usize>,
    energy: Option<Energy>,
) -> Result<Refine, Error> {
    if arap == Some(false) {
        return Ok(Refine::None);
    }
    let overridden = lambda.is_some() || iterations.is_some() || energy.is_some();
    let (model_lambda, model_iterations, model_energy) = match Refine::of_model(model)? {
        Refine::Arap { lambda, iterations, energy } => (lambda, iterations, energy),
        // A model that says `none` keeps its field unless a refinement is asked for.
        Refine::None if arap.is_none() && !overridden => return Ok(Refine::None),
        Refine::None => (FALLBACK_LAMBDA, FALLBACK_ITERATIONS, Energy::Spokes),
    };
    let refine = Refine::Arap {
        lambda: lambda.unwrap_or(model_lambda),
        iterations: iterations.unwrap_or(model_iterations),
        energy: energy.unwrap_or(model_energy),
    };
    refine.check().map_err(|why| Error::Input(format!("--lambda / --iterations: {why}")))?;
    Ok(refine)
}

/// A geometric baseline of SPEC 8 (no network): `mesh` deformed by `handles`, solved in model space.
pub fn deform_geometric(
    mesh: &Mesh,
    handles: &HandleFile,
    options: &Options,
    baseline: Baseline,
) -> Result<Deformation, Error> {
    let source = GeometricSource::new(mesh, options)?;
    source.deform(&handles.resolve(mesh, &source.to_model)?, baseline)
}

/// A source in model space for the geometric baselines, deformed by handles resolved on it (`nsdp animate`
/// with `--method arap|harmonic`: one frame after another).
pub struct GeometricSource {
    to_model: Similarity,
    model_mesh: Mesh,
}

impl GeometricSource {
    /// `mesh` checked and mapped to model space by `options`.
    pub fn new(mesh: &Mesh, options: &Options) -> Result<GeometricSource, Error> {
        check_source(mesh)?;
        let to_model = options.to_model(mesh);
        Ok(GeometricSource {
            model_mesh: Mesh { vertices: to_model.apply_all(&mesh.vertices), faces: mesh.faces.clone() },
            to_model,
        })
    }

    /// The baseline's deformation for `handles` (resolved on the source with [`GeometricSource::to_model`]).
    pub fn deform(&self, handles: &VertexHandles, baseline: Baseline) -> Result<Deformation, Error> {
        geometric(&self.to_model, &self.model_mesh, handles, baseline)
    }

    /// The model-space transform of the source.
    pub fn to_model(&self) -> &Similarity {
        &self.to_model
    }
}

fn geometric(
    to_model: &Similarity,
    model_mesh: &Mesh,
    handles: &VertexHandles,
    baseline: Baseline,
) -> Result<Deformation, Error> {
    let before = handles.miss(&model_mesh.vertices);
    let vertices = refine::baseline(model_mesh, handles, baseline)?;
    Ok(measured(handles, before, vertices, to_model))
}

/// `refine` of a prediction made elsewhere (`prediction`: `mesh`'s vertices deformed, in `mesh`'s units,
/// e.g. an earlier `--refine none` output), without the networks: the same solve as
/// [`Deformer::deform_refined`] on the same model space. `handles` are resolved on `mesh` with
/// `options.to_model(mesh)`.
pub fn refine_prediction(
    mesh: &Mesh,
    handles: &VertexHandles,
    options: &Options,
    prediction: &[Point3],
    refine: Refine,
) -> Result<Deformation, Error> {
    check_source(mesh)?;
    if prediction.len() != mesh.vertices.len() || prediction.iter().flatten().any(|c| !c.is_finite()) {
        return Err(Error::Input(format!(
            "the prediction must have the mesh's {} vertices, all finite (it has {})",
            mesh.vertices.len(),
            prediction.len()
        )));
    }
    let GeometricSource { to_model, model_mesh } = GeometricSource::new(mesh, options)?;
    let y = to_model.apply_all(prediction);
    let before = handles.miss(&y);
    let vertices = refine::refine(&refine::surface(&model_mesh, refine), handles, y, refine)?;
    Ok(measured(handles, before, vertices, &to_model))
}

/// A solve's result (`vertices` in model space) as a [`Deformation`]: its handle miss, `before` the miss of
/// where it started, the positions mapped back to the source's units.
fn measured(handles: &VertexHandles, before: HandleMiss, vertices: Vec<Point3>, to_model: &Similarity) -> Deformation {
    let after = handles.miss(&vertices);
    Deformation { vertices: to_model.inverse_all(&vertices), before, after }
}

fn points_matrix(points: &[Point3]) -> Array2<f32> {
    Array2::from_shape_fn((points.len(), 3), |(i, c)| points[i][c])
}

/// Refuses a source mesh no deformation can use: a non-finite vertex, or no surface (no model space, nothing
/// to sample: [`Mesh::check_surface`]).
fn check_source(mesh: &Mesh) -> Result<(), Error> {
    if let Some(i) = mesh.vertices.iter().position(|v| v.iter().any(|c| !c.is_finite())) {
        return Err(Error::Input(format!("mesh vertex {i} has a non-finite coordinate")));
    }
    Ok(mesh.check_surface()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn method_options_that_do_not_go_together_are_refused_in_the_front_ends_spelling() {
        let keywords = Spelling {
            option: |name| if name == "lambda" { "lambda_".into() } else { name.into() },
            setting: |name, value| format!("{name}=\"{value}\""),
            and: ", ",
        };
        let arap = MethodOptions { method: Method::Arap, ..MethodOptions::default() };
        let harmonic = MethodOptions { method: Method::Harmonic, ..MethodOptions::default() };
        let field = MethodOptions { refine: Some(false), ..MethodOptions::default() };
        let no_network = "only (the baselines use no network)";
        let cases = [
            (MethodOptions { refine: Some(true), ..arap }, format!("--refine goes with --method nsdp {no_network}")),
            (MethodOptions { lambda: Some(0.1), ..arap }, "--lambda goes with --method nsdp --refine arap only".into()),
            (
                MethodOptions { iterations: Some(3), ..harmonic },
                "--iterations: the harmonic baseline is one solve".into(),
            ),
            (
                MethodOptions { energy: Some(Energy::Spokes), ..harmonic },
                "--energy goes with --method arap or the ARAP refinement".into(),
            ),
            (
                MethodOptions { iterations: Some(3), ..field },
                "--lambda / --iterations / --energy go with --refine arap, not --refine none".into(),
            ),
            (
                MethodOptions { iterations: Some(10_001), ..arap },
                "--iterations: 10001 iterations: at most 10000".into(),
            ),
        ];
        for (options, message) in &cases {
            assert_eq!(options.check(Spelling::CLI, &[]).unwrap_err().to_string(), *message);
        }
        let in_keywords = |options: MethodOptions| options.check(keywords, &[]).unwrap_err().to_string();
        assert_eq!(in_keywords(cases[0].0), format!("refine goes with method=\"nsdp\" {no_network}"));
        assert_eq!(in_keywords(cases[1].0), "lambda_ goes with method=\"nsdp\", refine=\"arap\" only");
        assert_eq!(
            in_keywords(cases[4].0),
            "lambda_ / iterations / energy go with refine=\"arap\", not refine=\"none\""
        );
        // Other network-only options, after --refine.
        assert_eq!(
            arap.check(Spelling::CLI, &["model", "points"]).unwrap_err().to_string(),
            format!("--model goes with --method nsdp {no_network}")
        );
        for fine in [MethodOptions::default(), MethodOptions { iterations: Some(10_000), ..arap }, harmonic, field] {
            assert!(fine.check(Spelling::CLI, &[]).is_ok(), "{fine:?}");
        }
        assert_eq!(arap.baseline(), Some(Baseline::Arap { iterations: ARAP_ITERATIONS, energy: Energy::Spokes }));
        assert_eq!(MethodOptions::default().baseline(), None);
    }

    fn tetrahedron(scale: f32) -> Mesh {
        let v = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0]];
        Mesh {
            vertices: v.iter().map(|p: &[f32; 3]| p.map(|c| c * scale + 5.0)).collect(),
            faces: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        }
    }

    #[test]
    fn absurd_sample_counts_are_bad_input() {
        let options = |n| Options { points: Some(CloudSource::Samples(n)), ..Options::default() };
        let e = options(20_000_000_000_000).check().unwrap_err();
        assert_eq!(e.exit_code(), 2);
        assert!(e.to_string().starts_with("--points 20000000000000: at most 10000000 surface samples"), "{e}");
        assert!(options(MAX_CLOUD_SAMPLES).check().is_ok() && Options::default().check().is_ok());
    }

    #[test]
    fn fixed_scale_keeps_the_centroid_and_uses_the_given_scale() {
        let mesh = tetrahedron(1.0);
        let auto = Options { normalize: Normalize::Auto(UpAxis::Z), ..Options::default() }.to_model(&mesh);
        let fixed = Options { normalize: Normalize::FixedScale(UpAxis::Z, auto.scale() as f64), ..Options::default() };
        let fixed = fixed.to_model(&mesh);
        for &p in &mesh.vertices {
            let (a, b) = (auto.apply(p), fixed.apply(p));
            assert!((0..3).all(|k| (a[k] - b[k]).abs() < 1e-6), "{a:?} vs {b:?}");
        }
        // A mesh twice as large at the same fixed scale comes out twice as large.
        let big = tetrahedron(2.0);
        let f2 = Options { normalize: Normalize::FixedScale(UpAxis::Z, 0.5), ..Options::default() }.to_model(&big);
        let f1 = Options { normalize: Normalize::FixedScale(UpAxis::Z, 0.5), ..Options::default() }.to_model(&mesh);
        let d = |t: &Similarity, m: &Mesh| {
            let (a, b) = (t.apply(m.vertices[0]), t.apply(m.vertices[3]));
            ((0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f32>()).sqrt()
        };
        assert!((d(&f2, &big) - 2.0 * d(&f1, &mesh)).abs() < 1e-5);
    }
}
