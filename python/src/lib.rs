//! The Python package `nsdp` (SPEC 11): the library's [`Deformer`](nsdp_lib::pipeline::Deformer) with numpy
//! arrays in and out. Arrays are read where they lie (float32 or float64, any strides) into the library's
//! mesh, the GIL is released while the networks and solvers run, and bad input raises `ValueError` with the
//! message the CLI prints. The docstrings here are what `help(nsdp)` shows; `nsdp.pyi` has the types.

use std::path::PathBuf;
use std::sync::Arc;

use ndarray::Array2;
use nsdp_lib::handles::{HandleFile, HandleMiss, VertexHandles};
use nsdp_lib::pipeline::{self, CloudSource, GeometricSource, MethodOptions, Normalize, Options, Spelling};
use nsdp_lib::refine::{Baseline, Energy, Refine};
use nsdp_lib::{Error, Mesh, UpAxis};
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString};

type Point3 = [f32; 3];

/// The library's error as the Python exception for it: bad input (the CLI's exit 2) is `ValueError`, a
/// failed write `OSError`, anything else `RuntimeError`; the message is the CLI's.
fn py_error(e: Error) -> PyErr {
    match e {
        Error::Output(why) => PyOSError::new_err(why),
        e if e.exit_code() == 2 => PyValueError::new_err(e.to_string()),
        e => PyRuntimeError::new_err(e.to_string()),
    }
}

fn bad(why: impl Into<String>) -> PyErr {
    PyValueError::new_err(why.into())
}

/// The model and, when `threads` was given, the worker pool every computation of this deformer runs in.
struct Engine {
    deformer: pipeline::Deformer,
    pool: Option<rayon::ThreadPool>,
}

impl Engine {
    /// Runs `f` without the GIL, in this engine's pool (the global one when it has none).
    fn run<T: Send>(&self, py: Python<'_>, f: impl FnOnce() -> T + Send) -> T {
        py.detach(|| match &self.pool {
            Some(pool) => pool.install(f),
            None => f(),
        })
    }
}

/// A model ready to deform meshes: `Deformer(model=None, threads=None)`.
///
/// `model` is the path of a model file (safetensors, SPEC 3); `None` is the model embedded in the package.
/// `threads` is the number of worker threads of this deformer's computations (default: all cores). A deformer
/// can be used from several Python threads at once; the GIL is released while it computes.
#[pyclass(frozen, module = "nsdp")]
struct Deformer {
    engine: Arc<Engine>,
}

#[pymethods]
impl Deformer {
    #[new]
    #[pyo3(signature = (model = None, threads = None))]
    fn new(model: Option<PathBuf>, threads: Option<usize>) -> PyResult<Self> {
        Ok(Deformer { engine: Arc::new(engine(model, threads)?) })
    }

    /// Runs the backward network on a source mesh, once: `canonicalize(vertices, faces=None, *, normalize="auto",
    /// up="z", scale=None, points=None, seed=0)`.
    ///
    /// `vertices` is an (N, 3) float32 or float64 array and `faces` an (F, 3) integer array; with `faces=None`,
    /// `vertices` may be anything with `.vertices` and `.faces` (an `nsdp.Mesh`, a `trimesh.Trimesh`). The options
    /// are the CLI's `--normalize`, `--up`, `--scale`, `--points` (a number of samples or `"vertices"`) and
    /// `--seed`. The returned `Canonical` deforms the mesh for any number of handle sets.
    #[pyo3(signature = (vertices, faces = None, *, normalize = "auto", up = "z", scale = None, points = None, seed = 0))]
    #[allow(clippy::too_many_arguments)]
    fn canonicalize(
        &self,
        py: Python<'_>,
        vertices: &Bound<'_, PyAny>,
        faces: Option<&Bound<'_, PyAny>>,
        normalize: &str,
        up: &str,
        scale: Option<f64>,
        points: Option<&Bound<'_, PyAny>>,
        seed: u64,
    ) -> PyResult<Canonical> {
        let mesh = read_mesh_arguments(vertices, faces)?;
        let options = options(normalize, up, scale, points, seed)?;
        canonicalize(py, &self.engine, mesh, options)
    }

