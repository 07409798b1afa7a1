#!/usr/bin/env python3
"""Convert NSDP checkpoints into an nsdp model file (SPEC section 3), or write a random test model.

  export_weights.py CKPT.pt -o M.safetensors [--config release.yaml|config.json]
      CKPT: the end-to-end model's state_dict, raw or wrapped as {"model_state_dict": ...}
  export_weights.py --forward F.pt --backward B.pt -o M.safetensors [--config ...]
      the two single-network checkpoints (no prefix; the backward one has no enc_sdf)
  export_weights.py --random --config C --seed S [--portable] -o M.safetensors

Checkpoints load with torch.load(weights_only=True): no code is ever unpickled. Without --config the
configuration is inferred from the tensor shapes (fields that shapes cannot tell are taken from the released
configuration and reported). The written file is read back and loaded into the reference with strict=True.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
import yaml

from nsdp_ref.config import Config, config_from_document  # noqa: E402
from nsdp_ref.model import NSDP  # noqa: E402
from nsdp_ref.modelfile import (  # noqa: E402
    NETWORKS, ModelFileError, check_state, expected_shapes, infer_config, load_model, save_model, strip_untracked,
)
from nsdp_ref.portable_init import portable_state_dict  # noqa: E402


def load_checkpoint(path: str | Path) -> dict[str, torch.Tensor]:
    """A state dict from a checkpoint, raw or wrapped as {"model_state_dict": ...}, without num_batches_tracked."""
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises several types for truncated or foreign files
        raise ModelFileError(f"{path}: not a loadable weights-only torch checkpoint ({type(e).__name__}: {e})")
    if isinstance(obj, dict) and "model_state_dict" in obj:
        obj = obj["model_state_dict"]
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise ModelFileError(f"{path}: expected a state dict of tensors")
    if obj and all(k.startswith("module.") for k in obj):  # saved from DataParallel
        obj = {k[len("module."):]: v for k, v in obj.items()}
    return strip_untracked(obj)


def end_to_end_state(path: str | Path) -> dict[str, torch.Tensor]:
    """An end-to-end checkpoint's state dict (`model_canonicalize.*`, `model_deform.*`)."""
    state = load_checkpoint(path)
    stray = next((k for k in state if k.split(".", 1)[0] not in NETWORKS), None)
    if stray is not None:
        raise ModelFileError(
            f"{path}: tensor {stray} has no model_canonicalize./model_deform. prefix; "
            "for single-network checkpoints use --forward/--backward"
        )
    return state


def paired_state(forward: str | Path, backward: str | Path) -> dict[str, torch.Tensor]:
    """Join single-network checkpoints: forward -> model_deform.*, backward -> model_canonicalize.*."""
    fwd, bwd = load_checkpoint(forward), load_checkpoint(backward)
    if "encoder.enc_sdf.weight" not in fwd:
        raise ModelFileError(f"{forward}: tensor encoder.enc_sdf.weight is missing: not a forward network")
    if "encoder.enc_sdf.weight" in bwd:
        raise ModelFileError(f"{backward}: tensor encoder.enc_sdf.weight present: not a backward network")
    state = {f"model_canonicalize.{k}": v for k, v in bwd.items()}
    state.update({f"model_deform.{k}": v for k, v in fwd.items()})
    return state


def read_config(path: str | Path) -> Config:
    """The release's YAML as shipped (model.encoder_kwargs / model.decoder_kwargs; keys its constructors default
    take the release's default, see nsdp_ref.config.RELEASE_DEFAULTS) or an nsdp.config JSON."""
    with open(path) as f:
        try:
            doc = yaml.safe_load(f)
        except yaml.YAMLError as e:
            raise ValueError(f"{path}: not valid YAML/JSON ({e})") from None
    config, notes = config_from_document(doc, str(path))
    for note in notes:
        print(f"note: {note}", file=sys.stderr)
    return config


def random_state(config: Config, seed: int, portable: bool) -> dict[str, torch.Tensor]:
    """Random weights with non-trivial BatchNorm (affine and running statistics away from 1/0)."""
    if portable:
        return portable_state_dict(expected_shapes(config), seed)
    torch.manual_seed(seed)
    model = NSDP(config)
    generator = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, torch.nn.BatchNorm1d):
                c = module.num_features
                module.weight.copy_(0.75 + 0.5 * torch.rand(c, generator=generator))
                module.bias.copy_(0.2 * (2 * torch.rand(c, generator=generator) - 1))
                module.running_mean.copy_(0.2 * (2 * torch.rand(c, generator=generator) - 1))
                module.running_var.copy_(0.5 + torch.rand(c, generator=generator))
    return strip_untracked(model.state_dict())


def verify_round_trip(path: str | Path, state: dict[str, torch.Tensor]) -> NSDP:
    """Load the written file back (strict) and require every tensor to equal its source."""
    model, _ = load_model(path)
    written = model.state_dict()
    for name, value in state.items():
        if not torch.equal(written[name], value.to(torch.float32)):
            raise ModelFileError(f"tensor {name} changed in the round trip")
    return model


def export(args: argparse.Namespace) -> None:
    config = read_config(args.config) if args.config else None
    extra: dict[str, str] = {}
    if args.random:
        if config is None:
            raise ValueError("--random needs --config")
        state = random_state(config, args.seed, args.portable)
        trained_on = "random"
        extra = {"nsdp.seed": str(args.seed), "nsdp.weights": "portable_init" if args.portable else "torch"}
    else:
        if args.checkpoint:
            state = end_to_end_state(args.checkpoint)
            source = Path(args.checkpoint).name
        else:
            state = paired_state(args.forward, args.backward)
            source = f"{Path(args.forward).name} + {Path(args.backward).name}"
        if config is None:
            config, assumed = infer_config(state)
            print(f"note: configuration inferred from shapes; assumed released values for {', '.join(assumed)}",
                  file=sys.stderr)
        trained_on = args.trained_on or f"converted from {source}"
        extra = {"nsdp.source": source}
    check_state(state, config)
    save_model(args.output, state, config, trained_on, extra)
    verify_round_trip(args.output, state)
    print(f"wrote {args.output}: {len(state)} tensors, config {json.dumps(config.to_dict())}")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", nargs="?", help="end-to-end checkpoint (raw or {'model_state_dict': ...})")
    p.add_argument("--forward", help="single-network checkpoint of model_deform (has enc_sdf)")
    p.add_argument("--backward", help="single-network checkpoint of model_canonicalize")
    p.add_argument("--config", help="release YAML (model.encoder_kwargs/decoder_kwargs) or nsdp config JSON")
    p.add_argument("--random", action="store_true", help="write randomly initialised weights (needs --config)")
    p.add_argument("--seed", type=int, default=0, help="seed for --random (default 0)")
    p.add_argument("--portable", action="store_true", help="with --random: use nsdp_ref.portable_init")
    p.add_argument("--trained-on", help="nsdp.trained_on metadata text (default: the source file names)")
    p.add_argument("-o", "--output", required=True, help="output .safetensors model file")
    args = p.parse_args(argv)
    sources = [bool(args.checkpoint), bool(args.forward or args.backward), args.random]
    if sum(sources) != 1:
        p.error("give exactly one of: CHECKPOINT, --forward/--backward, --random")
    if (args.forward is None) != (args.backward is None):
        p.error("--forward and --backward go together")
    if args.portable and not args.random:
        p.error("--portable only applies to --random")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        export(args)
    except (ModelFileError, ValueError, OSError) as e:
        print(f"export_weights: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
