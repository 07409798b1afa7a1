"""The recipe's configuration: `model: {encoder_kwargs, decoder_kwargs}` (the release's layout) and `train:`."""

import copy
from pathlib import Path

import yaml

# Everything the recipe reads, with its default; a config file may override any of it (unknown keys are
# refused so a typo does not silently train the default).
DEFAULT_TRAIN = {
    "data_root": "data/synthquad",
    "data_seed": 0,              # synthquad Dataset seed (identities, splits)
    "frame_scale": "source",     # synthquad Dataset frame_scale: "rest" before synthquad e13a7f6 (steps 0-1,852)
    "articulate": False,         # add synthquad's random-articulation sequences to the train split: true = as
                                 # one more family, a float = that share of the training sequences
    "seed": 0,                   # sampling, handles, init
    "threads": 2,
    "knn": "product",            # training kNN: "product" (|q|^2+|p|^2-2q.p) or "exact" (the reference's
                                 # distances; steps 0-5,924 of the default model); model.knn_for
    "data_workers": 0,           # >0: worker processes make batches ahead, batch k from seed [seed, k] (GPU runs)
    "batch_size": 4,
    "n_surface": 1024,           # surface query samples per pair
    "n_space": 1024,             # space query samples per pair, half per sigma
    "space_sigmas": [0.02, 0.1],
    "w_surface": 1.0,
    "w_space": 1.0,
    "release_handle_prob": 0.5,  # the rest: random regions + random patches
    "patch_radius": [0.04, 0.15],
    "max_random_regions": 3,
    "max_random_patches": 3,
    "append_handle_vertices": True,
    "n_handle_queries": 0,       # handle vertices (drawn with replacement) added as queries per pair
    "w_handle": 1.0,             # weight of their squared error (forward net in stage 1, end to end in stage 2)
    "stage1_steps": 6000,
    "lr": 5.0e-4,
    "lr_stage2": 1.0e-4,
    "lr_halve_every": 0,         # steps; 0 = constant lr within a stage
    "lr_restart": None,          # [step, lr] or a list of them: from each step the lr is `lr`, halving counted
                                 # from there (the latest restart reached applies)
    "freeze_bn_step": None,      # from this step on BatchNorm runs on its running statistics (docs/MODEL.md)
    "calib_pairs": 32,           # training pairs whose joint batch statistics become BatchNorm's running stats
    "calib_seed": 4321,
    "calib_real_share": None,    # None: the calibration pairs drawn as training's; a float: that share of them
                                 # from the real animals' train species, whatever real_share is (a synthquad-only
                                 # phase keeps the BatchNorm statistics of a mixed run)
    "w_canonical_stage2": 1.0,   # stage 2 keeps the canonical pose anchored with this weight
    "lr_mult": None,             # {parameter-name suffix: factor}: those parameters train at factor x the lr
    "adam_betas": [0.9, 0.999],
    "adam_eps": 1.0e-8,
    "grad_clip": 10.0,
    "autocast": None,            # "bfloat16": the training losses' forward passes under torch.autocast (CPU:
                                 # AVX512-BF16 matmuls, 2.0x per step on the Zen 5 machine; docs/MODEL.md),
                                 # weights, gradients, optimiser and validation in float32. "auto": bfloat16
                                 # where the device multiplies it natively (loop.native_bfloat16), else float32
                                 # (on an AVX2 CPU bfloat16 is emulated: 3.3x slower a step on Zen 3)
    "ema_decay": None,           # e.g. 0.999: validation, export and diagnose use this moving average of the weights
    "checkpoint_minutes": 5.0,
    "resume_precision": "bfloat16",  # optimiser moments and moving average in last.pt (nsdp_train.checkpoint);
                                     # "float32": format 1, a resume bit-identical to no stop
    "log_every": 10,
    "val_every": 250,
    "val_split": "val",          # the split validation and checkpoint selection read; never s1/s2 (issue 19)
    "val_pairs": 8,              # per handle set
    "val_seed": 1234,
    "selection_val_max": None,   # a float: best.pt only among validations whose val l2 + val_free l2 is at most it
    # real rigged animals (tools/realanimals; issue 25): the share of training pairs drawn from them (the rest
    # synthquad), their folder (relative to the repository), and whether validation adds the val-real split
    "real_share": 0.0,
    "real_root": "../shared/animals",
    "real_augment": None,        # None: realanimals.AUGMENT; a dict overrides some of its keys
    "val_real": False,           # validate (and select) on synthquad val and val-real together
    "val_real_pairs": 8,         # per handle set, like val_pairs
    "cap_handle_vertices": False,  # SPEC 5: at most npoints_per_layer[0] appended handle vertices (FPS order)
    "n_edge_faces": 0,           # faces per pair whose three vertices are queried for the edge term
    "w_edge": 0.0,               # weight of the edge term: mean |(x_b - x_a) - (t_b - t_a)|^2 over their edges
    "w_normal": 0.0,             # weight of the normal term: mean 1 - n . n' over those faces' unit normals
    "edge_faces_by": "area",     # those faces drawn by source area, or "count": every face alike (as FNC counts)
    # The data source: "synthquad" (data_root) or "dt4d", DeformingThings4D with the release's splits
    # (nsdp_train.dt4d; docs/MODEL.md "The paper's data path"); the dt4d_* keys are read only by "dt4d".
    "data": "synthquad",
    "dt4d_root": "data/DeformingThings4D/animals",  # its sequence folders, SEQ/SEQ.anime
    "dt4d_splits": "data/NSDP/data/splits/deform4d",  # the release's split lists (identity_seen.lst, ...)
    "dt4d_interval": 3,          # the release keeps every 3rd frame
    "dt4d_pairs": "arbitrary",   # training pairs: two frames of a sequence, or "canonical" (the release's stage 1)
    "dt4d_val_sequences": 40,    # train sequences held out as the val split (the release validated on S1)
}