    fn __repr__(&self) -> String {
        let config = &self.engine.deformer.model().config;
        format!(
            "nsdp.Deformer({} parameters, {} encoder points, threads={})",
            self.engine.deformer.model().parameters,
            config.encoder.npoints_per_layer[0],
            self.engine.pool.as_ref().map_or("all".to_string(), |p| p.current_num_threads().to_string())
        )
    }
}

fn engine(model: Option<PathBuf>, threads: Option<usize>) -> PyResult<Engine> {
    let pool = match threads {
        None => None,
        Some(n) if (1..=1024).contains(&n) => Some(
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .map_err(|e| PyRuntimeError::new_err(format!("threads={n}: {e}")))?,
        ),
        Some(n) => return Err(bad(format!("threads={n}: must be between 1 and 1024"))),
    };
    let model = nsdp_lib::load_model(model.as_deref()).map_err(py_error)?;
    Ok(Engine { deformer: pipeline::Deformer::new(model), pool })
}

fn canonicalize(py: Python<'_>, engine: &Arc<Engine>, mesh: Mesh, options: Options) -> PyResult<Canonical> {
    let faces = faces_array(py, &mesh.faces);
    let canonical = engine.run(py, || engine.deformer.canonicalize(mesh, &options)).map_err(py_error)?;
    Ok(Canonical { engine: Arc::clone(engine), canonical, options, faces })
}

/// A source mesh after the backward network (`Deformer.canonicalize`): deform it with `deform(handles, ...)`
/// as often as you like; the backward network does not run again.
#[pyclass(frozen, module = "nsdp")]
struct Canonical {
    engine: Arc<Engine>,
    canonical: pipeline::Canonical,
    options: Options,
    faces: Py<PyArray2<i64>>,
}

#[pymethods]
impl Canonical {
    /// Deforms the source for `handles`: `deform(handles, *, method="nsdp", refine=None, lambda_=None,
    /// iterations=None)`.
    ///
    /// `handles` is a handle file (SPEC 5) as a dict, its JSON text, or a path (`pathlib.Path`). `method` is
    /// `"nsdp"` (the networks), `"arap"` or `"harmonic"` (the geometric baselines, no network); `refine` is
    /// `"arap"`, `"none"` (the network's field) or `None` (the model's choice), `lambda_`, `iterations` and
    /// `energy` (`"spokes"` or `"spokes-and-rims"`) override the model's refinement (or the ARAP baseline's),
    /// as the CLI's options do. Returns a
    /// `Deformation`; its vertices are the numbers `nsdp deform` writes for the same inputs.
    #[pyo3(signature = (handles, *, method = "nsdp", refine = None, lambda_ = None, iterations = None, energy = None))]
    #[allow(clippy::too_many_arguments)]
    fn deform(
        &self,
        py: Python<'_>,
        handles: &Bound<'_, PyAny>,
        method: &str,
        refine: Option<&str>,
        lambda_: Option<f64>,
        iterations: Option<usize>,
        energy: Option<&str>,
    ) -> PyResult<Deformation> {
        let handles = handle_file(py, handles)?;
        let method = Method::parse(&self.engine, method, refine, lambda_, iterations, energy)?;
        let c = &self.canonical;
        let result = self.engine.run(py, || {
            let resolved = c.resolve(&handles)?;
            Ok((run_method(&self.engine, c, &self.options, &resolved, method)?, resolved.count()))
        });
        Ok(Deformation::new(py, result.map_err(py_error)?, self.faces.clone_ref(py)))
    }

    /// Number of points in the backward encoder's cloud.
    #[getter]
    fn cloud_len(&self) -> usize {
        self.canonical.cloud_len()
    }

    /// The source's vertices, (N, 3) float64, as given (in their own units).
    #[getter]
    fn vertices<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        points_array(py, &self.canonical.source().vertices)
    }

    /// The source's faces, (F, 3) int64.
    #[getter]
    fn faces(&self, py: Python<'_>) -> Py<PyArray2<i64>> {
        self.faces.clone_ref(py)
    }

    /// Ω_b of every source vertex (the canonical pose), (N, 3) float64, in model space.
    #[getter]
    fn canonical_vertices<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        points_array(py, self.canonical.canonical_vertices())
    }

    fn __repr__(&self) -> String {
        let source = self.canonical.source();
        format!(
            "nsdp.Canonical({} vertices, {} faces, {}-point cloud)",
            source.vertices.len(),
            source.faces.len(),
            self.canonical.cloud_len()
        )
    }
}

