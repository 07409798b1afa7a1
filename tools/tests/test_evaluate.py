"""tools/evaluate.py and tools/tune_refine.py. The pure parts (cache names, commands, table, verdict, the pick
rule) need nothing; the end-to-end run (2 pairs per split, a random tiny model, or models/default.safetensors
where torch is missing) needs the real nsdp binary and the synthquad cache of the repository (skipped when
either is missing; `cargo build --release` and `python -m synthquad build --splits train s2 val` make them)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("igl")

TOOLS = Path(__file__).resolve().parents[1]
REPO = TOOLS.parent
NSDP = REPO / "target" / "release" / "nsdp"
DATA = REPO / "data" / "synthquad"
import evaluate  # noqa: E402
import tune_refine  # noqa: E402
from synthquad import split_identities  # noqa: E402
from synthquad.identity import GENERATOR_VERSION  # noqa: E402
from nsdp_mesh.obj import read_obj  # noqa: E402
from synthquad.space import model_scale  # noqa: E402

PAIRS = 2
SYNTHQUAD = ("val", "s1", "s2")
# val-real (tools/realanimals) joins the run where ../shared/animals is present
from realanimals.dataset import DEFAULT_ROOT as REAL_ROOT  # noqa: E402
RUN_SPLITS = ("val", "val-real", "s1", "s2") if REAL_ROOT.is_dir() else SYNTHQUAD
DOC = "# Model\n\nwritten by someone else\n\n## Metrics\n\nintro\n\n## Commands\n\nmore\n"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One evaluation of 2 pairs per split (val, val-real where present, S1, S2), both handle sets, every method."""
    if not NSDP.is_file():
        pytest.skip(f"{NSDP} not built (cargo build --release)")
    names = {n for split in SYNTHQUAD for n in split_identities(split)}
    cached = {p.stem for p in (DATA / f"seed0-v{GENERATOR_VERSION}").glob("*.npz")}
    if not names <= cached:
        pytest.skip(f"synthquad cache {DATA} incomplete (python -m synthquad build --splits train s2 val)")
    tmp = tmp_path_factory.mktemp("evaluate")
    model = tmp / "tiny.safetensors"
    try:
        import torch  # noqa: F401  (tools/export_weights.py --random needs it)
        subprocess.run([sys.executable, str(TOOLS / "export_weights.py"), "--random", "--seed", "3", "--config",
                        str(TOOLS / "train_config" / "tiny.yaml"), "-o", str(model)], check=True, capture_output=True)
    except ImportError:
        model = REPO / "models" / "default.safetensors"
        if not model.is_file():
            pytest.skip("no torch for a random tiny model, and no models/default.safetensors")
    doc = tmp / "MODEL.md"
    doc.write_text(DOC)
    out = tmp / "eval"
    code = evaluate.main(["--pairs", str(PAIRS), "--model", str(model), "--out", str(out), "--update-doc", str(doc),
                          "--splits", ",".join(RUN_SPLITS), "--note", "a closing note"])
    table = json.loads((out / "table.json").read_text())
    return {"code": code, "out": out, "rows": table["rows"], "doc": doc, "model": model,
            "cache": next(out.glob("pairs-*"))}


def test_evaluate_runs_without_failures(run):
    assert run["code"] == 0


def test_table_has_every_split_handle_set_and_method(run):
    keys = {(r["split"], r["handles"], r["method"]) for r in run["rows"]}
    assert keys == {(s, h, m) for s in RUN_SPLITS for h in evaluate.HANDLE_SETS for m in evaluate.METHODS}
    assert all(r["pairs"] == PAIRS and r["failed"] == 0 for r in run["rows"])
    text = (run["out"] / "table.md").read_text()
    n_rows = len(evaluate.METHODS) * len(evaluate.HANDLE_SETS)
    assert text.count("| S1 |") == n_rows and text.count("| S2 |") == n_rows and text.count("| VAL |") == n_rows
    assert "python tools/evaluate.py --pairs 2" in text and "--note" not in text and "a closing note" in text


