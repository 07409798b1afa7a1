"""nsdp model files (SPEC section 3): release state_dict names in safetensors, config in the metadata."""

from __future__ import annotations

import json
import re
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import load_file

from .config import RELEASED, Config, DecoderConfig, EncoderConfig
from .model import NSDP

FORMAT = "1"
SPACE = "centroid+pca0.35,z-up,head-y"
NETWORKS = ("model_canonicalize", "model_deform")


class ModelFileError(ValueError):
    """A checkpoint or model file that does not fit the expected layout; the message names the tensor."""


_DTYPES = {torch.float32: "F32", torch.int64: "I64", torch.float16: "F16", torch.bfloat16: "BF16"}


def write_safetensors(path: str | Path, tensors: dict[str, torch.Tensor], metadata: dict[str, str]) -> None:
    """A safetensors file whose bytes depend only on the inputs (the library orders metadata by hash).

    Tensors are stored in the given order, the header lists metadata keys sorted.
    """
    header: dict = {"__metadata__": dict(sorted(metadata.items()))}
    chunks, offset = [], 0
    for name, tensor in tensors.items():
        data = tensor.detach().cpu().contiguous().view(torch.uint8).numpy().tobytes()
        header[name] = {"dtype": _DTYPES[tensor.dtype], "shape": list(tensor.shape),
                        "data_offsets": [offset, offset + len(data)]}
        chunks.append(data)
        offset += len(data)
    head = json.dumps(header, separators=(",", ":")).encode("utf-8")
    head += b" " * (-len(head) % 8)
    with open(path, "wb") as f:
        f.write(len(head).to_bytes(8, "little"))
        f.write(head)
        for data in chunks:
            f.write(data)
    Path(path).chmod(0o644)


def strip_untracked(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Drop BatchNorm's `num_batches_tracked` (not part of the model file)."""
    return {k: v for k, v in state.items() if not k.endswith("num_batches_tracked")}


def expected_shapes(config: Config) -> dict[str, tuple[int, ...]]:
    """Every tensor name of the end-to-end model for `config`, with its shape, in the release's order."""
    with torch.device("meta"):
        model = NSDP(config)
    return {k: tuple(v.shape) for k, v in strip_untracked(model.state_dict()).items()}


def check_state(state: dict[str, torch.Tensor], config: Config) -> None:
    """Refuse a state dict that lacks a tensor, has an extra one, or a shape that contradicts `config`."""
    expected = expected_shapes(config)
    for name, shape in expected.items():
        if name not in state:
            raise ModelFileError(f"tensor {name} is missing (expected shape {list(shape)})")
        found = tuple(state[name].shape)
        if found != shape:
            raise ModelFileError(
                f"tensor {name}: expected shape {list(shape)} for the configuration, found {list(found)}"
            )
    extra = sorted(set(state) - set(expected))
    if extra:
        raise ModelFileError(f"tensor {extra[0]} is not part of the model ({len(extra)} unexpected tensors)")


def _count(state: dict, pattern: str) -> int:
    rx = re.compile(pattern)
    return len({m.group(1) for k in state if (m := rx.match(k))})


def _shape(state: dict, name: str) -> tuple[int, ...]:
    if name not in state:
        raise ModelFileError(f"tensor {name} is missing; cannot infer the configuration")
    return tuple(state[name].shape)


def infer_config(state: dict[str, torch.Tensor]) -> tuple[Config, list[str]]:
    """The configuration implied by the shapes, plus the names of fields that shapes cannot tell.

    Point counts, neighbour counts and full_SA leave no trace in the weights: they are taken from the released
    configuration (and listed as assumed) when the stage count matches it, otherwise this is an error.
    """
    p = "model_canonicalize."
    nstages = _count(state, rf"{p}encoder\.transition_downs\.(\d+)\.")
    if nstages != RELEASED.encoder.nstages:
        raise ModelFileError(
            f"{nstages} transition_downs differ from the released configuration: pass --config, "
            "npoints_per_layer cannot be inferred from shapes"
        )
    d_transformer = _shape(state, f"{p}encoder.fc_middle.0.weight")[0]
    d_reduced = _shape(state, f"{p}encoder.transformer_begin.bn.weight")[0]
    w_qs = _shape(state, f"{p}decoder.ct1.w_qs.weight")
    r = RELEASED.encoder
    encoder = EncoderConfig(
        r.npoints_per_layer, r.nneighbor, r.nneighbor_reduced,
        _count(state, rf"{p}encoder\.final_transformers\.(\d+)\."), d_transformer, d_reduced, r.full_SA,
    )
    decoder = DecoderConfig(
        dim_inp=w_qs[1], dim=w_qs[0], nneigh=RELEASED.decoder.nneigh,
        hidden_dim=_shape(state, f"{p}decoder.init_enc.weight")[0],
        n_blocks=_count(state, rf"{p}decoder\.blocks\.(\d+)\."),
        out_dim=_shape(state, f"{p}decoder.fc_out.weight")[0],
    )
    assumed = ["encoder.npoints_per_layer", "encoder.nneighbor", "encoder.nneighbor_reduced",
               "encoder.full_SA", "decoder.nneigh"]
    return Config(encoder, decoder), assumed


def save_model(path: str | Path, state: dict[str, torch.Tensor], config: Config, trained_on: str,
               extra: dict[str, str] | None = None) -> None:
    """Write a model file after checking the state dict against the configuration."""
    state = strip_untracked(state)
    check_state(state, config)
    order = expected_shapes(config)
    tensors = {name: state[name].detach().to(torch.float32).contiguous() for name in order}
    metadata = {
        "nsdp.format": FORMAT,
        "nsdp.config": config.to_json(),
        "nsdp.output": "position",
        "nsdp.space": SPACE,
        "nsdp.trained_on": trained_on,
        **(extra or {}),
    }
    write_safetensors(path, tensors, metadata)


def read_model_file(path: str | Path) -> tuple[dict[str, torch.Tensor], Config, dict[str, str]]:
    """(state dict, config, metadata) of a model file; refuses a missing/contradicting config or tensor."""
    with safe_open(str(path), "pt") as f:
        metadata = f.metadata() or {}
    if metadata.get("nsdp.format") != FORMAT:
        raise ModelFileError(f"{path}: nsdp.format is {metadata.get('nsdp.format')!r}, expected {FORMAT!r}")
    if "nsdp.config" not in metadata:
        raise ModelFileError(f"{path}: metadata lacks nsdp.config")
    config = Config.from_json(metadata["nsdp.config"])
    state = {k: v.to(torch.float32) for k, v in load_file(str(path)).items()}
    check_state(state, config)
    return state, config, metadata


def load_model(path: str | Path) -> tuple[NSDP, dict[str, str]]:
    """An NSDP in eval mode from a model file (strict loading), with the file's metadata."""
    state, config, metadata = read_model_file(path)
    model = NSDP(config)
    model.load_state_dict(state, strict=True)
    return model.eval(), metadata