/// What a deformation runs: the networks with a refinement, or a geometric baseline.
#[derive(Clone, Copy)]
enum Method {
    Network(Refine),
    Baseline(Baseline),
}

impl Method {
    /// The CLI's `--method`, `--refine`, `--lambda`, `--iterations` and `--energy` as keywords, with its rules
    /// on which go together ([`MethodOptions::check`], the messages in the keywords' names).
    fn parse(
        engine: &Engine,
        method: &str,
        refine: Option<&str>,
        lambda: Option<f64>,
        iterations: Option<usize>,
        energy: Option<&str>,
    ) -> PyResult<Method> {
        let energy = energy
            .map(|name| {
                Energy::from_name(name)
                    .ok_or_else(|| bad(format!("energy={name:?}: must be \"spokes\" or \"spokes-and-rims\"")))
            })
            .transpose()?;
        let refine = match refine {
            None => None,
            Some("arap") => Some(true),
            Some("none") => Some(false),
            Some(other) => return Err(bad(format!("refine={other:?}: must be \"arap\", \"none\" or None"))),
        };
        let method = match method {
            "nsdp" => pipeline::Method::Nsdp,
            "arap" => pipeline::Method::Arap,
            "harmonic" => pipeline::Method::Harmonic,
            other => return Err(bad(format!("method={other:?}: must be \"nsdp\", \"arap\" or \"harmonic\""))),
        };
        let options = MethodOptions { method, refine, lambda, iterations, energy };
        options.check(KEYWORDS, &[]).map_err(py_error)?;
        match options.baseline() {
            Some(baseline) => Ok(Method::Baseline(baseline)),
            None => options.refinement(engine.deformer.model()).map(Method::Network).map_err(py_error),
        }
    }
}

/// How the rule's messages name the keywords: `lambda_`, `method="nsdp"`.
const KEYWORDS: Spelling = Spelling {
    option: |name| if name == "lambda" { "lambda_".into() } else { name.into() },
    setting: |name, value| format!("{name}=\"{value}\""),
    and: ", ",
};

/// One deformation's result: `vertices` (N, 3) float64 in the source's units and order, `faces` (the
/// source's), and by how much the handle vertices miss their targets (model units).
#[pyclass(frozen, module = "nsdp")]
struct Deformation {
    /// The deformed vertices, (N, 3) float64, in the source's units and vertex order.
    #[pyo3(get)]
    vertices: Py<PyArray2<f64>>,
    /// The source's faces, (F, 3) int64.
    #[pyo3(get)]
    faces: Py<PyArray2<i64>>,
    /// (RMS, max) distance of the handle vertices to their targets before the refinement (the network's miss;
    /// for a baseline, the source's), model units.
    #[pyo3(get)]
    miss_before: (f64, f64),
    /// (RMS, max) distance of the handle vertices to their targets in the output, model units.
    #[pyo3(get)]
    miss_after: (f64, f64),
    /// Number of handle vertices (pinned ones included).
    #[pyo3(get)]
    handle_count: usize,
}

impl Deformation {
    fn new(py: Python<'_>, (d, handle_count): (pipeline::Deformation, usize), faces: Py<PyArray2<i64>>) -> Self {
        let miss = |m: HandleMiss| (m.rms as f64, m.max as f64);
        Deformation {
            vertices: points_array(py, &d.vertices).unbind(),
            faces,
            miss_before: miss(d.before),
            miss_after: miss(d.after),
            handle_count,
        }
    }
}

#[pymethods]
impl Deformation {
    fn __repr__(&self) -> String {
        format!(
            "nsdp.Deformation({} handle vertices, miss {:.4} RMS / {:.4} max before, {:.4} / {:.4} after)",
            self.handle_count, self.miss_before.0, self.miss_before.1, self.miss_after.0, self.miss_after.1
        )
    }
}

