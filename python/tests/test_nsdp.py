"""Tests of the Python package (SPEC 11): the same numbers as `nsdp deform`, the CLI's errors, threads, copies.

Run after `pip install ./python`: `python3 -m pytest -q python/tests`. The comparisons with the command line use
the repository's `target/release/nsdp` (or `$NSDP_BIN`) and skip, saying so, where it has not been built.
"""

import json
import os
import re
import subprocess
import threading
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

import nsdp

REPO = Path(__file__).resolve().parents[2]
FOX = REPO / "examples" / "fox_pose.obj"
LIFT = REPO / "examples" / "lift_front_left_foot.json"
BIN = Path(os.environ.get("NSDP_BIN", REPO / "target" / "release" / "nsdp"))

needs_cli = pytest.mark.skipif(not BIN.exists(), reason=f"no nsdp binary at {BIN} (cargo build --release)")

# The CLI's flags for each keyword set the tests use.
CASES = {
    "default": ({}, []),
    "refine none": ({"refine": "none"}, ["--refine", "none"]),
    "lambda and iterations": ({"lambda_": 0.5, "iterations": 5}, ["--lambda", "0.5", "--iterations", "5"]),
    "arap baseline": ({"method": "arap", "iterations": 10}, ["--method", "arap", "--iterations", "10"]),
    "harmonic baseline": ({"method": "harmonic"}, ["--method", "harmonic"]),
}


def cli(*args):
    return subprocess.run([str(BIN), *map(str, args)], capture_output=True, text=True)


def obj_vertices(path):
    """The `v` lines of an OBJ as float32, the precision they are written at (a pinned vertex keeps its text)."""
    rows = [line.split()[1:4] for line in Path(path).read_text().splitlines() if line.startswith("v ")]
    return np.array(rows, dtype=np.float32)


@pytest.fixture(scope="module")
def fox():
    return nsdp.read_mesh(FOX)


@pytest.fixture(scope="module")
def canonical(fox):
    return nsdp.Deformer().canonicalize(fox)


@needs_cli
@pytest.mark.parametrize("case", CASES)
def test_deform_writes_the_numbers_of_the_cli(tmp_path, fox, canonical, case):
    keywords, flags = CASES[case]
    done = cli("deform", "--mesh", FOX, "--handles", LIFT, "-o", tmp_path / "cli.obj", "-q", *flags)
    assert done.returncode == 0, done.stderr
    result = canonical.deform(LIFT, **keywords)
    nsdp.write_mesh(tmp_path / "py.obj", result)
    written = obj_vertices(tmp_path / "cli.obj")
    assert np.array_equal(obj_vertices(tmp_path / "py.obj"), written)
    assert np.array_equal(result.vertices.astype(np.float32), written)
    # The one-call form and the file form give the same numbers; the file form the same bytes.
    once = nsdp.deform(fox.vertices, fox.faces, json.loads(LIFT.read_text()), **keywords)
    assert np.array_equal(once.vertices, result.vertices)
    nsdp.deform_file(FOX, LIFT, tmp_path / "file.obj", **keywords)
    assert (tmp_path / "file.obj").read_bytes() == (tmp_path / "cli.obj").read_bytes()


def test_results_are_arrays_in_the_source_order(fox, canonical):
    result = canonical.deform(LIFT)
    assert result.vertices.shape == fox.vertices.shape and result.vertices.dtype == np.float64
    assert np.array_equal(result.faces, fox.faces) and result.faces.dtype == np.int64
    assert result.handle_count > 0 and result.miss_after[1] < 1e-4 < result.miss_before[1]
    # The front-left foot goes up and forward; the pinned head stays.
    moved = np.linalg.norm(result.vertices - fox.vertices, axis=1)
    assert moved.max() > 0.01 and moved.min() < 1e-5


@needs_cli
@pytest.mark.parametrize(
    "handles",
    [
        {"handles": [{"vertices": [99999], "offset": [0, 0, 0.1]}]},
        {"handles": [{"region": "paw", "offset": [0, 0, 0.1]}]},
        {"handles": [{"vertices": [1], "offset": [0, 0, 0.1], "speed": 2}]},
    ],
)
def test_bad_handles_raise_value_error_with_the_cli_message(tmp_path, canonical, handles):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(handles))
    done = cli("deform", "--mesh", FOX, "--handles", path, "-o", tmp_path / "out.obj")
    assert done.returncode == 2 and not (tmp_path / "out.obj").exists()
    message = done.stderr.strip().removeprefix("nsdp: ")
    with pytest.raises(ValueError) as raised:
        canonical.deform(path)
    assert str(raised.value) == message
    with pytest.raises(ValueError) as raised:
        nsdp.deform_file(FOX, path, tmp_path / "out.obj")
    assert str(raised.value) == message and not (tmp_path / "out.obj").exists()


@needs_cli
def test_option_errors_are_the_cli_messages(tmp_path, canonical):
    done = cli("deform", "--mesh", FOX, "--handles", LIFT, "-o", tmp_path / "o.obj", "--lambda=-1")
    assert done.returncode == 2
    with pytest.raises(ValueError) as raised:
        canonical.deform(LIFT, lambda_=-1.0)
    assert str(raised.value) == done.stderr.strip().removeprefix("nsdp: ")
    done = cli("deform", "--mesh", FOX, "--handles", LIFT, "-o", tmp_path / "nowhere" / "o.obj")
    with pytest.raises(ValueError) as raised:
        nsdp.deform_file(FOX, LIFT, tmp_path / "nowhere" / "o.obj")
    assert str(raised.value) == done.stderr.strip().removeprefix("nsdp: ")