def test_no_deformation_row_is_the_source_target_distance(run):
    """nsdp eval's l2 for output = source equals the mean squared vertex motion in the target's model space."""
    for row in (r for r in run["rows"] if r["method"] == "none"):
        assert row["l2"] >= 0.0 and 0.0 < row["fnc"] <= 1.0 and row["cd"] >= 0.0
        expected = []
        for folder in sorted((run["cache"] / row["split"]).iterdir()):
            src, faces = read_obj(folder / "source.obj")
            tgt, _ = read_obj(folder / "target.obj")
            scale = model_scale(tgt, faces)
            expected.append(scale ** 2 * ((src - tgt) ** 2).sum(axis=1).mean())
        assert row["l2"] == pytest.approx(np.mean(expected), rel=1e-3)


@pytest.mark.parametrize("stem", ["arap50", "nsdp-arap50", "nsdp-harmonic"])
def test_geometric_baselines_meet_their_hard_constraints(run, stem):
    for folder in sorted(run["cache"].glob("*/0*")):
        for hset in evaluate.HANDLE_SETS:
            verts, _ = read_obj(folder / f"{stem}_{hset}.obj")
            idx, targets = evaluate.read_handles(folder / f"handles_{hset}.json")
            assert len(idx) > 0
            assert np.abs(verts[idx] - targets).max() < 2e-6  # OBJ keeps 6 decimals


def test_release_handles_are_head_tail_feet_and_free_ones_differ(run):
    """SPEC 5 regions on the source (synthquad's OBJ is model space already): bounding box minus/plus 0.1."""
    for folder in sorted(run["cache"].glob("*/0*")):
        release, _ = evaluate.read_handles(folder / "handles_release.json")
        free, _ = evaluate.read_handles(folder / "handles_free.json")
        src, _ = read_obj(folder / "source.obj")
        lo, hi = src.min(0), src.max(0)
        margin = np.stack([lo[1] + 0.1 - src[:, 1], src[:, 1] - (hi[1] - 0.1), lo[2] + 0.1 - src[:, 2]], axis=1)
        inside = margin.max(axis=1)
        near = np.abs(inside) < 1e-5  # the OBJ's 6 decimals may move a vertex across a region boundary
        got = np.zeros(len(src), bool)
        got[release] = True
        assert np.array_equal(got[~near], (inside > 0)[~near])
        assert set(free) != set(release) and len(free) > 0


def test_model_rows_are_finite_and_cached(run):
    model_rows = [r for r in run["rows"] if r["method"] == "model"]
    assert all(np.isfinite([r["l2"], r["cd"], r["fnc"], r["handle_l2"]]).all() for r in model_rows)
    cached = sorted(run["cache"].glob("*/0*/result_model-*.json"))
    per_method = len(RUN_SPLITS) * PAIRS * len(evaluate.HANDLE_SETS)
    assert len(cached) == per_method * len(evaluate.NETWORK_METHODS)
    assert len([p for p in cached if "_refine-arap_" in p.name]) == per_method
    assert len([p for p in cached if "_refine-none_" in p.name]) == per_method


def test_refined_rows_put_the_handles_on_their_targets(run):
    rows = [r for r in run["rows"] if r["method"] == "refine"]
    assert len(rows) == len(RUN_SPLITS) * len(evaluate.HANDLE_SETS)
    assert all(r["handle_l2"] < 1e-10 for r in rows)  # OBJ keeps 6 decimals
    model = {(r["split"], r["handles"]): r for r in run["rows"] if r["method"] == "model"}
    assert all(r["l2"] != model[(r["split"], r["handles"])]["l2"] for r in rows)