/// A triangle mesh read from a file (`read_mesh`): `vertices` (N, 3) float64, `faces` (F, 3) int64.
#[pyclass(frozen, module = "nsdp", name = "Mesh")]
struct PyMesh {
    /// Vertex positions, (N, 3) float64, in file order.
    #[pyo3(get)]
    vertices: Py<PyArray2<f64>>,
    /// Triangles, (F, 3) int64, 0-based (polygons fan-triangulated).
    #[pyo3(get)]
    faces: Py<PyArray2<i64>>,
}

#[pymethods]
impl PyMesh {
    fn __repr__(&self, py: Python<'_>) -> String {
        format!("nsdp.Mesh({} vertices, {} faces)", self.vertices.bind(py).shape()[0], self.faces.bind(py).shape()[0])
    }
}

/// Reads a mesh file (.obj, .ply, .gltf, .glb) as the CLI does: `read_mesh(path) -> Mesh` with `.vertices`
/// and `.faces`.
#[pyfunction]
fn read_mesh(py: Python<'_>, path: PathBuf) -> PyResult<PyMesh> {
    let (mesh, _) = py.detach(|| nsdp_lib::read_mesh(&path)).map_err(|e| py_error(e.into()))?;
    Ok(PyMesh { vertices: points_array(py, &mesh.vertices).unbind(), faces: faces_array(py, &mesh.faces) })
}

/// Writes a mesh file, its format by extension, atomically: `write_mesh(path, vertices, faces=None)` (with
/// `faces=None`, `vertices` may be anything with `.vertices` and `.faces`, e.g. a `Deformation`).
#[pyfunction]
#[pyo3(signature = (path, vertices, faces = None))]
fn write_mesh(
    py: Python<'_>,
    path: PathBuf,
    vertices: &Bound<'_, PyAny>,
    faces: Option<&Bound<'_, PyAny>>,
) -> PyResult<()> {
    let mesh = read_mesh_arguments(vertices, faces)?;
    py.detach(|| nsdp_lib::write_mesh(&path, &mesh)).map_err(|e| match e {
        nsdp_lib::GeomError::Io { .. } => PyOSError::new_err(e.to_string()),
        e => py_error(e.into()),
    })
}

/// Deforms a mesh once: `deform(vertices, faces, handles, *, model=None, threads=None, ...)` takes the options
/// of `Deformer.canonicalize` and `Canonical.deform` and returns a `Deformation`. The baselines
/// (`method="arap"`, `"harmonic"`) run no network; for several edits of one mesh, canonicalize it once instead.
#[pyfunction]
#[pyo3(signature = (vertices, faces, handles, *, model = None, threads = None, method = "nsdp", refine = None,
    lambda_ = None, iterations = None, energy = None, normalize = "auto", up = "z", scale = None, points = None,
    seed = 0))]
#[allow(clippy::too_many_arguments)]
fn deform(
    py: Python<'_>,
    vertices: &Bound<'_, PyAny>,
    faces: Option<&Bound<'_, PyAny>>,
    handles: &Bound<'_, PyAny>,
    model: Option<PathBuf>,
    threads: Option<usize>,
    method: &str,
    refine: Option<&str>,
    lambda_: Option<f64>,
    iterations: Option<usize>,
    energy: Option<&str>,
    normalize: &str,
    up: &str,
    scale: Option<f64>,
    points: Option<&Bound<'_, PyAny>>,
    seed: u64,
) -> PyResult<Deformation> {
    let mesh = read_mesh_arguments(vertices, faces)?;
    let options = options(normalize, up, scale, points, seed)?;
    let handles = handle_file(py, handles)?;
    let engine = Arc::new(engine(model, threads)?);
    let method = Method::parse(&engine, method, refine, lambda_, iterations, energy)?;
    let faces = faces_array(py, &mesh.faces);
    let result = engine.run(py, || deform_mesh(&engine.deformer, mesh, &options, &handles, method, None));
    Ok(Deformation::new(py, result.map_err(py_error)?, faces))
}