@needs_cli
@pytest.mark.parametrize(
    "flags, keywords",
    [
        (["--method", "arap", "--refine", "arap"], {"method": "arap", "refine": "arap"}),
        (["--method", "arap", "--lambda", "0.1"], {"method": "arap", "lambda_": 0.1}),
        (["--method", "harmonic", "--iterations", "3"], {"method": "harmonic", "iterations": 3}),
        (["--method", "harmonic", "--energy", "spokes"], {"method": "harmonic", "energy": "spokes"}),
        (["--refine", "none", "--iterations", "3"], {"refine": "none", "iterations": 3}),
        (["--method", "arap", "--iterations", "20000"], {"method": "arap", "iterations": 20000}),
    ],
)
def test_method_options_follow_the_cli_rule_in_keyword_names(tmp_path, canonical, flags, keywords):
    done = cli("deform", "--mesh", FOX, "--handles", LIFT, "-o", tmp_path / "o.obj", *flags)
    assert done.returncode == 2 and not (tmp_path / "o.obj").exists()
    message = done.stderr.strip().removeprefix("nsdp: ")
    # --method nsdp -> method="nsdp", two settings joined by ", ", --lambda -> lambda_, --iterations -> iterations
    message = re.sub(r"--(method|refine) (nsdp|arap|harmonic|none)\b", r'\1="\2"', message).replace('" refine=', '", refine=')
    message = re.sub(r"--(\w+)", lambda m: "lambda_" if m[1] == "lambda" else m[1], message)
    with pytest.raises(ValueError) as raised:
        canonical.deform(LIFT, **keywords)
    assert str(raised.value) == message


def test_bad_arrays_and_options_raise_value_error(fox):
    d = nsdp.Deformer()
    with pytest.raises(ValueError, match=r"vertices: expected an \(N, 3\) array"):
        d.canonicalize(fox.vertices[:, :2], fox.faces)
    with pytest.raises(ValueError, match="face 0 has vertex index 5832, out of range"):
        d.canonicalize(fox.vertices, np.full((1, 3), 5832))
    nan = fox.vertices.copy()
    nan[7, 1] = np.nan
    with pytest.raises(ValueError, match="^mesh vertex 7 has a non-finite coordinate$"):
        d.canonicalize(nan, fox.faces)
    with pytest.raises(ValueError, match="method"):
        nsdp.deform(fox, None, LIFT, method="laplace")
    with pytest.raises(ValueError, match="refine goes with method=\"nsdp\" only"):
        nsdp.deform(fox, None, LIFT, method="arap", refine="arap")
    with pytest.raises(ValueError, match="threads=0"):
        nsdp.Deformer(threads=0)


def test_anything_with_vertices_and_faces_is_a_mesh(fox, canonical):
    class Trimeshlike:
        vertices = fox.vertices.astype(np.float32)
        faces = fox.faces.astype(np.int32)

    result = nsdp.Deformer().canonicalize(Trimeshlike()).deform(LIFT)
    assert np.array_equal(result.vertices, canonical.deform(LIFT).vertices)


def test_several_threads_at_once_give_the_same_results(fox, canonical):
    handles = json.loads(LIFT.read_text())
    expected = canonical.deform(handles).vertices
    deformer = nsdp.Deformer(threads=2)
    results, errors = [None] * 6, []

    def work(i):
        try:
            own = deformer.canonicalize(fox) if i % 2 else canonical  # shared and fresh canonicalisations
            results[i] = own.deform(handles).vertices
        except Exception as e:  # pragma: no cover - reported below
            errors.append(e)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(len(results))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    for r in results:
        assert np.array_equal(r, expected)


def test_the_gil_is_released_while_it_computes(canonical):
    ticks, stop = [0], threading.Event()

    def ticker():
        while not stop.is_set():
            ticks[0] += 1
            time.sleep(0.001)

    t = threading.Thread(target=ticker)
    t.start()
    start = time.perf_counter()
    canonical.deform(LIFT)
    elapsed = time.perf_counter() - start
    stop.set()
    t.join()
    # A held GIL would stop the ticker for the whole deformation (≥ 0.05 s here); released, it ticks about
    # once a millisecond.
    assert elapsed > 0.05 and ticks[0] > 10, (elapsed, ticks[0])


def traced_peak(f):
    """Peak bytes of Python/numpy allocations during f() (the library's own Rust buffers are not traced)."""
    tracemalloc.start()
    try:
        f()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_float_arrays_are_read_in_place_without_a_copy(tmp_path, fox):
    # Vertices go straight from the caller's array into the library's mesh (one pass, f32), whatever their
    # dtype (float32/float64) and strides: no numpy copy on the way. write_mesh reads them as canonicalize does.
    vertices, size = fox.vertices, fox.vertices.nbytes  # 5,832 x 3 float64: 140 KB
    out = tmp_path / "out.obj"
    for v in (vertices, vertices.astype(np.float32), np.asfortranarray(vertices), np.repeat(vertices, 2, axis=1)[:, ::2]):
        assert traced_peak(lambda: nsdp.write_mesh(out, v, fox.faces)) < size / 10
        assert np.array_equal(nsdp.read_mesh(out).vertices, nsdp.read_mesh(FOX).vertices)
    # An int array (or a list) is converted by numpy first, and the measurement sees that copy.
    ints = vertices.astype(np.int64)
    assert traced_peak(lambda: nsdp.write_mesh(out, ints, fox.faces)) >= size
    # The results' arrays live in the library's buffers (numpy holds them, no copy into Python's heap).
    canonical = nsdp.Deformer().canonicalize(fox)
    assert traced_peak(lambda: canonical.deform(LIFT)) < size / 10
