"""The reference reproduces the release's own outputs on release-small (issue 2, "Done when")."""

import pytest

torch = pytest.importorskip("torch")
from safetensors import safe_open  # noqa: E402
from safetensors.torch import load_file  # noqa: E402

from nsdp_ref import NSDP, Config  # noqa: E402

TOLERANCE = 1e-5
COMPARED = [
    "backward.anchors", "backward.local", "backward.global",
    "forward.anchors", "forward.local", "forward.global",
    "canonical.cloud", "canonical.queries", "output.queries",
]


def release_io(directory):
    with safe_open(str(directory / "io.safetensors"), "pt") as f:
        config = Config.from_json(f.metadata()["config"])
    return config, load_file(str(directory / "io.safetensors"))


def run_reference(model, io):
    trace = {}
    with torch.no_grad():
        model(io["input.cloud"][None], io["input.handle_target"][None], io["input.handle_mask"][None],
              io["input.queries"][None], trace)
    return {k: v[0] for k, v in trace.items()}


def assert_matches_release(trace, io):
    for name in COMPARED:
        assert trace[name].shape == io[name].shape, name
        err = (trace[name] - io[name]).abs().max().item()
        assert err <= TOLERANCE, f"{name}: max abs error {err:.3g} > {TOLERANCE}"


def test_reference_reproduces_release_small_from_raw_state_dict(release_small_dir):
    config, io = release_io(release_small_dir)
    state = torch.load(release_small_dir / "arbitrary.pt", weights_only=True)
    state = {k: v for k, v in state.items() if not k.endswith("num_batches_tracked")}
    model = NSDP(config).eval()
    model.load_state_dict(state, strict=True)
    assert_matches_release(run_reference(model, io), io)