/// `nsdp deform` (SPEC 6) as a function: `deform_file(mesh, handles, output, *, ...)` reads the mesh and handle
/// files, deforms and writes `output` (its format by extension; the input's own format keeps the rest of the
/// file), the same bytes as `nsdp deform --mesh MESH --handles HANDLES -o OUTPUT` with the same options
/// (`up=None`: the format's convention). Returns the `Deformation`.
#[pyfunction]
#[pyo3(signature = (mesh, handles, output, *, model = None, threads = None, method = "nsdp", refine = None,
    lambda_ = None, iterations = None, energy = None, normalize = "auto", up = None, scale = None, points = None,
    seed = 0))]
#[allow(clippy::too_many_arguments)]
fn deform_file(
    py: Python<'_>,
    mesh: PathBuf,
    handles: PathBuf,
    output: PathBuf,
    model: Option<PathBuf>,
    threads: Option<usize>,
    method: &str,
    refine: Option<&str>,
    lambda_: Option<f64>,
    iterations: Option<usize>,
    energy: Option<&str>,
    normalize: &str,
    up: Option<&str>,
    scale: Option<f64>,
    points: Option<&Bound<'_, PyAny>>,
    seed: u64,
) -> PyResult<Deformation> {
    nsdp_lib::check_output_path(&output).map_err(py_error)?;
    let (source_mesh, source) = py.detach(|| nsdp_lib::read_mesh(&mesh)).map_err(|e| py_error(e.into()))?;
    let handles = HandleFile::read(&handles).map_err(|e| py_error(e.into()))?;
    let up = up.unwrap_or(match source.format.default_up() {
        UpAxis::Y => "y",
        UpAxis::Z => "z",
    });
    let options = options(normalize, up, scale, points, seed)?;
    let engine = engine(model, threads)?;
    let method = Method::parse(&engine, method, refine, lambda_, iterations, energy)?;
    let faces = faces_array(py, &source_mesh.faces);
    let result = engine
        .run(py, || deform_mesh(&engine.deformer, source_mesh, &options, &handles, method, Some((&output, &source))));
    Ok(Deformation::new(py, result.map_err(py_error)?, faces))
}

/// The deformation of `mesh` for `handles` by `method`, written to `write`'s path in its source's format when
/// given; and the number of handle vertices. Bad handles fail before the networks run, as in the CLI.
fn deform_mesh(
    deformer: &pipeline::Deformer,
    mesh: Mesh,
    options: &Options,
    handles: &HandleFile,
    method: Method,
    write: Option<(&PathBuf, &nsdp_lib::MeshSource)>,
) -> Result<(pipeline::Deformation, usize), Error> {
    options.check()?;
    let resolved = handles.resolve(&mesh, &options.to_model(&mesh))?;
    let written = |rest: &Mesh, deformation: &pipeline::Deformation| match write {
        Some((path, source)) => source.write(path, rest, &deformation.vertices).map_err(|e| match e {
            nsdp_lib::GeomError::Io { .. } => Error::Output(e.to_string()),
            other => Error::Mesh(other),
        }),
        None => Ok(()),
    };
    let deformation = match method {
        Method::Network(refine) => {
            let canonical = deformer.canonicalize(mesh, options)?;
            let deformation = deformer.deform_resolved(&canonical, &resolved, refine)?;
            written(canonical.source(), &deformation)?;
            deformation
        }
        Method::Baseline(baseline) => {
            let deformation = GeometricSource::new(&mesh, options)?.deform(&resolved, baseline)?;
            written(&mesh, &deformation)?;
            deformation
        }
    };
    Ok((deformation, resolved.count()))
}

/// A deformation of a canonicalised source by `method`, for handles resolved on it.
fn run_method(
    engine: &Engine,
    canonical: &pipeline::Canonical,
    options: &Options,
    handles: &VertexHandles,
    method: Method,
) -> Result<pipeline::Deformation, Error> {
    match method {
        Method::Network(refine) => engine.deformer.deform_resolved(canonical, handles, refine),
        Method::Baseline(baseline) => GeometricSource::new(canonical.source(), options)?.deform(handles, baseline),
    }
}

