"""export_weights.py: both checkpoint layouts convert, load strict, reproduce the release; bad input is refused."""

import json
import subprocess
import sys

import pytest

torch = pytest.importorskip("torch")
from safetensors import safe_open  # noqa: E402
from safetensors.torch import load_file  # noqa: E402

import export_weights  # noqa: E402
from conftest import TOOLS  # noqa: E402
from nsdp_ref import NSDP, RELEASED, Config  # noqa: E402
from nsdp_ref.modelfile import load_model, read_model_file  # noqa: E402
from nsdp_ref.portable_init import portable_state_dict  # noqa: E402
from nsdp_ref.modelfile import expected_shapes  # noqa: E402
from test_release_small import assert_matches_release, release_io, run_reference  # noqa: E402
from test_release_yaml import release_yaml  # noqa: E402


def convert(capsys, *argv):
    code = export_weights.main([str(a) for a in argv])
    return code, capsys.readouterr().err


def test_end_to_end_checkpoint_converts_and_reproduces_release(release_small_dir, tmp_path, capsys):
    out = tmp_path / "m.safetensors"
    code, err = convert(capsys, release_small_dir / "arbitrary.pt", "--config", release_small_dir / "config.json",
                        "-o", out)
    assert code == 0, err
    model, meta = load_model(out)
    assert meta["nsdp.format"] == "1" and meta["nsdp.output"] == "position"
    config, io = release_io(release_small_dir)
    assert Config.from_json(meta["nsdp.config"]) == config
    assert_matches_release(run_reference(model, io), io)


def test_single_network_pair_converts_to_the_same_tensors(release_small_dir, tmp_path, capsys):
    pair, whole = tmp_path / "pair.safetensors", tmp_path / "whole.safetensors"
    cfg = release_small_dir / "config.json"
    assert convert(capsys, "--forward", release_small_dir / "forward.pt", "--backward",
                   release_small_dir / "backward.pt", "--config", cfg, "-o", pair)[0] == 0
    assert convert(capsys, release_small_dir / "arbitrary.pt", "--config", cfg, "-o", whole)[0] == 0
    a, b = load_file(str(pair)), load_file(str(whole))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert not any(k.endswith("num_batches_tracked") for k in a)
    model, _ = load_model(pair)
    config, io = release_io(release_small_dir)
    assert_matches_release(run_reference(model, io), io)


def released_release_format(tmp_path):
    """A release-format checkpoint of the released config in all layouts, from the reference's own state_dict."""
    model = NSDP(RELEASED)
    model.load_state_dict(export_weights.random_state(RELEASED, 21, portable=False))
    model.eval()
    state = model.state_dict()  # includes num_batches_tracked, as the release saves it
    paths = {"raw": tmp_path / "arbitrary.pt", "wrapped": tmp_path / "wrapped.pt",
             "forward": tmp_path / "forward.pt", "backward": tmp_path / "backward.pt"}
    torch.save(state, paths["raw"])
    torch.save({"model_state_dict": state, "epoch": 3}, paths["wrapped"])
    torch.save({"model_state_dict": model.model_deform.state_dict()}, paths["forward"])
    torch.save(model.model_canonicalize.state_dict(), paths["backward"])
    return model, paths


def test_released_config_converts_from_both_layouts_with_identical_outputs(tmp_path, capsys):
    model, paths = released_release_format(tmp_path)
    g = torch.Generator().manual_seed(0)
    cloud = torch.randn(1, 1200, 3, generator=g) * 0.3
    mask = (cloud[..., 1] < -0.4).float()
    target = (cloud + torch.tensor([0.0, -0.05, 0.08])) * mask[..., None]
    queries = torch.randn(1, 64, 3, generator=g) * 0.3
    with torch.no_grad():
        before = model(cloud, target, mask, queries)
    for layout, args in {"raw": [paths["raw"]], "wrapped": [paths["wrapped"]],
                         "pair": ["--forward", paths["forward"], "--backward", paths["backward"]]}.items():
        out = tmp_path / f"{layout}.safetensors"
        code, err = convert(capsys, *args, "-o", out)  # config inferred from the shapes
        assert code == 0, err
        converted, meta = load_model(out)
        assert Config.from_json(meta["nsdp.config"]) == RELEASED
        with torch.no_grad():
            after = converted(cloud, target, mask, queries)
        assert torch.equal(before, after), layout