def test_refine_of_the_model_output_equals_in_process_refinement(run, tmp_path):
    """refine runs `--prediction` on the model's output; `nsdp deform --refine arap` gives the same mesh."""
    folder = run["cache"] / "val" / "0000"
    stem = next(folder.glob("model-*_refine-arap_free.obj")).stem
    out = tmp_path / "in_process.obj"
    subprocess.run([str(NSDP), "deform", "--mesh", str(folder / "source.obj"), "--handles",
                    str(folder / "handles_free.json"), "--model", str(run["model"]), "--refine", "arap", "--seed",
                    "0", "--threads", "1", "-q", "-o", str(out)], check=True)
    ours, _ = read_obj(folder / f"{stem}.obj")
    theirs, _ = read_obj(out)
    assert np.abs(ours - theirs).max() < 2e-6  # OBJ keeps 6 decimals


def test_update_doc_inserts_into_metrics_and_replaces_only_its_section(run):
    text = run["doc"].read_text()
    assert text.count(evaluate.DOC_BEGIN) == 1 and text.count(evaluate.DOC_END) == 1
    assert text.index("intro") < text.index(evaluate.DOC_BEGIN) < text.index(evaluate.DOC_END) < text.index("## Commands")
    assert text.replace(text[text.index(evaluate.DOC_BEGIN):text.index(evaluate.DOC_END) + len(evaluate.DOC_END)],
                        "").split() == DOC.split()
    evaluate.update_doc(run["doc"], "new body")
    again = run["doc"].read_text()
    assert again.count(evaluate.DOC_BEGIN) == 1 and "new body" in again and "| S1 |" not in again
    assert again.startswith("# Model\n\nwritten by someone else\n\n## Metrics\n\nintro\n\n")
    assert again.endswith("## Commands\n\nmore\n")


@pytest.mark.parametrize("value, threshold, digits, text", [
    (0.2004, 0.2, 3, "0.2004"), (0.1996, 0.2, 3, "0.1996"), (0.2, 0.2, 3, "0.200"), (0.207, 0.2, 3, "0.207"),
    (0.998, 1.0, 2, "0.998"), (1.43, 1.0, 2, "1.43"),
    (0.20001, 0.2, 3, "0.2000")])  # 4 decimals at most, even if the text still reads as the bar
def test_ratio_text_adds_decimals_while_rounding_would_read_as_the_bar(value, threshold, digits, text):
    assert evaluate.ratio_text(value, threshold, digits) == text


def test_verdict_shows_a_near_miss_of_the_bar():
    rows = [{"split": "s1", "handles": "release", "method": m, "l2": l2, "cd": 1.0}
            for m, l2 in (("model", 1.903), ("arap", 1.372), ("none", 9.494))]
    line = evaluate.verdict(rows)
    assert "l2 = 0.2004 × no deformation (bar ≤ 0.2: missed)" in line
    assert "l2 = 1.39 × ARAP (ARAP not beaten)" in line


def test_help_and_bad_arguments():
    assert subprocess.run([sys.executable, str(TOOLS / "evaluate.py"), "--help"], capture_output=True).returncode == 0
    bad = subprocess.run([sys.executable, str(TOOLS / "evaluate.py"), "--methods", "magic"], capture_output=True,
                         text=True)
    assert bad.returncode == 2 and "--methods" in bad.stderr
    for option, value in (("--methods", "model,exact"), ("--splits", "s1,s3")):
        bad = subprocess.run([sys.executable, str(TOOLS / "evaluate.py"), option, value], capture_output=True,
                             text=True)
        assert bad.returncode == 2 and option in bad.stderr


# ----------------------------------------------------------------------------------------------------------
# pure parts: no binary, no synthquad cache

SETTINGS = {"nsdp": "/x/nsdp", "model": "/m/M.safetensors", "model_tag": "model-abcdef012345", "arap_iterations": 50,
            "refine_lambda": None, "refine_iterations": None, "recompute": False}


