//! Golden-file parity with the PyTorch reference (`tools/make_golden.py`) and with the release's own outputs
//! (`release-small`): identical FPS/kNN indices, every stage within 1e-5 relative, positions within 1e-4.

mod common;

use common::{flatten, max_abs_error, relative_error, Golden};
use ndarray::{Array2, ArrayView2};
use nsdp_nn::{portable_model_file, Config, Model, TdNet, Trace};

const STAGE_RTOL: f64 = 1e-5;
const POSITION_ATOL: f64 = 1e-4;

fn load_model(golden: &Golden, model_file: Option<&str>) -> Model {
    let bytes = match model_file {
        Some(name) => std::fs::read(common::golden_path(name)).expect("golden model file"),
        None => {
            assert_eq!(golden.metadata["weights"], "portable_init");
            let config = Config::from_json(&golden.metadata["config"]).expect("golden config");
            portable_model_file(&config, golden.metadata["seed"].parse().expect("seed"))
        }
    };
    Model::from_bytes(&bytes).expect("golden model loads")
}

fn matrix(golden: &Golden, name: &str) -> Array2<f32> {
    let s = golden.shape(name);
    Array2::from_shape_vec((s[0], s[1]), golden.f(name).to_vec()).unwrap()
}

/// Worst relative error seen, by stage, for the report printed with `--nocapture`.
struct Report(Vec<(String, f64)>);

impl Report {
    fn check_rel(&mut self, name: &str, got: &[f32], want: &[f32]) {
        let e = relative_error(got, want);
        self.0.push((name.to_string(), e));
        assert!(e <= STAGE_RTOL, "{name}: relative error {e:.3e} > {STAGE_RTOL:e}");
    }

    fn check_abs(&mut self, name: &str, got: &[f32], want: &[f32]) {
        let e = max_abs_error(got, want);
        self.0.push((format!("{name} (max abs)"), e));
        assert!(e <= POSITION_ATOL, "{name}: max abs error {e:.3e} > {POSITION_ATOL:e}");
    }

    fn print(&self, case: &str) {
        let worst = self.0.iter().filter(|(n, _)| !n.ends_with("(max abs)")).fold(("", 0.0), |w, (n, e)| {
            if *e > w.1 {
                (n.as_str(), *e)
            } else {
                w
            }
        });
        println!("{case}: {} checks, worst stage {} at {:.2e}", self.0.len(), worst.0, worst.1);
        for (n, e) in &self.0 {
            println!("  {n:<48} {e:.2e}");
        }
    }
}

/// Encoder stages, FPS/kNN indices and decoder of one network against the golden trace.
fn check_network(net: &TdNet, golden: &Golden, prefix: &str, report: &mut Report) {
    let input = matrix(golden, &format!("{prefix}.input"));
    let mut trace = Trace::default();
    let encoded = net.encode(input.view(), Some(&mut trace));
    for (name, (idx, _)) in &trace.indices {
        let key = format!("{prefix}.{name}");
        assert_eq!(idx, &golden.idx(&key), "{key}: indices differ");
    }
    let expected_indices =
        golden.ints.keys().filter(|k| k.starts_with(&format!("{prefix}.")) && !k.contains("decoder")).count();
    assert_eq!(trace.indices.len(), expected_indices, "{prefix}: index sets traced vs golden");
    for (name, f) in &trace.stages {
        let key = format!("{prefix}.stage.{name}");
        report.check_rel(&key, f.as_slice().unwrap(), golden.f(&key));
    }
    let expected_stages = golden.floats.keys().filter(|k| k.starts_with(&format!("{prefix}.stage."))).count();
    assert_eq!(trace.stages.len(), expected_stages, "{prefix}: stages traced vs golden");

    let e = &encoded.encoding;
    report.check_rel(&format!("{prefix}.anchors"), &flatten(&e.anchors), golden.f(&format!("{prefix}.anchors")));
    report.check_rel(&format!("{prefix}.local"), e.local.as_slice().unwrap(), golden.f(&format!("{prefix}.local")));
    report.check_rel(&format!("{prefix}.global"), e.global.as_slice().unwrap(), golden.f(&format!("{prefix}.global")));

    let queries = golden.points(&format!("{prefix}.decoder.queries"));
    assert_eq!(net.decoder_neighbours(&encoded, &queries), golden.idx(&format!("{prefix}.decoder.knn")));
    let out = flatten(&net.decode(&encoded, &queries));
    report.check_rel(&format!("{prefix}.decoder.output"), &out, golden.f(&format!("{prefix}.decoder.output")));
    report.check_abs(&format!("{prefix}.decoder.output"), &out, golden.f(&format!("{prefix}.decoder.output")));
}