def test_truncated_checkpoint_is_refused(release_small_dir, tmp_path, capsys):
    bad = tmp_path / "truncated.pt"
    bad.write_bytes((release_small_dir / "arbitrary.pt").read_bytes()[:100_000])
    code, err = convert(capsys, bad, "--config", release_small_dir / "config.json", "-o", tmp_path / "m.st")
    assert code == 2 and "truncated.pt" in err
    assert not (tmp_path / "m.st").exists()


def test_checkpoint_with_pickled_code_is_refused(tmp_path, capsys):
    bad = tmp_path / "code.pt"
    torch.save({"model_state_dict": {"w": torch.zeros(1)}, "opt": subprocess.Popen}, bad)
    code, err = convert(capsys, bad, "-o", tmp_path / "m.st")
    assert code == 2 and "weights-only" in err


def test_wrong_shape_is_refused_naming_the_tensor(release_small_dir, tmp_path, capsys):
    state = torch.load(release_small_dir / "arbitrary.pt", weights_only=True)
    name = "model_deform.encoder.transition_downs.1.sa.w_ks2.weight"
    state[name] = torch.zeros(64, 63)
    bad = tmp_path / "bad.pt"
    torch.save(state, bad)
    code, err = convert(capsys, bad, "--config", release_small_dir / "config.json", "-o", tmp_path / "m.st")
    assert code == 2 and name in err and "[64, 64]" in err and "[64, 63]" in err


def test_missing_and_extra_tensors_are_refused(release_small_dir, tmp_path, capsys):
    state = torch.load(release_small_dir / "arbitrary.pt", weights_only=True)
    name = "model_canonicalize.decoder.fc_c.4.bias"
    missing = {k: v for k, v in state.items() if k != name}
    torch.save(missing, tmp_path / "missing.pt")
    code, err = convert(capsys, tmp_path / "missing.pt", "--config", release_small_dir / "config.json",
                        "-o", tmp_path / "m.st")
    assert code == 2 and name in err and "missing" in err
    torch.save({**state, "model_deform.decoder.fc_c.9.bias": torch.zeros(32)}, tmp_path / "extra.pt")
    code, err = convert(capsys, tmp_path / "extra.pt", "--config", release_small_dir / "config.json",
                        "-o", tmp_path / "m.st")
    assert code == 2 and "model_deform.decoder.fc_c.9.bias" in err


def test_config_contradicting_the_shapes_is_refused(release_small_dir, tmp_path, capsys):
    cfg = tmp_path / "released.json"
    cfg.write_text(RELEASED.to_json())
    code, err = convert(capsys, release_small_dir / "arbitrary.pt", "--config", cfg, "-o", tmp_path / "m.st")
    assert code == 2 and "model_canonicalize." in err and "expected shape" in err


def test_swapped_single_network_checkpoints_are_refused(release_small_dir, tmp_path, capsys):
    code, err = convert(capsys, "--forward", release_small_dir / "backward.pt", "--backward",
                        release_small_dir / "forward.pt", "-o", tmp_path / "m.st")
    assert code == 2 and "enc_sdf" in err


def test_single_network_checkpoint_given_as_end_to_end_is_refused(release_small_dir, tmp_path, capsys):
    code, err = convert(capsys, release_small_dir / "backward.pt", "-o", tmp_path / "m.st")
    assert code == 2 and "--forward/--backward" in err


def test_release_yaml_config_is_read(tmp_path):
    yaml_file = tmp_path / "config.yaml"
    cfg = RELEASED.to_dict()
    yaml_file.write_text(json.dumps({"method": "nsdp", "model": {
        "encoder_kwargs": {**cfg["encoder"], "extra_flag": 1}, "decoder_kwargs": cfg["decoder"]}}))
    assert export_weights.read_config(yaml_file) == RELEASED
    yaml_file.write_text("model:\n  encoder_kwargs: {nneighbor: 16}\n  decoder_kwargs: {}\n")
    with pytest.raises(ValueError, match="missing keys"):
        export_weights.read_config(yaml_file)


@pytest.mark.parametrize("omit", [("n_blocks",), (), ("n_blocks", "nneigh")], ids=["as-shipped", "every-key",
                                                                              "more-defaults"])