/// The options of `canonicalize`: the CLI's `--normalize`, `--up`, `--scale`, `--points` and `--seed`.
fn options(
    normalize: &str,
    up: &str,
    scale: Option<f64>,
    points: Option<&Bound<'_, PyAny>>,
    seed: u64,
) -> PyResult<Options> {
    let axis = match up {
        "z" => UpAxis::Z,
        "y" => UpAxis::Y,
        other => return Err(bad(format!("up={other:?}: must be \"z\" or \"y\""))),
    };
    let normalize = match (normalize, scale) {
        ("none", _) if axis == UpAxis::Y => {
            return Err(bad("up=\"y\" maps axes during normalisation; it cannot go with normalize=\"none\""))
        }
        ("none", Some(_)) => return Err(bad("scale cannot go with normalize=\"none\"")),
        ("none", None) => Normalize::None,
        ("auto", None) => Normalize::Auto(axis),
        ("auto", Some(s)) if s.is_finite() && s > 0.0 => Normalize::FixedScale(axis, s),
        ("auto", Some(s)) => return Err(bad(format!("scale={s}: must be a positive number"))),
        (other, _) => return Err(bad(format!("normalize={other:?}: must be \"auto\" or \"none\""))),
    };
    let points = match points {
        None => None,
        Some(p) if p.extract::<&str>().ok() == Some("vertices") => Some(CloudSource::Vertices),
        Some(p) => match p.extract::<usize>() {
            Ok(n) if n > 0 => Some(CloudSource::Samples(n)),
            _ => return Err(bad(format!("points={p}: neither a positive number of samples nor \"vertices\""))),
        },
    };
    let options = Options { points, normalize, seed };
    options.check().map_err(py_error)?;
    Ok(options)
}

/// A handle file from a dict (as JSON), its JSON text, or a path (`os.PathLike`).
fn handle_file(py: Python<'_>, handles: &Bound<'_, PyAny>) -> PyResult<HandleFile> {
    let parsed = if let Ok(text) = handles.cast::<PyString>() {
        HandleFile::parse(&text.to_cow()?)
    } else if handles.is_instance_of::<PyDict>() {
        let text: String = py.import("json")?.call_method1("dumps", (handles,))?.extract()?;
        HandleFile::parse(&text)
    } else if let Ok(path) = handles.extract::<PathBuf>() {
        HandleFile::read(&path)
    } else {
        return Err(bad(format!("handles: a dict, JSON text or a path, not {}", handles.get_type().name()?)));
    };
    parsed.map_err(|e| py_error(e.into()))
}

/// The mesh of `(vertices, faces)`, or of `vertices.vertices` and `vertices.faces` when `faces` is `None`.
fn read_mesh_arguments(vertices: &Bound<'_, PyAny>, faces: Option<&Bound<'_, PyAny>>) -> PyResult<Mesh> {
    let (vertices, faces) = match faces {
        Some(faces) => (vertices.clone(), faces.clone()),
        None if vertices.hasattr("vertices")? && vertices.hasattr("faces")? => {
            (vertices.getattr("vertices")?, vertices.getattr("faces")?)
        }
        None => return Err(bad("faces: required unless the mesh has .vertices and .faces")),
    };
    let vertices = read_points(&vertices)?;
    let faces = read_faces(&faces, vertices.len())?;
    Ok(Mesh { vertices, faces })
}

/// (N, 3) positions as the library's f32 points. float32 and float64 arrays (any strides) are read where
/// they lie, one pass into the mesh's own buffer; anything else goes through `numpy.asarray(x, float64)`.
fn read_points(array: &Bound<'_, PyAny>) -> PyResult<Vec<Point3>> {
    if let Ok(a) = array.extract::<PyReadonlyArray2<'_, f64>>() {
        return points_of(a.as_array().view(), |c| c as f32);
    }
    if let Ok(a) = array.extract::<PyReadonlyArray2<'_, f32>>() {
        return points_of(a.as_array().view(), |c| c);
    }
    let converted = numpy_asarray(array, "float64")?;
    let a: PyReadonlyArray2<'_, f64> =
        converted.extract().map_err(|_| bad(format!("vertices: expected an (N, 3) array, got {}", describe(array))))?;
    points_of(a.as_array().view(), |c| c as f32)
}

