"""tests/golden: complete, within budget, consistent with the reference, and reproducible by make_golden.py."""

import json

import pytest

torch = pytest.importorskip("torch")
np = pytest.importorskip("numpy")
from safetensors import safe_open  # noqa: E402
from safetensors.torch import load_file  # noqa: E402

import make_golden  # noqa: E402
from conftest import GOLDEN  # noqa: E402
from nsdp_ref import Config  # noqa: E402
from nsdp_ref.modelfile import load_model  # noqa: E402

CASES = ["small", "released"]
BUDGET_BYTES = 20 * 1024 * 1024


def golden(name):
    path = GOLDEN / f"{name}.safetensors"
    if not path.exists():
        pytest.skip(f"{path} not generated")
    with safe_open(str(path), "pt") as f:
        meta = f.metadata()
    return load_file(str(path)), meta


def expected_names(config: Config, n: int, q: int) -> dict[str, tuple]:
    enc, dec = config.encoder, config.decoder
    names = {"input.cloud": (n, 3), "input.handle_mask": (n,), "input.handle_target": (n, 3),
             "input.queries": (q, 3), "canonical.cloud": (n, 3), "canonical.queries": (q, 3),
             "output.queries": (q, 3)}
    for net, channels in (("backward", 3), ("forward", 7)):
        names[f"{net}.input"] = (n, channels)
        names[f"{net}.knn.transformer_begin"] = (n, enc.nneighbor_reduced)
        names[f"{net}.stage.transformer_begin"] = (n, enc.d_reduced)
        points = n
        for t in range(enc.nstages):
            m, w = enc.npoints_per_layer[t + 1], enc.stage_width(t)
            names[f"{net}.fps.{t}"] = (m,)
            names[f"{net}.knn.transition_downs.{t}"] = (m, min(enc.nneighbor, points))
            names[f"{net}.knn.transformer_downs.{t}"] = (m, min(enc.nneighbor, m))
            for stage in ("transition_downs", "elementwise_extras", "transformer_downs"):
                names[f"{net}.stage.{stage}.{t}"] = (m, w)
            names[f"{net}.stage.elementwise.{t}"] = (m, enc.d_transformer)
            points = m
        if enc.has_fc1:
            names[f"{net}.stage.fc1"] = (enc.npoints_per_layer[1], enc.d_transformer)
        for i in range(enc.nfinal_transformers):
            names[f"{net}.stage.final_transformers.{i}"] = (points, enc.d_transformer)
            names[f"{net}.stage.final_elementwise.{i}"] = (points, enc.d_transformer)
            if not enc.full_SA:
                names[f"{net}.knn.final_transformers.{i}"] = (points, min(2 * enc.nneighbor, points))
        names.update({f"{net}.anchors": (points, 3), f"{net}.local": (points, enc.d_transformer),
                      f"{net}.global": (enc.d_transformer,), f"{net}.decoder.queries": (q, 3),
                      f"{net}.decoder.knn": (q, dec.nneigh), f"{net}.decoder.output": (q, 3)})
    return names


def test_golden_folder_is_within_budget():
    total = sum(p.stat().st_size for p in GOLDEN.glob("*.safetensors"))
    assert 0 < total < BUDGET_BYTES, total


@pytest.mark.parametrize("case", CASES)
def test_golden_file_holds_every_tensor_with_its_shape(case):
    tensors, meta = golden(case)
    config = Config.from_json(meta["config"])
    n, q = tensors["input.cloud"].shape[0], tensors["input.queries"].shape[0]
    want = expected_names(config, n, q)
    missing = sorted(set(want) - set(tensors))
    assert not missing, missing
    for name, shape in want.items():
        assert tuple(tensors[name].shape) == shape, name
        expected_dtype = torch.int64 if ".knn" in name or ".fps." in name else torch.float32
        assert tensors[name].dtype == expected_dtype, name
    assert {"script", "torch", "config", "seed", "weights"} <= set(meta)


