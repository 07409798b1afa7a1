"""The release's YAML files as shipped read into nsdp's configuration (no torch needed)."""

import pytest

yaml = pytest.importorskip("yaml")

from nsdp_ref.config import (  # noqa: E402
    RELEASE_DEFAULTS, RELEASED, Config, config_from_document, from_release_model,
)

RELEASED_ENCODER = RELEASED.to_dict()["encoder"]
# The shipped configs' decoder_kwargs: everything but n_blocks.
SHIPPED_DECODER = {k: v for k, v in RELEASED.to_dict()["decoder"].items() if k != "n_blocks"}


def release_yaml(encoder: dict, decoder: dict, model_type: str = "arbitrary") -> str:
    """A config file laid out as the release writes its own (config/deform4d/*.yaml): four-space indents, the
    model section between experiment/data and training sections that nsdp does not read."""
    def block(kwargs):
        def value(v):
            return f"[{', '.join(str(x) for x in v)}]" if isinstance(v, list) else yaml.safe_dump(v).split("\n")[0]
        return "".join(f"        {k}: {value(v)}\n" for k, v in kwargs.items())
    return (
        "experiment: \n    out_dir:  /somewhere/nsdp_outdir\n    name: deform4d_arbitrary\n\n"
        "data:\n    type: 'deform4d'\n    num_surf_samples: 5000\n    partial_range: 0.1\n"
        "    userhandle:\n        head: false\n        xtrans: 0.0\n\n"
        f"model:\n    type: '{model_type}'\n    use_normals: false\n    encoder: 'pointransformer'\n"
        f"    encoder_kwargs:\n{block(encoder)}    decoder: 'crossatten'\n    decoder_kwargs:\n{block(decoder)}\n"
        "training: \n    batch_size: 8\n    lr: 0.00005\n    weight_forward_file: \"./pretrained/forward.pt\"\n"
    )


def read(text: str) -> tuple[Config, list[str]]:
    return config_from_document(yaml.safe_load(text), "arbitrary.yaml")


def test_shipped_yaml_without_n_blocks_is_the_released_configuration():
    config, notes = read(release_yaml(RELEASED_ENCODER, SHIPPED_DECODER))
    assert config == RELEASED
    assert notes == ["arbitrary.yaml: model.decoder_kwargs omits ['n_blocks']: the release's default n_blocks = 5"]


@pytest.mark.parametrize("model_type", ["arbitrary", "forward", "backward"])
def test_yaml_with_every_key_needs_no_default(model_type):
    text = release_yaml(RELEASED_ENCODER, RELEASED.to_dict()["decoder"], model_type)
    assert read(text) == (RELEASED, [])


def test_every_defaulted_key_takes_the_release_constructors_default():
    encoder = {k: v for k, v in RELEASED_ENCODER.items() if k != "full_SA"}
    decoder = {"dim_inp": 256, "dim": 200}
    config, notes = read(release_yaml(encoder, decoder))
    assert config.encoder.full_SA is False
    d = config.decoder
    assert (d.nneigh, d.hidden_dim, d.n_blocks, d.out_dim) == (7, 64, 5, 1)
    assert sorted(RELEASE_DEFAULTS["decoder"]) == ["hidden_dim", "n_blocks", "nneigh", "out_dim"]
    assert any("omits ['full_SA']" in n for n in notes)
    assert any("omits ['hidden_dim', 'n_blocks', 'nneigh', 'out_dim']" in n for n in notes)


def test_given_keys_win_over_the_defaults():
    config, _ = read(release_yaml(RELEASED_ENCODER, {**SHIPPED_DECODER, "n_blocks": 3, "nneigh": 5}))
    assert (config.decoder.n_blocks, config.decoder.nneigh) == (3, 5)


def test_unknown_keys_are_reported_and_ignored():
    text = release_yaml({**RELEASED_ENCODER, "extra_flag": 1}, {**SHIPPED_DECODER, "dropout": 0.1})
    doc = yaml.safe_load(text)
    doc["model"]["pretrained"] = "x.pt"
    config, notes = config_from_document(doc, "a.yaml")
    assert config == RELEASED
    assert "a.yaml: ignoring model.encoder_kwargs keys ['extra_flag'] (not keys nsdp knows)" in notes
    assert "a.yaml: ignoring model.decoder_kwargs keys ['dropout'] (not keys nsdp knows)" in notes
    assert "a.yaml: ignoring model.pretrained (not a key nsdp knows)" in notes


def test_keys_without_a_release_default_are_required():
    encoder = {k: v for k, v in RELEASED_ENCODER.items() if k != "d_reduced"}
    with pytest.raises(ValueError, match=r"arbitrary.yaml: model.encoder_kwargs: missing keys \['d_reduced'\]"):
        read(release_yaml(encoder, SHIPPED_DECODER))
    with pytest.raises(ValueError, match=r"decoder_kwargs: missing keys \['dim'\]"):
        read(release_yaml(RELEASED_ENCODER, {"dim_inp": 256}))
    with pytest.raises(ValueError, match="lacks model.decoder_kwargs"):
        from_release_model({"encoder_kwargs": RELEASED_ENCODER}, "b.yaml")


@pytest.mark.parametrize("key, value", [("use_normals", "true"), ("encoder", "'pointnet++'"),
                                        ("decoder", "'interp'"), ("type", "'flow'")])
def test_networks_nsdp_does_not_implement_are_refused(key, value):
    text = release_yaml(RELEASED_ENCODER, SHIPPED_DECODER)
    lines = [f"    {key}: {value}" if line.startswith(f"    {key}: ") else line for line in text.splitlines()]
    with pytest.raises(ValueError, match=f"arbitrary.yaml: model.{key} is"):
        read("\n".join(lines))


def test_nsdp_config_json_passes_through():
    assert config_from_document(RELEASED.to_dict(), "c.json") == (RELEASED, [])
    with pytest.raises(ValueError, match="c.json: config.decoder: unknown keys"):
        config_from_document({**RELEASED.to_dict(), "decoder": {"x": 1}}, "c.json")
    with pytest.raises(ValueError, match="neither a release YAML"):
        config_from_document([1, 2], "c.json")