@pytest.mark.parametrize("method, extra, stem", [
    ("none", {}, "none"),
    ("arap-igl", {}, "arap50_free"),                       # libigl ARAP keeps its old cache name
    ("arap", {}, "nsdp-arap50_free"),
    ("arap", {"arap_iterations": 20}, "nsdp-arap20_free"),
    ("harmonic", {}, "nsdp-harmonic_free"),
    ("model", {}, "model-abcdef012345_refine-none_free"),
    ("refine", {}, "model-abcdef012345_refine-arap_free"),
    ("refine", {"refine_lambda": 1e-4, "refine_iterations": 10}, "model-abcdef012345_refine-arap-l0.0001-n10_free"),
    ("refine", {"refine_lambda": 0}, "model-abcdef012345_refine-arap-l0.0_free"),
    ("refine", {"refine_iterations": 5}, "model-abcdef012345_refine-arap-n5_free"),
    ("refine", {"energy": "spokes-and-rims"}, "model-abcdef012345_refine-arap-espokes-and-rims_free"),
    ("arap", {"energy": "spokes-and-rims"}, "nsdp-arap50-espokes-and-rims_free")])
def test_result_names_say_the_method_and_its_parameters(method, extra, stem):
    assert evaluate.output_stem(method, "free", {**SETTINGS, **extra}) == stem
    assert evaluate.result_name(method, "free", {**SETTINGS, **extra}) == f"result_{stem}.json"


def test_the_energy_goes_to_refine_and_nsdp_arap_only():
    cases = [{"folder": "/p/0", "split": "val", "index": 0}]
    jobs = evaluate.make_jobs(cases, ["refine", "arap", "arap-igl", "harmonic"],
                              {**SETTINGS, "energy": "spokes-and-rims"})
    for job in jobs:
        if job["method"] == "arap-igl":
            continue
        cmd = evaluate.deform_command(job, "S.obj", "H.json", "P.obj")
        has = "--energy" in cmd and cmd[cmd.index("--energy") + 1] == "spokes-and-rims"
        assert has == (job["method"] in ("refine", "arap")), (job["method"], cmd)
    default = evaluate.make_jobs(cases, ["refine", "arap"], SETTINGS)
    assert not any("--energy" in evaluate.deform_command(j, "S", "H", "P") for j in default
                   if j["method"] != "model")


def test_result_names_of_different_settings_differ():
    names = {evaluate.result_name("refine", "release", {**SETTINGS, "refine_lambda": lam, "refine_iterations": n})
             for lam in tune_refine.DEFAULT_LAMBDAS for n in tune_refine.DEFAULT_ITERATIONS}
    names |= {evaluate.result_name(m, "release", SETTINGS) for m in evaluate.METHODS}
    assert len(names) == len(tune_refine.DEFAULT_LAMBDAS) * len(tune_refine.DEFAULT_ITERATIONS) + len(evaluate.METHODS)


def test_jobs_and_their_nsdp_deform_commands():
    cases = [{"split": s, "index": i, "folder": f"/c/{s}/{i:04d}"} for s in ("s2", "val", "s1") for i in range(2)]
    settings = {**SETTINGS, "refine_lambda": 3e-4, "refine_iterations": 20}
    jobs = evaluate.make_jobs(cases, ["refine", "model", "arap", "arap-igl", "harmonic", "none"], settings)
    assert [(j["index"], j["split"]) for j in jobs[::11]] == [(0, "s1"), (0, "s2"), (0, "val"), (1, "s1"),
                                                              (1, "s2"), (1, "val")]
    assert len(jobs) == len(cases) * (1 + 5 * len(evaluate.HANDLE_SETS))
    cmd = {(j["method"], j["handles"]): evaluate.deform_command(j, "S.obj", "H.json", "P.obj")
           for j in jobs if j["index"] == 0 and j["split"] == "s1" and j["method"] not in ("none", "arap-igl")}
    head = ["/x/nsdp", "deform", "--mesh", "S.obj", "--handles", "H.json", "-o", "P.obj"]
    tail = ["--threads", "1", "-q"]
    assert cmd["model", "free"] == head + ["--model", "/m/M.safetensors", "--refine", "none", "--seed", "0"] + tail
    assert cmd["refine", "free"] == head + ["--model", "/m/M.safetensors", "--prediction",
                                            "/c/s1/0000/model-abcdef012345_refine-none_free.obj",
                                            "--lambda", "0.0003", "--iterations", "20"] + tail
    assert cmd["arap", "release"] == head + ["--method", "arap", "--iterations", "50"] + tail
    assert cmd["harmonic", "release"] == head + ["--method", "harmonic"] + tail
    default = evaluate.make_jobs(cases[:1], ["refine"], SETTINGS)[0]
    assert "--lambda" not in evaluate.deform_command(default, "S", "H", "P")
    assert "--iterations" not in evaluate.deform_command(default, "S", "H", "P")