def test_released_golden_uses_released_config_and_portable_weights():
    tensors, meta = golden("released")
    assert Config.from_json(meta["config"]) == Config()
    assert meta["weights"] == "portable_init" and meta["seed"] == "1"
    assert tensors["input.cloud"].shape == (5000, 3)


@pytest.mark.parametrize("case", CASES)
def test_golden_inputs_are_realistic(case):
    tensors, _ = golden(case)
    cloud, mask, target = tensors["input.cloud"], tensors["input.handle_mask"], tensors["input.handle_target"]
    assert torch.allclose(cloud.mean(0), torch.zeros(3), atol=0.03)  # model space: centred
    assert abs(cloud.std(0).max().item() - 0.35) < 0.03  # largest std ~0.35, along y (head -y)
    assert cloud.std(0).argmax().item() == 1
    assert set(mask.unique().tolist()) == {0.0, 1.0} and 0.01 < mask.mean().item() < 0.5
    assert torch.equal(target, target * mask[:, None])
    assert tensors["forward.input"][:, 3:6].equal(target) and tensors["forward.input"][:, 6].equal(mask)


def test_small_golden_agrees_with_its_model_file():
    tensors, meta = golden("small")
    model, _ = load_model(GOLDEN / meta["model"])
    with torch.no_grad():
        out = model(tensors["input.cloud"][None], tensors["input.handle_target"][None],
                    tensors["input.handle_mask"][None], tensors["input.queries"][None])
    assert (out[0] - tensors["output.queries"]).abs().max() < 1e-5


def test_mesh_case_is_a_closed_model_space_mesh_with_region_handles():
    tensors, meta = golden("mesh-small")
    v, f = tensors["mesh.vertices"].double().numpy(), tensors["mesh.faces"].numpy()
    assert 600 <= len(v) <= 1500 and f.dtype == np.int64
    make_golden._check_closed(f)
    assert np.linalg.norm(v, axis=1).min() > 0.04
    renormalised = make_golden.normalise_to_model_space(v, f)
    assert np.abs(renormalised - v).max() < 1e-5  # already centred and scaled (SPEC section 4)
    handles = json.loads(meta["handles_json"])
    box = (v.min(0), v.max(0))
    mask, target = make_golden.apply_handles(v, box, handles["handles"])
    assert np.array_equal(mask, tensors["mesh.handle_mask"].numpy())
    assert np.abs(target - tensors["mesh.handle_target"].numpy()).max() < 1e-6
    model, _ = load_model(GOLDEN / meta["model"])
    verts = tensors["mesh.vertices"][None]
    with torch.no_grad():
        out = model(verts, tensors["mesh.handle_target"][None], tensors["mesh.handle_mask"][None], verts)
    assert (out[0] - tensors["mesh.output"]).abs().max() < 1e-5


# Float tensors of a regenerated file agree with the committed ones within FLOAT (BLAS builds and CPUs differ
# in the last bits); a kNN or FPS choice that differs must be a near-tie: the same squared distances, rank by
# rank, within TIE (points within FLOAT of each other, neighbours about 0.05 apart: 2 * 0.05 * FLOAT; the
# ties seen on an AMD EPYC are within 2e-7).
FLOAT = 1e-5
TIE = 1e-6
# After a tie that changes a neighbour set (or an FPS order), what follows is what the other, equally right
# neighbour gives: only the file's outputs are judged, against this bound (model units; the released case's
# one boundary flip moves them by 8e-4 on an AMD EPYC).
LOOSE = 1e-2
OUTPUTS = ("output.queries", "mesh.output")


