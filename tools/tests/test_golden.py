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


def compare(regenerated: dict, committed: dict, name: str):
    assert regenerated.keys() == committed.keys(), name
    for key, value in committed.items():
        if value.is_floating_point():
            err = (regenerated[key] - value).abs().max().item() if value.numel() else 0.0
            assert err <= 1e-5, f"{name}:{key} differs by {err}"
        else:
            assert torch.equal(regenerated[key], value), f"{name}:{key}"


def test_make_golden_reproduces_the_committed_files(tmp_path):
    # Byte-identical on the machine that made them; other BLAS builds may differ in the last float bits.
    make_golden.main(["--out", str(tmp_path)])
    for name in ["small", "mesh-small", "small.model", "released"]:
        committed = GOLDEN / f"{name}.safetensors"
        if not committed.exists():
            pytest.skip(f"{committed} not generated")
        compare(load_file(str(tmp_path / f"{name}.safetensors")), load_file(str(committed)), name)
        with safe_open(str(committed), "pt") as a, safe_open(str(tmp_path / f"{name}.safetensors"), "pt") as b:
            assert {k: v for k, v in a.metadata().items() if k != "torch"} == \
                   {k: v for k, v in b.metadata().items() if k != "torch"}