def test_refine_jobs_refine_the_model_output_and_run_after_it():
    cases = [{"split": "val", "index": i, "folder": f"/c/val/{i:04d}"} for i in range(2)]
    jobs = evaluate.make_jobs(cases, ["refine", "arap"], {**SETTINGS, "recompute": True})
    assert [(j["index"], j["method"], j["handles"]) for j in jobs[:3]] == [(0, "model", "release"),
                                                                           (0, "refine", "release"),
                                                                           (0, "arap", "release")]
    assert len(jobs) == 2 * 3 * len(evaluate.HANDLE_SETS)
    refine = [j for j in jobs if j["method"] == "refine"]
    model = {(j["folder"], j["handles"]): j for j in jobs if j["method"] == "model"}
    for j in refine:
        m = model[j["folder"], j["handles"]]
        assert j["prediction"] == f"{m['stem']}.obj" and j["requires"] == m["result"] and j["recompute"]
        assert not m["recompute"]  # implied by refine, not asked for: --recompute does not rerun it
    asked = evaluate.make_jobs(cases, ["model", "refine"], {**SETTINGS, "recompute": True})
    assert all(j["recompute"] for j in asked)
    first, second, same = evaluate.job_phases(jobs + jobs[:2])
    assert sorted(first + second) == list(range(len(jobs))) and same[-2:] == [0, 1]
    assert {jobs[k]["method"] for k in second} == {"refine"} and "refine" not in {jobs[k]["method"] for k in first}


def test_refine_fails_without_its_model_output(tmp_path):
    job = evaluate.make_jobs([{"split": "val", "index": 0, "folder": str(tmp_path)}], ["refine"], SETTINGS)[1]
    assert job["method"] == "refine"
    assert "no model output" in evaluate.run_job(job)["error"]
    (tmp_path / job["requires"]).write_text(json.dumps({"error": "nsdp deform: exit 2: boom"}))
    assert "the model run failed" in evaluate.run_job(job)["error"]
    (tmp_path / job["requires"]).write_text(json.dumps({"l2": 1.0}))
    assert "no model output" in evaluate.run_job(job)["error"]  # the result without its mesh
    assert not (tmp_path / job["result"]).exists()


def test_s1_and_s2_keep_their_pair_streams_and_val_has_its_own():
    for i in (0, 7):
        assert evaluate.pair_rng(0, "s1", i, 0).random() == np.random.default_rng([0, 0, i, 0]).random()
        assert evaluate.pair_rng(0, "s2", i, 1).random() == np.random.default_rng([0, 1, i, 1]).random()
    draws = {s: [evaluate.pair_rng(0, s, i, 0).random() for i in range(50)] for s in evaluate.SPLITS}
    assert not set(draws["val"]) & (set(draws["s1"]) | set(draws["s2"]))


def fake_run(splits=("val", "s1")):
    """Jobs and results as run_jobs returns them, without running anything."""
    cases = [{"split": s, "index": i, "folder": f"/c/{s}/{i}", "handle_motion": {"release": 0.02, "free": 0.01}}
             for s in splits for i in range(3)]
    jobs = evaluate.make_jobs(cases, ["model", "refine", "arap", "none"], SETTINGS)
    value = {"model": 2e-3, "refine": 1e-3, "arap": 1.5e-3, "none": 1e-2}
    results = [{"l2": value[j["method"]], "cd": 10 * value[j["method"]], "fnc": 0.9, "handle_l2": 0.0}
               for j in jobs]
    results[1] = {"error": "nsdp deform: exit 1: boom"}
    return cases, jobs, results