def test_release_yaml_as_shipped_converts_both_layouts(release_small_dir, tmp_path, capsys, omit):
    """release-small's configuration written the way the release writes its YAML (the shipped files omit
    n_blocks; release-small's 5 blocks and 7 neighbours are the release's defaults): both checkpoint layouts
    convert and reproduce the release, with the same tensors as a conversion from config.json."""
    config, io = release_io(release_small_dir)
    cfg = config.to_dict()
    decoder = {k: v for k, v in cfg["decoder"].items() if k not in omit}
    yaml_file = tmp_path / "arbitrary.yaml"
    yaml_file.write_text(release_yaml(cfg["encoder"], decoder))
    reference = tmp_path / "reference.safetensors"
    assert convert(capsys, release_small_dir / "arbitrary.pt", "--config", release_small_dir / "config.json",
                   "-o", reference)[0] == 0
    layouts = {"end-to-end": [release_small_dir / "arbitrary.pt"],
               "pair": ["--forward", release_small_dir / "forward.pt", "--backward", release_small_dir / "backward.pt"]}
    for layout, args in layouts.items():
        out = tmp_path / f"{layout}.safetensors"
        code, err = convert(capsys, *args, "--config", yaml_file, "-o", out)
        assert code == 0, err
        assert all(k in err for k in omit), err  # each default taken is noted
        model, meta = load_model(out)
        assert Config.from_json(meta["nsdp.config"]) == config
        a, b = load_file(str(out)), load_file(str(reference))
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), layout
        assert_matches_release(run_reference(model, io), io)


def test_release_yaml_default_that_contradicts_the_checkpoint_is_refused(release_small_dir, tmp_path, capsys):
    """Without hidden_dim the release builds 64-wide Res-FC blocks; release-small's are 32: refused by shape."""
    config, _ = release_io(release_small_dir)
    cfg = config.to_dict()
    yaml_file = tmp_path / "arbitrary.yaml"
    yaml_file.write_text(release_yaml(cfg["encoder"], {k: v for k, v in cfg["decoder"].items() if k != "hidden_dim"}))
    code, err = convert(capsys, release_small_dir / "arbitrary.pt", "--config", yaml_file, "-o", tmp_path / "m.st")
    assert code == 2 and "hidden_dim = 64" in err and "expected shape" in err


def test_random_model_has_nontrivial_batchnorm(release_small_dir, tmp_path, capsys):
    out = tmp_path / "r.safetensors"
    code, err = convert(capsys, "--random", "--config", release_small_dir / "config.json", "--seed", "4", "-o", out)
    assert code == 0, err
    state, config, meta = read_model_file(out)
    assert meta["nsdp.trained_on"] == "random" and meta["nsdp.seed"] == "4"
    var = state["model_deform.encoder.elementwise.0.bn2.running_var"]
    mean = state["model_deform.encoder.elementwise.0.bn2.running_mean"]
    weight = state["model_deform.encoder.elementwise.0.bn2.weight"]
    bias = state["model_deform.encoder.elementwise.0.bn2.bias"]
    assert (var - 1).abs().min() > 0 and mean.abs().min() > 0 and (weight - 1).abs().min() > 0
    assert bias.abs().min() > 0 and var.std() > 0.1


def test_portable_random_model_equals_portable_init(release_small_dir, tmp_path, capsys):
    out = tmp_path / "p.safetensors"
    code, err = convert(capsys, "--random", "--portable", "--config", release_small_dir / "config.json",
                        "--seed", "1", "-o", out)
    assert code == 0, err
    state, config, meta = read_model_file(out)
    want = portable_state_dict(expected_shapes(config), 1)
    assert meta["nsdp.weights"] == "portable_init"
    assert all(torch.equal(state[k], want[k]) for k in want)


def test_model_file_reader_refuses_files_without_nsdp_metadata(tmp_path):
    from safetensors.torch import save_file
    path = tmp_path / "plain.safetensors"
    save_file({"x": torch.zeros(2)}, str(path))
    with pytest.raises(ValueError, match="nsdp.format"):
        read_model_file(path)


def test_written_metadata_is_complete(release_small_dir, tmp_path, capsys):
    out = tmp_path / "m.safetensors"
    convert(capsys, release_small_dir / "arbitrary.pt", "--config", release_small_dir / "config.json", "-o", out)
    with safe_open(str(out), "pt") as f:
        meta = f.metadata()
    assert {"nsdp.format", "nsdp.config", "nsdp.output", "nsdp.space", "nsdp.trained_on"} <= set(meta)
    assert meta["nsdp.space"] == "centroid+pca0.35,z-up,head-y"


@pytest.mark.parametrize("script", ["export_weights.py", "make_golden.py"])
def test_scripts_have_help(script):
    out = subprocess.run([sys.executable, str(TOOLS / script), "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "usage" in out.stdout