/// How the end-to-end check feeds the forward network.
#[derive(Clone, Copy, PartialEq)]
enum ForwardInput {
    /// Built from nsdp's own canonicalised cloud: the whole pipeline from the inputs alone.
    Ours,
    /// The reference's `forward.input`. For the released configuration with random weights the canonical
    /// cloud collapses to a blob (std ≈ 0.03, median spacing 1e-3), so float32 rounding (≈ 2e-6) flips
    /// near-tied FPS picks and the forward encoding is legitimately different; every other step is still ours.
    Reference,
}

/// The end-to-end call `NSDP.forward(cloud, handle_target, handle_mask, queries)`.
fn end_to_end(model: &Model, golden: &Golden, report: &mut Report, forward_input: ForwardInput) {
    let cloud = golden.points("input.cloud");
    let queries = golden.points("input.queries");
    let backward =
        model.backward.encode(ArrayView2::from_shape((cloud.len(), 3), golden.f("input.cloud")).unwrap(), None);
    let canonical_cloud = model.backward.decode(&backward, &cloud);
    let canonical_queries = model.backward.decode(&backward, &queries);
    report.check_abs("canonical.cloud", &flatten(&canonical_cloud), golden.f("canonical.cloud"));
    report.check_abs("canonical.queries", &flatten(&canonical_queries), golden.f("canonical.queries"));

    let input = match forward_input {
        ForwardInput::Reference => matrix(golden, "forward.input"),
        ForwardInput::Ours => {
            let (target, mask) = (golden.f("input.handle_target"), golden.f("input.handle_mask"));
            Array2::from_shape_fn((cloud.len(), 7), |(i, c)| match c {
                0..=2 => canonical_cloud[i][c],
                3..=5 => target[3 * i + c - 3],
                _ => mask[i],
            })
        }
    };
    let forward = model.forward.encode(input.view(), None);
    let out = model.forward.decode(&forward, &canonical_queries);
    let gold = golden.f("output.queries");
    if forward_input == ForwardInput::Reference {
        // The decoder's anchor choice is discontinuous: a canonical query 2e-6 away from the reference's can
        // pick another 7th anchor. Such queries are checked by `check_network` (decoded at the reference's
        // canonical queries); here every query whose anchor set agrees must match, and flips must stay rare.
        let k = model.config.decoder.nneigh;
        let ours = model.forward.decoder_neighbours(&forward, &canonical_queries);
        let reference = golden.idx("forward.decoder.knn");
        let same: Vec<usize> =
            (0..queries.len()).filter(|&q| ours[q * k..(q + 1) * k] == reference[q * k..(q + 1) * k]).collect();
        let flips = queries.len() - same.len();
        println!("released end to end: {flips} of {} queries chose another anchor set", queries.len());
        assert!(flips * 100 <= queries.len(), "{flips} anchor-set flips of {} queries", queries.len());
        let pick = |v: &[f32]| same.iter().flat_map(|&q| v[3 * q..3 * q + 3].to_vec()).collect::<Vec<f32>>();
        report.check_abs("output.queries (same anchor sets)", &pick(&flatten(&out)), &pick(gold));
        return;
    }
    report.check_abs("output.queries", &flatten(&out), gold);
}

#[test]
fn small_model_matches_pytorch_stage_by_stage() {
    let golden = Golden::load("small.safetensors");
    let model = load_model(&golden, Some("small.model.safetensors"));
    let mut report = Report(Vec::new());
    check_network(&model.backward, &golden, "backward", &mut report);
    check_network(&model.forward, &golden, "forward", &mut report);
    end_to_end(&model, &golden, &mut report, ForwardInput::Ours);
    report.print("small");
}

#[test]
fn released_config_matches_pytorch_stage_by_stage() {
    let golden = Golden::load("released.safetensors");
    let model = load_model(&golden, None);
    assert_eq!(model.config, Config::released());
    let mut report = Report(Vec::new());
    check_network(&model.backward, &golden, "backward", &mut report);
    check_network(&model.forward, &golden, "forward", &mut report);
    end_to_end(&model, &golden, &mut report, ForwardInput::Reference);
    report.print("released");
}

#[test]
fn release_small_reproduces_the_releases_own_outputs() {
    let golden = Golden::load("release-small.io.safetensors");
    let model = load_model(&golden, Some("release-small.model.safetensors"));
    let mut report = Report(Vec::new());
    let backward = model.backward.encode(matrix(&golden, "input.cloud").view(), None);
    report.check_rel("backward.local", backward.encoding.local.as_slice().unwrap(), golden.f("backward.local"));
    report.check_rel("backward.global", backward.encoding.global.as_slice().unwrap(), golden.f("backward.global"));
    end_to_end(&model, &golden, &mut report, ForwardInput::Ours);
    report.print("release-small");
}
