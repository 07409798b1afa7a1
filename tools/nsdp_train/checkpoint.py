"""The run's files: the resume state `last.pt` and the weights chosen on validation `best.pt`.

Resume state, format 2 (issue 19): the weights in float32 (a resume continues them exactly), the moving
average as float16 differences from them, and Adam's moments in bfloat16 (their float32 range; a relative
error of 2^-9 where the moments themselves are noisy estimates): 0.6x the bytes of format 1, which stored
everything in float32. `load_checkpoint` returns either format in format 1's layout.
"""

import json
import os
from pathlib import Path

import torch

from .config import DEFAULT_TRAIN

FORMAT = 2
MOMENTS = ("exp_avg", "exp_avg_sq")


def atomic_save(blob, path):
    """torch.save to a temporary file beside `path`, then rename: a reader never sees half a file."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(blob, tmp)
    os.replace(tmp, path)


def compact_optimizer(state_dict, dtype=torch.bfloat16):
    """An Adam state_dict with its moment tensors in `dtype` (step counts untouched)."""
    return {"param_groups": state_dict["param_groups"],
            "state": {k: {name: v.to(dtype) if name in MOMENTS else v for name, v in s.items()}
                      for k, s in state_dict["state"].items()}}


def expand_optimizer(state_dict):
    """compact_optimizer undone: moments back in float32."""
    return compact_optimizer(state_dict, torch.float32)


def resume_blob(model, optimizer, state, rng, cfg, ema=None, precision="bfloat16"):
    """Everything a resume needs (weights, their moving average, optimiser, step, RNG states, config);
    `precision` "float32" keeps format 1's exact optimiser and moving average."""
    blob = {
        "model_state_dict": model.state_dict(),
        "state": dict(state),
        "numpy_rng": json.dumps(rng.bit_generator.state),
        "torch_rng": torch.get_rng_state(),
        "config": json.dumps(cfg),
    }
    if precision == "float32":
        blob["optimizer"] = optimizer.state_dict()
        if ema is not None:
            blob["ema"] = ema
        return blob
    if precision != "bfloat16":
        raise ValueError(f"train.resume_precision must be bfloat16 or float32, got {precision!r}")
    blob["format"] = FORMAT
    blob["optimizer"] = compact_optimizer(optimizer.state_dict())
    if ema is not None:
        params = dict(model.named_parameters())
        blob["ema_delta"] = {name: (t - params[name].detach()).to(torch.float16) for name, t in ema.items()}
    return blob


def save_checkpoint(path, model, optimizer, state, rng, cfg, ema=None, precision="bfloat16"):
    """Atomic write of the resume state (resume_blob)."""
    atomic_save(resume_blob(model, optimizer, state, rng, cfg, ema, precision), path)


def load_checkpoint(path):
    """A resume state or selected weights, format 1 or 2, in format 1's layout (float32 everywhere)."""
    blob = torch.load(path, map_location="cpu", weights_only=True)
    if blob.get("format", 1) == 1:
        return blob
    if blob["format"] != FORMAT:
        raise SystemExit(f"{path}: checkpoint format {blob['format']} is newer than this tools/nsdp_train")
    if "optimizer" in blob:
        blob["optimizer"] = expand_optimizer(blob["optimizer"])
    if "ema_delta" in blob:
        weights = blob["model_state_dict"]
        blob["ema"] = {name: weights[name] + d.to(torch.float32) for name, d in blob.pop("ema_delta").items()}
    return blob


def save_selected(path, model, state, cfg, weights, selection):
    """The weights validation chose (`model` holding them: the moving average where the run keeps one), with
    the step and scores that chose them; what export writes by default."""
    atomic_save({"format": FORMAT, "kind": "selected", "model_state_dict": model.state_dict(),
                 "weights": weights, "state": dict(state), "config": json.dumps(cfg),
                 "selection": dict(selection)}, path)


def load_weights(model, blob):
    """The checkpoint's weights into `model`: the moving average where the run keeps one (what validation,
    export and diagnose evaluate), else the raw weights. Returns "ema" or "raw"."""
    model.load_state_dict(blob["model_state_dict"])
    if blob.get("kind") == "selected":
        return blob["weights"]
    if "ema" not in blob:
        return "raw"
    from .ema import assign_parameters
    assign_parameters(model, blob["ema"])
    return "ema"


def checkpoint_config(blob):
    """The run's config as saved, with defaults for train keys added since (older checkpoints lack them)."""
    cfg = json.loads(blob["config"])
    cfg["train"] = {**DEFAULT_TRAIN, **cfg["train"]}
    return cfg