def test_aggregate_rows_labels_and_table():
    cases, jobs, results = fake_run()
    rows, failures = evaluate.aggregate(cases, jobs, results, ["model", "refine", "arap", "none"], ["s1", "val"],
                                        SETTINGS)
    assert [(r["split"], r["handles"]) for r in rows[::4]] == [("val", "release"), ("val", "free"),
                                                               ("s1", "release"), ("s1", "free")]
    assert failures == ["nsdp deform: exit 1: boom"] and sum(r["failed"] for r in rows) == 1
    none = next(r for r in rows if r["method"] == "none")
    assert none["handle_l2"] == pytest.approx(0.02) and none["l2"] == pytest.approx(1e-2)
    table = evaluate.format_table(rows)
    assert table.count("| VAL |") == 8 and table.count("| S1 |") == 8
    assert "| ARAP (nsdp, 50 iterations) |" in table and "(1 failed)" in table
    assert "NSDP + ARAP refinement (model's λ, iterations)" in table
    label = evaluate.method_label("refine", {**SETTINGS, "refine_lambda": 1e-3, "refine_iterations": 10})
    assert label == "NSDP + ARAP refinement (λ = 0.001, 10 iterations)"
    text = evaluate.verdict(rows)
    assert text.count("\n") == 7 and text.index("- VAL,") < text.index("- S1,")
    assert "- S1, free handles, NSDP + ARAP refinement (model's λ, iterations): l2 = 0.100 × no deformation" in text


@pytest.mark.parametrize("fnc, text", [
    (0.915, "FNC = 91.50 % vs ARAP 92.00 % (-0.50 points: within 1 point)"),
    (0.91, "FNC = 91.00 % vs ARAP 92.00 % (-1.00 points: within 1 point)"),
    (0.9099, "FNC = 90.99 % vs ARAP 92.00 % (-1.01 points: more than 1 point under ARAP)"),
    (0.93, "FNC = 93.00 % vs ARAP 92.00 % (+1.00 points: within 1 point)")])
def test_verdict_compares_fnc_with_arap_within_one_point(fnc, text):
    rows = [{"split": "val", "handles": "free", "method": m, "l2": l2, "cd": cd, "fnc": f}
            for m, l2, cd, f in (("refine", 1.0, 2.0, fnc), ("arap", 1.25, 1.6, 0.92))]
    line = evaluate.verdict(rows)
    assert line.startswith("- VAL, free handles, NSDP + ARAP refinement: l2 = 0.80 × ARAP (beats ARAP); "
                           "CD = 1.25 × ARAP (ARAP not beaten); ")
    assert line.endswith(text + ".")


# ----------------------------------------------------------------------------------------------------------
# tools/tune_refine.py: the pick rule

# the reference ARAP's means per cell (split, handle set)
ARAP = {("val", "release"): {"l2": 2.0, "cd": 1.0, "fnc": 0.90}, ("val", "free"): {"l2": 4.0, "cd": 2.0, "fnc": 0.80},
        ("val-real", "release"): {"l2": 3.0, "cd": 1.5, "fnc": 0.95},
        ("val-real", "free"): {"l2": 20.0, "cd": 2.5, "fnc": 0.92}}
CELLS = list(ARAP)


def cand(lam, n, l2, cd, fnc, energy="spokes", worst=None):
    """A candidate at l2 / CD = `l2` / `cd` × the reference's in every cell and FNC `fnc` off it; `worst`
    (cell, fnc) puts one cell's FNC elsewhere."""
    means = {k: {"l2": l2 * ARAP[k]["l2"], "cd": cd * ARAP[k]["cd"], "fnc": ARAP[k]["fnc"] + fnc} for k in ARAP}
    if worst is not None:
        means[worst[0]]["fnc"] = ARAP[worst[0]]["fnc"] + worst[1]
    return {"energy": energy, "lambda": lam, "iterations": n, **tune_refine.candidate_score(means, ARAP)}


