"""tools/evaluate.py on a tiny case: 2 pairs per split, a random tiny model, the real nsdp binary and the
synthquad cache of the repository (skipped when either is missing; `cargo build --release` and
`python -m synthquad build` make them)."""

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
sys.path.insert(0, str(TOOLS))
import evaluate  # noqa: E402
from synthquad.identity import GENERATOR_VERSION  # noqa: E402
from synthquad.obj import read_obj  # noqa: E402
from synthquad.space import model_scale  # noqa: E402

PAIRS = 2
DOC = "# Model\n\nwritten by someone else\n\n## Metrics\n\nintro\n\n## Commands\n\nmore\n"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One evaluation of 2 + 2 pairs, both handle sets, all three methods."""
    if not NSDP.is_file():
        pytest.skip(f"{NSDP} not built (cargo build --release)")
    if len(list((DATA / f"seed0-v{GENERATOR_VERSION}").glob("*.npz"))) < 60:
        pytest.skip(f"synthquad cache {DATA} incomplete (python -m synthquad build)")
    tmp = tmp_path_factory.mktemp("evaluate")
    model = tmp / "tiny.safetensors"
    subprocess.run([sys.executable, str(TOOLS / "export_weights.py"), "--random", "--seed", "3", "--config",
                    str(TOOLS / "train_config" / "tiny.yaml"), "-o", str(model)], check=True, capture_output=True)
    doc = tmp / "MODEL.md"
    doc.write_text(DOC)
    out = tmp / "eval"
    code = evaluate.main(["--pairs", str(PAIRS), "--model", str(model), "--out", str(out), "--update-doc", str(doc),
                          "--note", "a closing note"])
    table = json.loads((out / "table.json").read_text())
    return {"code": code, "out": out, "rows": table["rows"], "doc": doc, "model": model,
            "cache": next(out.glob("pairs-*"))}


def test_evaluate_runs_without_failures(run):
    assert run["code"] == 0


def test_table_has_every_split_handle_set_and_method(run):
    keys = {(r["split"], r["handles"], r["method"]) for r in run["rows"]}
    assert keys == {(s, h, m) for s in evaluate.SPLITS for h in evaluate.HANDLE_SETS for m in evaluate.METHODS}
    assert all(r["pairs"] == PAIRS and r["failed"] == 0 for r in run["rows"])
    text = (run["out"] / "table.md").read_text()
    n_rows = len(evaluate.METHODS) * len(evaluate.HANDLE_SETS)
    assert text.count("| S1 |") == n_rows and text.count("| S2 |") == n_rows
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


@pytest.mark.parametrize("method", ["arap", "harmonic"])
def test_geometric_baselines_meet_their_hard_constraints(run, method):
    for folder in sorted(run["cache"].glob("s*/*")):
        for hset in evaluate.HANDLE_SETS:
            verts, _ = read_obj(folder / f"{method}_{hset}.obj")
            idx, targets = evaluate.read_handles(folder / f"handles_{hset}.json")
            assert len(idx) > 0
            assert np.abs(verts[idx] - targets).max() < 2e-6  # OBJ keeps 6 decimals


def test_release_handles_are_head_tail_feet_and_free_ones_differ(run):
    """SPEC 5 regions on the source (synthquad's OBJ is model space already): bounding box minus/plus 0.1."""
    for folder in sorted(run["cache"].glob("s*/*")):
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
    cached = sorted(run["cache"].glob("s*/*/result_model-*.json"))
    per_method = 2 * PAIRS * len(evaluate.HANDLE_SETS)
    assert len(cached) == per_method * len(evaluate.NETWORK_METHODS)
    assert len([p for p in cached if "_exact_" in p.name]) == per_method


def test_exact_handles_rows_put_the_handles_on_their_targets(run):
    rows = [r for r in run["rows"] if r["method"] == "exact"]
    assert len(rows) == len(evaluate.SPLITS) * len(evaluate.HANDLE_SETS)
    assert all(r["handle_l2"] < 1e-10 for r in rows)  # OBJ keeps 6 decimals
    model = {(r["split"], r["handles"]): r for r in run["rows"] if r["method"] == "model"}
    assert all(r["l2"] != model[(r["split"], r["handles"])]["l2"] for r in rows)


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
