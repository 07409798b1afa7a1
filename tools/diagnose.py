#!/usr/bin/env python3
"""Where a training checkpoint's error comes from (docs/MODEL.md, "What limits the model").

On fixed synthquad pairs with the release's handles, per vertex (synthquad model space, x1e-3), split into handle
vertices and free vertices:

  forward only   Ω_f on the ground-truth canonical cloud and vertices (what stage 1 trains)
  end to end     Ω_f(Ω_b(.)) as nsdp runs it (SPEC 2 pipeline)
  canonical      Ω_b(source) against the rest pose
  none           output = source

BatchNorm is calibrated as for export (tools/train.py calibrate_batchnorm), so the numbers are those of the
exported eval-mode network.

  python3 tools/diagnose.py --run-dir runs/small --pairs 16 --split s2
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

TOOLS = Path(__file__).resolve().parent
if str(TOOLS) not in sys.path:
    sys.path.insert(0, str(TOOLS))

import train as T  # noqa: E402  (tools/ on the path first)

ROWS = ("forward only", "end to end", "canonical", "none")


def load(run_dir):
    path = Path(run_dir) / "last.pt"
    if not path.is_file():
        raise SystemExit(f"{path}: no checkpoint (train first: tools/train.py --run-dir {run_dir})")
    blob = T.load_checkpoint(path)
    cfg = T.checkpoint_config(blob)
    model = T.build_model(cfg)
    T.load_weights(model, blob)  # the weights export writes
    return model, cfg, blob["state"]


@torch.no_grad()
def pair_errors(model, pair, example):
    """Mean squared vertex errors (handles, free) per row of ROWS for one pair."""
    batch = T.collate([example], np.random.default_rng(0))
    as_batch = lambda a: torch.tensor(np.asarray(a), dtype=torch.float32)[None]
    source, canonical, target = (np.asarray(p) for p in (pair.source, pair.canonical, pair.target))
    handles = T.release_handles(pair.regions)
    deform = model.model_deform
    enc = deform.encode(T.forward_input(batch["cloud_canonical"], batch["cloud_target"], batch["cloud_mask"]))
    forward_only = deform.decode(enc, as_batch(canonical))[0].numpy()
    query_c, end_to_end = T.end_to_end(model, {**batch, "query_source": as_batch(source)})
    end_to_end = end_to_end[0].numpy()
    predicted = [(forward_only, target), (end_to_end, target), (query_c[0].numpy(), canonical), (source, target)]
    err = lambda a, b, m: float(((a - b)[m] ** 2).sum(-1).mean())
    return [(err(a, b, handles), err(a, b, ~handles)) for a, b in predicted]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run-dir", default="runs/small", help="run folder holding last.pt (default runs/small)")
    p.add_argument("--pairs", type=int, default=16, help="pairs (default 16)")
    p.add_argument("--split", default="s2", choices=["train", "s1", "s2"], help="split (default s2)")
    p.add_argument("--seed", type=int, default=7, help="pair seed (default 7)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    model, cfg, state = load(args.run_dir)
    tcfg = dict(cfg["train"], n_handle_queries=0)
    n_cloud = cfg["model"]["encoder_kwargs"]["npoints_per_layer"][0]
    datasets = {s: T.open_dataset(s, tcfg) for s in {"train", args.split}}
    T.calibrate_batchnorm(model, T.calibration_batch(tcfg, n_cloud, datasets["train"]))
    model.eval()
    rng = np.random.default_rng(args.seed)
    errors = []
    for _ in range(args.pairs):
        pair = datasets[args.split].sample_pair(rng)
        example = T.make_example(pair, rng, tcfg, n_cloud, T.release_handles(pair.regions))
        errors.append(pair_errors(model, pair, example))
    mean = np.mean(errors, axis=0) * 1e3
    print(f"{args.run_dir} step {state['step']} (stage {state['stage']}): {args.split}, {args.pairs} pairs "
          f"(seed {args.seed}), release handles, vertex l2 x1e-3")
    print(f"{'':14} {'handles':>8} {'free':>8}")
    for name, (h, f) in zip(ROWS, mean):
        print(f"{name:14} {h:8.3f} {f:8.3f}")


if __name__ == "__main__":
    main()