def deep_merge(base, over):
    """`over` on top of `base`: dicts merge key by key, anything else (numbers, lists) is replaced."""
    out = copy.deepcopy(base)
    for key, value in (over or {}).items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def read_raw(path):
    """A config file as written, `base:` resolved: the base's model with this file's `model_overrides` merged
    in, the base's train keys with this file's over them. A file with `base` sets no whole `model`, so a
    variant cannot drift from the model it continues except by the overrides it names."""
    path = Path(path)
    raw = yaml.safe_load(path.read_text()) or {}
    if not raw.get("base"):
        if "model_overrides" in raw:
            raise ValueError(f"{path}: model_overrides needs a base")
        return raw
    extra = set(raw) - {"base", "train", "name", "model_overrides"}
    if extra:
        raise ValueError(f"{path}: a config with `base` may set only name, model_overrides and train, not {sorted(extra)}")
    base = read_raw(path.parent / raw["base"])
    return {"name": raw.get("name", base.get("name")),
            "model": deep_merge(base["model"], raw.get("model_overrides")),
            "train": {**(base.get("train") or {}), **(raw.get("train") or {})}}


def load_config(path):
    """Reads a YAML/JSON config (`read_raw`), fills the train defaults, refuses unknown keys."""
    return complete_config(read_raw(path), name=Path(path).stem)


def complete_config(raw, name="config"):
    """Fills train defaults, refuses unknown keys."""
    raw = copy.deepcopy(raw)
    model = raw.get("model") or {}
    if "encoder_kwargs" not in model or "decoder_kwargs" not in model:
        raise ValueError("config needs model.encoder_kwargs and model.decoder_kwargs")
    train = dict(DEFAULT_TRAIN)
    unknown = set(raw.get("train") or {}) - set(DEFAULT_TRAIN)
    if unknown:
        raise ValueError(f"unknown train keys: {sorted(unknown)}")
    train.update(raw.get("train") or {})
    if not 0.5 <= train["release_handle_prob"] <= 1.0:
        raise ValueError("release_handle_prob must be in [0.5, 1] (issue 4: at least half use the release set)")
    if train["real_share"] and not 0.0 < train["real_share"] < 1.0:
        raise ValueError("real_share must lie in [0, 1): the share of training pairs from real animals")
    share = train["calib_real_share"]
    if share is not None and not (0.0 <= share < 1.0 and train["data"] == "synthquad"):
        raise ValueError("calib_real_share must lie in [0, 1), with synthquad data: the calibration pairs' real share")
    if train["data"] not in ("synthquad", "dt4d"):
        raise ValueError(f"train.data must be synthquad or dt4d, got {train['data']!r}")
    if train["autocast"] not in (None, "bfloat16", "auto"):
        raise ValueError(f"train.autocast must be null, bfloat16 or auto, got {train['autocast']!r}")
    if train["val_split"] in ("s1", "s2"):
        raise ValueError("val_split: validation and checkpoint selection read the val split, not S1/S2 (issue 19)")
    return {"name": raw.get("name", name), "model": model, "train": train}


def net_config(cfg):
    """The networks' configuration in the layout of SPEC section 3 (`nsdp.config`)."""
    return {"encoder": dict(cfg["model"]["encoder_kwargs"]), "decoder": dict(cfg["model"]["decoder_kwargs"])}


def widths(model_cfg):
    """The channel widths of a model config, in words (trained_on names the config a run was widened from)."""
    e, d = model_cfg["encoder_kwargs"], model_cfg["decoder_kwargs"]
    return (f"encoder {e['d_reduced']}/{e['d_transformer']}, decoder {d['dim_inp']}/{d['dim']}/"
            f"{d['hidden_dim']}")