def computation_order(config: Config) -> list[str]:
    """Every traced tensor name of a golden file in the order nsdp_ref/model.py computes and records them."""
    enc = config.encoder

    def net(prefix: str) -> list[str]:
        names = ["input", "knn.transformer_begin", "stage.transformer_begin"]
        for t in range(enc.nstages):
            names += [f"fps.{t}", f"knn.transition_downs.{t}", f"stage.transition_downs.{t}",
                      f"stage.elementwise_extras.{t}", f"knn.transformer_downs.{t}", f"stage.transformer_downs.{t}"]
            names += ["stage.fc1"] if t == 0 and enc.has_fc1 else []
            names += [f"stage.elementwise.{t}"]
        for i in range(enc.nfinal_transformers):
            names += [] if enc.full_SA else [f"knn.final_transformers.{i}"]
            names += [f"stage.final_transformers.{i}", f"stage.final_elementwise.{i}"]
        names += ["anchors", "local", "global", "decoder.queries", "decoder.knn", "decoder.output"]
        return [f"{prefix}.{n}" for n in names]

    return net("backward") + ["canonical.cloud", "canonical.queries"] + net("forward") + ["output.queries"]


def stage_points(tensors: dict, net: str, config: Config) -> list[np.ndarray]:
    """The points of each encoder stage of `net` (float64): the input's xyz, then each FPS subset."""
    points = [tensors[f"{net}.input"][:, :3].double().numpy()]
    for t in range(config.encoder.nstages):
        points.append(points[-1][tensors[f"{net}.fps.{t}"].numpy()])
    return points


def knn_operands(tensors: dict, name: str, config: Config) -> tuple[np.ndarray, np.ndarray]:
    """The queries and the points a traced kNN tensor `name` chose among."""
    net, op = name.split(".", 1)
    if op == "decoder.knn":
        return tensors[f"{net}.decoder.queries"].double().numpy(), tensors[f"{net}.anchors"].double().numpy()
    stages = stage_points(tensors, net, config)
    kind, _, t = op.removeprefix("knn.").partition(".")
    if kind == "transformer_begin":
        return stages[0], stages[0]
    if kind == "transition_downs":
        return stages[int(t) + 1], stages[int(t)]
    if kind == "transformer_downs":
        return stages[int(t) + 1], stages[int(t) + 1]
    return stages[-1], stages[-1]  # final_transformers


def chosen_distances(tensors: dict, name: str, config: Config) -> np.ndarray:
    """What a kNN or FPS tensor's choices are worth: per query the squared distance of each neighbour, rank by
    rank; for FPS, each step's squared distance from the chosen point to those chosen before it."""
    if ".fps." in name:
        net, _, t = name.split(".")
        xyz, chosen = stage_points(tensors, net, config)[int(t)], tensors[name].numpy()
        d = ((xyz[chosen][:, None] - xyz[chosen][None]) ** 2).sum(-1)
        return np.array([d[s, :s].min() if s else 0.0 for s in range(len(chosen))])
    queries, points = knn_operands(tensors, name, config)
    index = tensors[name].numpy()
    return ((queries[:, None, :] - points[index]) ** 2).sum(-1)


def differs_by_near_ties(regenerated: dict, committed: dict, name: str, config: Config) -> bool:
    """Whether `name`'s differing choices are near-ties; True when they also change what follows (a neighbour
    set of some query, or the FPS order), False when they only reorder each query's neighbours."""
    ours, theirs = (chosen_distances(t, name, config) for t in (regenerated, committed))
    gap = np.abs(ours - theirs).max()
    assert gap <= TIE, f"{name}: the choices differ by more than a near-tie ({gap:.3g} squared units)"
    a, b = regenerated[name].numpy(), committed[name].numpy()
    if a.ndim == 1:
        return True
    return any(set(x) != set(y) for x, y in zip(a.tolist(), b.tolist()))


def compare(regenerated: dict, committed: dict, name: str, config: Config | None):
    """Judges what is deterministic: every tensor up to the first near-tie that changes a neighbour set or an
    FPS order (within FLOAT, integers exactly or as near-ties), after it the outputs only (within LOOSE)."""
    assert regenerated.keys() == committed.keys(), name
    traced = computation_order(config) if config is not None else []
    order = [k for k in committed if k not in traced] + [k for k in traced if k in committed]
    assert sorted(order) == sorted(committed), f"{name}: tensors outside the computation order"
    tied = None
    for key in order:
        ours, theirs = regenerated[key], committed[key]
        if tied is not None:
            if key in OUTPUTS:
                err = (ours - theirs).abs().max().item()
                assert err <= LOOSE, f"{name}:{key} differs by {err} after the near-tie at {tied}"
            continue
        if theirs.is_floating_point():
            err = (ours - theirs).abs().max().item() if theirs.numel() else 0.0
            assert err <= FLOAT, f"{name}:{key} differs by {err}"
        elif not torch.equal(ours, theirs):
            assert key in traced, f"{name}:{key}"
            if differs_by_near_ties(regenerated, committed, key, config):
                tied = key