def test_score_is_the_mean_over_split_and_handle_set_of_the_l2_and_cd_ratios_to_the_reference():
    means = {k: dict(v) for k, v in ARAP.items()}
    means[("val", "release")].update(l2=1.0)                   # 0.5 + 1
    means[("val-real", "free")].update(cd=5.0, fnc=0.905)      # 1 + 2, FNC 1.5 points under
    got = tune_refine.candidate_score(means, ARAP)
    assert got["score"] == pytest.approx((1.5 + 2.0 + 2.0 + 3.0) / 4)
    assert not got["fnc_ok"] and got["fnc_margin"] == pytest.approx(-0.015)
    assert tune_refine.candidate_score(ARAP, ARAP) == {"score": 2.0, "fnc_ok": True, "fnc_margin": 0.0}


def test_every_split_weighs_the_same_whatever_its_pair_count():
    # a val-real gain counts as much as the same val gain: the cells are averaged, not the pairs
    a = cand(0.0, 10, 1.0, 1.0, 0.0)
    means_val = {k: dict(v) for k, v in ARAP.items()}
    means_real = {k: dict(v) for k, v in ARAP.items()}
    means_val[("val", "free")]["l2"] *= 0.5
    means_real[("val-real", "free")]["l2"] *= 0.5
    assert a["score"] == 2.0
    assert (tune_refine.candidate_score(means_val, ARAP)["score"]
            == tune_refine.candidate_score(means_real, ARAP)["score"] == pytest.approx(2.0 - 0.5 / 4))


def test_pick_takes_the_lowest_score_among_those_within_one_fnc_point_in_every_cell():
    cands = [cand(0.0, 10, 0.7, 0.7, 0.0, worst=(("val-real", "free"), -0.02)),  # best, one cell 2 points under
             cand(1e-4, 10, 0.8, 0.8, -0.01),                                   # exactly 1 point under: eligible
             cand(1e-4, 20, 0.8, 0.8, 0.0),                                     # same score, later in grid order
             cand(0.0, 10, 0.9, 0.8, 0.01, energy="spokes-and-rims")]
    chosen, met = tune_refine.pick(cands)
    assert met and chosen is cands[1]
    assert tune_refine.choice_json(chosen) == '{"energy": "spokes", "lambda": 0.0001, "iterations": 10}'
    chosen, met = tune_refine.pick([cands[0], cand(2e-3, 50, 0.9, 0.9, -0.03)])
    assert not met and chosen is not None and chosen["lambda"] == 0.0 and chosen["iterations"] == 10
    with pytest.raises(ValueError):
        tune_refine.pick([])


def test_scores_of_both_energies_divide_by_the_same_reference():
    # a spokes-and-rims candidate that is better than spokes ARAP by the same ratios scores the same as a spokes
    # one: the reference does not change with the candidate's energy
    a, b = cand(0.0, 20, 0.8, 0.9, 0.0), cand(0.0, 20, 0.8, 0.9, 0.0, energy="spokes-and-rims")
    assert a["score"] == b["score"] == pytest.approx(1.7)
    chosen, _ = tune_refine.pick([a, b])
    assert chosen is a                                         # the tie goes to the first energy listed


def test_grid_order_is_energy_then_lambda_then_iterations():
    got = tune_refine.grid(["spokes-and-rims", "spokes"], [5e-4, 0.0], [20, 10])
    assert got[:3] == [("spokes-and-rims", 0.0, 10), ("spokes-and-rims", 0.0, 20), ("spokes-and-rims", 5e-4, 10)]
    assert len(got) == 8 and got[4] == ("spokes", 0.0, 10)
    assert len(tune_refine.grid(evaluate.ENERGIES, tune_refine.DEFAULT_LAMBDAS, tune_refine.DEFAULT_ITERATIONS)) == 24


def test_paired_means_use_the_pairs_where_both_succeeded():
    mine = {0: {"l2": 1.0, "cd": 1.0, "fnc": 0.9}, 1: {"error": "x"}, 2: {"l2": 3.0, "cd": 1.0, "fnc": 0.9}}
    ref = {0: {"l2": 2.0, "cd": 1.0, "fnc": 0.9}, 1: {"l2": 5.0, "cd": 1.0, "fnc": 0.9}, 2: {"error": "y"}}
    a, b, failed = tune_refine.paired_means(mine, ref)
    assert (a["l2"], b["l2"], a["pairs"], failed) == (1.0, 2.0, 1, 1)