fn points_of<T: Copy>(a: ndarray::ArrayView2<'_, T>, to_f32: impl Fn(T) -> f32) -> PyResult<Vec<Point3>> {
    if a.ncols() != 3 {
        return Err(bad(format!("vertices: expected an (N, 3) array, got shape {:?}", a.shape())));
    }
    Ok(a.rows().into_iter().map(|r| [to_f32(r[0]), to_f32(r[1]), to_f32(r[2])]).collect())
}

/// (F, 3) vertex indices, each checked against `n` vertices.
fn read_faces(array: &Bound<'_, PyAny>, n: usize) -> PyResult<Vec<[u32; 3]>> {
    if let Ok(a) = array.extract::<PyReadonlyArray2<'_, i64>>() {
        return faces_of(a.as_array().view(), n);
    }
    if let Ok(a) = array.extract::<PyReadonlyArray2<'_, i32>>() {
        return faces_of(a.as_array().view(), n);
    }
    if let Ok(a) = array.extract::<PyReadonlyArray2<'_, u32>>() {
        return faces_of(a.as_array().view(), n);
    }
    let converted = numpy_asarray(array, "int64")?;
    let a: PyReadonlyArray2<'_, i64> = converted
        .extract()
        .map_err(|_| bad(format!("faces: expected an (F, 3) integer array, got {}", describe(array))))?;
    faces_of(a.as_array().view(), n)
}

fn faces_of<T: Copy + Into<i64>>(a: ndarray::ArrayView2<'_, T>, n: usize) -> PyResult<Vec<[u32; 3]>> {
    if a.ncols() != 3 {
        return Err(bad(format!("faces: expected an (F, 3) array, got shape {:?}", a.shape())));
    }
    if a.nrows() == 0 {
        return Err(bad("faces: the mesh has no faces (a triangle mesh is needed)"));
    }
    let mut faces = Vec::with_capacity(a.nrows());
    for (f, row) in a.rows().into_iter().enumerate() {
        let mut face = [0u32; 3];
        for (k, &i) in row.iter().enumerate() {
            let i: i64 = i.into();
            if i < 0 || i as u64 >= n as u64 {
                return Err(bad(format!("faces: face {f} has vertex index {i}, out of range ({n} vertices)")));
            }
            face[k] = i as u32;
        }
        faces.push(face);
    }
    Ok(faces)
}

fn numpy_asarray<'py>(array: &Bound<'py, PyAny>, dtype: &str) -> PyResult<Bound<'py, PyAny>> {
    let numpy = array.py().import("numpy")?;
    numpy.call_method1("asarray", (array, dtype)).map_err(|e| bad(format!("{}: {e}", describe(array))))
}

fn describe(array: &Bound<'_, PyAny>) -> String {
    match array.getattr("shape") {
        Ok(shape) => format!("shape {shape}"),
        Err(_) => array.get_type().name().map_or("an object".to_string(), |n| n.to_string()),
    }
}

/// Positions as an (N, 3) float64 array (exact: every f32 is a f64).
fn points_array<'py>(py: Python<'py>, points: &[Point3]) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((points.len(), 3), |(i, c)| points[i][c] as f64).into_pyarray(py)
}

fn faces_array(py: Python<'_>, faces: &[[u32; 3]]) -> Py<PyArray2<i64>> {
    Array2::from_shape_fn((faces.len(), 3), |(i, c)| faces[i][c] as i64).into_pyarray(py).unbind()
}

/// The `nsdp` module.
#[pymodule]
fn nsdp(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<Deformer>()?;
    m.add_class::<Canonical>()?;
    m.add_class::<Deformation>()?;
    m.add_class::<PyMesh>()?;
    m.add_function(wrap_pyfunction!(deform, m)?)?;
    m.add_function(wrap_pyfunction!(deform_file, m)?)?;
    m.add_function(wrap_pyfunction!(read_mesh, m)?)?;
    m.add_function(wrap_pyfunction!(write_mesh, m)?)?;
    Ok(())
}