def test_make_golden_reproduces_the_committed_files(tmp_path):
    # Byte-identical on the machine that made them; elsewhere the floats differ in their last bits, and where
    # that flips a near-tie of a kNN or FPS choice, either choice is right (compare's rules).
    make_golden.main(["--out", str(tmp_path)])
    for name in ["small", "mesh-small", "small.model", "released"]:
        committed = GOLDEN / f"{name}.safetensors"
        if not committed.exists():
            pytest.skip(f"{committed} not generated")
        with safe_open(str(committed), "pt") as a, safe_open(str(tmp_path / f"{name}.safetensors"), "pt") as b:
            ours, theirs = b.metadata(), a.metadata()
            assert {k: v for k, v in theirs.items() if k != "torch"} == \
                   {k: v for k, v in ours.items() if k != "torch"}
        config = Config.from_json(theirs["config"]) if name in CASES else None
        compare(load_file(str(tmp_path / f"{name}.safetensors")), load_file(str(committed)), name, config)


def tie_with(tensors: dict, query: int, neighbour: int, other: int) -> None:
    """Moves the forward input's point `other` to the mirror image of `neighbour` about point `query`, so the
    two are at one distance from it (within f32 rounding)."""
    xyz = tensors["forward.input"]
    xyz[other, :3] = 2 * xyz[query, :3] - xyz[neighbour, :3]


def test_compare_accepts_near_ties_and_refuses_real_differences():
    tensors, meta = golden("small")
    config = Config.from_json(meta["config"])
    copy = lambda: {k: v.clone() for k, v in tensors.items()}  # noqa: E731
    compare(copy(), tensors, "small", config)
    name, row = "forward.knn.transformer_begin", 5
    knn = tensors[name][row].tolist()
    outsider = next(i for i in range(len(tensors["forward.input"])) if i not in knn)
    # Two neighbours of one rank order swapped where they tie: still judged strictly after.
    theirs = copy()
    tie_with(theirs, row, knn[1], knn[2])
    ours = {k: v.clone() for k, v in theirs.items()}
    ours[name][row, [1, 2]] = theirs[name][row, [2, 1]]
    compare(ours, theirs, "small", config)
    ours["forward.decoder.output"] += 2 * FLOAT
    with pytest.raises(AssertionError, match="forward.decoder.output differs"):
        compare(ours, theirs, "small", config)
    # The k-th neighbour replaced by one at the same distance: after it only the outputs, loosely.
    theirs = copy()
    tie_with(theirs, row, knn[-1], outsider)
    ours = {k: v.clone() for k, v in theirs.items()}
    ours[name][row, -1] = outsider
    ours["forward.decoder.output"] += 1.0
    ours["output.queries"] += LOOSE / 2
    compare(ours, theirs, "small", config)
    ours["output.queries"] += LOOSE
    with pytest.raises(AssertionError, match="after the near-tie at forward.knn.transformer_begin"):
        compare(ours, theirs, "small", config)
    # A neighbour that is not at a tied distance is a real difference, and so is a float beyond rounding.
    ours = copy()
    ours[name][row, -1] = outsider
    with pytest.raises(AssertionError, match="more than a near-tie"):
        compare(ours, tensors, "small", config)
    ours = copy()
    ours["canonical.cloud"][0, 0] += 1e-3
    with pytest.raises(AssertionError, match="canonical.cloud differs"):
        compare(ours, tensors, "small", config)