def test_summarise_pairs_each_cell_with_the_reference_of_the_same_split_and_handles():
    jobs = [{"split": s, "handles": h, "index": 0} for s, h in CELLS]
    ref = [dict(ARAP[k]) for k in CELLS]
    mine = [{**ARAP[k], "l2": ARAP[k]["l2"] / 2} for k in CELLS]
    row = tune_refine.summarise("x", CELLS, (jobs, mine), (jobs, ref), "spokes", 0.0, 10)
    assert row["score"] == pytest.approx(1.5) and row["fnc_ok"] and row["failed"] == 0
    broken = tune_refine.summarise("x", CELLS, (jobs, [{"error": "e"}] * 4), (jobs, ref))
    assert broken["score"] == float("inf") and not broken["fnc_ok"] and broken["failed"] == 4


def test_tune_table_marks_the_pick_and_the_baselines_show_their_means_over_the_cells():
    full = lambda: {k: {**ARAP[k], "pairs": 40 if k[0] == "val" else 60} for k in ARAP}
    rows = [{"name": "ARAP (nsdp, 50 iterations, spokes)", "energy": "spokes", "lambda": None, "iterations": None,
             "failed": 0, "means": full(), **tune_refine.candidate_score(ARAP, ARAP)}]
    cands = [{**cand(lam, 10, 0.8, 0.9, 0.0), "failed": 0, "means": full()} for lam in (0.0, 1e-4)]
    chosen, _ = tune_refine.pick(cands)
    lines = tune_refine.format_tune_table(rows + cands, CELLS, chosen).splitlines()
    assert len(lines) == 2 + 3
    assert lines[2].startswith("| ARAP (nsdp, 50 iterations, spokes) | – | – | 2000.000 | 100.000 | 90.00 |")
    assert lines[2].endswith("| 2.0000 | yes | 40/40/60/60 |")
    assert "← pick" in lines[3] and "← pick" not in lines[4] and lines[4].startswith("| spokes | 0.0001 | 10 |")
    overall = tune_refine.format_tune_table(rows, CELLS, rows[0], overall=True).splitlines()
    assert "mean l2" in overall[0]
    assert overall[2].endswith("| 92.00 | 7250.000 | 175.000 | 89.25 | 2.0000 ← pick | yes | 40/40/60/60 |")


def test_split_pairs_one_count_or_one_per_split():
    import argparse
    p = argparse.ArgumentParser()
    assert tune_refine.split_pairs(p, None, ["val", "val-real"]) == {"val": 40, "val-real": 60}
    assert tune_refine.split_pairs(p, "7", ["val", "val-real"]) == {"val": 7, "val-real": 7}
    assert tune_refine.split_pairs(p, "3,5", ["val", "val-real"]) == {"val": 3, "val-real": 5}
    for bad in ("3,5,6", "0", "x"):
        with pytest.raises(SystemExit):
            tune_refine.split_pairs(p, bad, ["val", "val-real"])


def test_tune_help_and_bad_arguments():
    script = str(TOOLS / "tune_refine.py")
    help_text = subprocess.run([sys.executable, script, "--help"], capture_output=True, text=True)
    assert help_text.returncode == 0 and "l2_c(k) / l2_R(k) + CD_c(k) / CD_R(k)" in help_text.stdout
    for option, value in (("--lambdas", "0,x"), ("--iterations", "5,-1"), ("--lambdas", "1e-3,1e-3"),
                          ("--energies", "spokes,rims"), ("--splits", "val,s1"), ("--pairs", "4,5,6")):
        bad = subprocess.run([sys.executable, script, option, value], capture_output=True, text=True)
        assert bad.returncode == 2 and option in bad.stderr, (option, bad.stderr)
