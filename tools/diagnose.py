#!/usr/bin/env python3
"""Where a training checkpoint's error comes from (docs/MODEL.md, "What limits the model").

On fixed synthquad pairs with the release's handles, per vertex (synthquad model space, x1e-3), split into handle
vertices and free vertices:

  forward only   Ω_f on the ground-truth canonical cloud and vertices (what stage 1 trains)
  end to end     Ω_f(Ω_b(.)) as nsdp runs it (SPEC 2 pipeline)
  canonical      Ω_b(source) against the rest pose
  none           output = source

BatchNorm is calibrated as for export (nsdp_train.batchnorm.calibrate_batchnorm), so the numbers are those of the
exported eval-mode network.

--legs NAME[,NAME...] instead runs controlled leg edits on those identities: the source is the rest pose, the
target the rest pose with some legs swung (LEG_EDITS), the handles the release set of the source (all four feet,
head, tail), so a leg that is dragged apart from its pinned partner shows whether the network can move it alone.

  python3 tools/diagnose.py --run-dir runs/small --pairs 16 --split s2
  python3 tools/diagnose.py --run-dir runs/small --legs deer_01,dog_02
  python3 tools/diagnose.py --run-dir runs/small --legs deer_01,dog_02 --attention
"""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path

import numpy as np
import torch

from nsdp_train.batching import collate
from nsdp_train.batchnorm import calibrate_batchnorm, calibration_batch
from nsdp_train.checkpoint import checkpoint_config, load_checkpoint, load_weights
from nsdp_train.data import open_dataset
from nsdp_train.examples import make_example, release_handles
from nsdp_train.model import build_model, end_to_end, fast_knn, forward_input

ROWS = ("forward only", "end to end", "canonical", "none")
# Leg swings in degrees (+ moves the foot backward) from the rest pose; the other legs stay where they are.
LEG_EDITS = {
    "one hind foot back 30": {"hl": 30},
    "both hind feet back 30": {"hl": 30, "hr": 30},
    "hind feet apart +-30": {"hl": 30, "hr": -30},
    "diagonal pairs +-20": {"fl": 20, "hr": 20, "fr": -20, "hl": -20},
    "front/hind apart +-30": {"fl": -30, "fr": -30, "hl": 30, "hr": 30},
}


def load(run_dir):
    path = Path(run_dir) / "last.pt"
    if not path.is_file():
        raise SystemExit(f"{path}: no checkpoint (train first: tools/train.py --run-dir {run_dir})")
    blob = load_checkpoint(path)
    cfg = checkpoint_config(blob)
    model = build_model(cfg)
    load_weights(model, blob)  # the weights export writes
    return model, cfg, blob["state"]


def forward_encoding(model, batch):
    """The forward net's encoding of a batch's canonical cloud and handle targets (SPEC 2)."""
    return model.model_deform.encode(forward_input(batch["cloud_canonical"], batch["cloud_target"],
                                                     batch["cloud_mask"]))


@torch.no_grad()
def pair_errors(model, pair, example):
    """Mean squared vertex errors (handles, free) per row of ROWS for one pair."""
    batch = collate([example], np.random.default_rng(0))
    as_batch = lambda a: torch.tensor(np.asarray(a), dtype=torch.float32)[None]
    source, canonical, target = (np.asarray(p) for p in (pair.source, pair.canonical, pair.target))
    handles = release_handles(pair.regions)
    deform = model.model_deform
    enc = forward_encoding(model, batch)
    forward_only = deform.decode(enc, as_batch(canonical))[0].numpy()
    query_c, e2e = end_to_end(model, {**batch, "query_source": as_batch(source)})
    e2e = e2e[0].numpy()
    predicted = [(forward_only, target), (e2e, target), (query_c[0].numpy(), canonical), (source, target)]
    err = lambda a, b, m: float(((a - b)[m] ** 2).sum(-1).mean())
    return [(err(a, b, handles), err(a, b, ~handles)) for a, b in predicted]


def leg_edit_pair(dataset, name, swings):
    """A Pair whose source is identity `name`'s rest pose and whose target swings the legs of `swings`."""
    from synthquad import motion as mo
    from synthquad.dataset import Pair
    from synthquad.rig import forward_kinematics, skin
    from synthquad.space import model_scale, regions, to_model
    ident = dataset.identity(name)
    world = lambda pose: skin(ident.verts, ident.skinning, *forward_kinematics(ident.skel, pose), ident.skel.rest)
    rest = world(mo.legs_swung(ident.rig, {}))
    scale = model_scale(rest, ident.faces)
    source, target = to_model(rest, ident.faces, scale), to_model(world(mo.legs_swung(ident.rig, swings)),
                                                                    ident.faces, scale)
    return Pair(ident.faces, source, dataset.canonical(name), target, regions(source), name, ident.body_type,
                "leg edit", (0.0, 0.0), dataset.adjacency(name))


def leg_edit_example(dataset, name, swings, tcfg, n_cloud):
    """leg_edit_pair and its training example with the release handles (fixed seed)."""
    pair = leg_edit_pair(dataset, name, swings)
    return pair, make_example(pair, np.random.default_rng(0), tcfg, n_cloud, release_handles(pair.regions))


def leg_edit_table(model, dataset, names, tcfg, n_cloud):
    """Handle-vertex l2 (x1e-3) of forward only / end to end / none for each LEG_EDITS row, mean over `names`."""
    rows = []
    for label, swings in LEG_EDITS.items():
        errors = []
        for name in names:
            errors.append(pair_errors(model, *leg_edit_example(dataset, name, swings, tcfg, n_cloud)))
        mean = np.mean(errors, axis=0) * 1e3
        rows.append((label, mean[0][0], mean[1][0], mean[3][0]))
    return rows


@contextlib.contextmanager
def recorded_attention():
    """Collects the softmax weights of every vector attention run in the block (nsdp_ref.layers.attend)."""
    import nsdp_ref.layers as layers
    original, record = layers.attend, []

    def attend(logits, values):
        record.append(torch.softmax(logits, dim=-2))
        return original(logits, values)
    layers.attend = attend
    try:
        yield record
    finally:
        layers.attend = original


@torch.no_grad()
def decoder_attention(model, dataset, name, tcfg, n_cloud, foot="back-left-foot", partner="back-right-foot"):
    """The forward decoder on the vertices of `foot` under "one hind foot back 30": the mean softmax weight of
    each of its tokens (neighbour anchors nearest first, then the global token) and those anchors' mean
    distance; then how far `foot` and `partner` move (mean displacement along the dragged foot's offset, as
    a fraction of it) under "one hind foot back 30" and "both hind feet back 30"."""
    dragged = "one hind foot back 30"
    outputs = {}
    for label in ("rest", dragged, "both hind feet back 30"):
        pair, example = leg_edit_example(dataset, name, LEG_EDITS.get(label, {}), tcfg, n_cloud)
        enc = forward_encoding(model, collate([example], np.random.default_rng(0)))
        canonical = torch.tensor(np.asarray(pair.canonical), dtype=torch.float32)[None]
        with recorded_attention() as record:
            outputs[label] = model.model_deform.decode(enc, canonical)[0].numpy()
        if label == dragged:  # the decoder's one attention, on every vertex; keep the foot's
            at_foot = pair.regions[foot]
            offset = (np.asarray(pair.target) - np.asarray(pair.source))[at_foot].mean(0)
            weights = record[-1][0, at_foot].mean(dim=(0, 2)).numpy()
            queries = canonical[:, at_foot]
            nearest = fast_knn(queries, enc.anchors, len(weights) - 1)[0]
            distances = (queries[0, :, None] - enc.anchors[0, nearest]).norm(dim=-1).mean(0).numpy()
    moved = {}
    for label in (dragged, "both hind feet back 30"):
        shift = outputs[label] - outputs["rest"]
        moved[label] = [float(shift[pair.regions[r]].mean(0) @ offset / (offset @ offset)) for r in (foot, partner)]
    return weights, distances, moved


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run-dir", default="runs/small", help="run folder holding last.pt (default runs/small)")
    p.add_argument("--pairs", type=int, default=16, help="pairs (default 16)")
    p.add_argument("--split", default="s2", choices=["train", "s1", "s2"], help="split (default s2)")
    p.add_argument("--seed", type=int, default=7, help="pair seed (default 7)")
    p.add_argument("--legs", metavar="NAMES", help="comma-separated identities: controlled leg edits instead")
    p.add_argument("--attention", action="store_true",
                   help="with --legs: also the forward decoder's attention on a dragged hind foot, and how far "
                        "that foot and its pinned partner move")
    args = p.parse_args(argv)
    names = args.legs.split(",") if args.legs else []
    from synthquad.identity import catalogue  # noqa: E402  (tools/ is on the path through train)
    known = [spec.name for spec in catalogue()]
    unknown = [n for n in names if n not in known]
    if unknown:
        raise SystemExit(f"--legs: unknown identities {unknown} (e.g. {known[0]})")
    if args.attention and not args.legs:
        raise SystemExit("--attention needs --legs")
    torch.set_num_threads(1)
    model, cfg, state = load(args.run_dir)
    tcfg = dict(cfg["train"], n_handle_queries=0)
    n_cloud = cfg["model"]["encoder_kwargs"]["npoints_per_layer"][0]
    datasets = {s: open_dataset(s, tcfg) for s in {"train", args.split}}
    calibrate_batchnorm(model, calibration_batch(tcfg, n_cloud, datasets["train"]))
    model.eval()
    if args.legs:
        print(f"{args.run_dir} step {state['step']} (stage {state['stage']}): leg edits of the rest pose on "
              f"{', '.join(names)}, release handles, handle-vertex l2 x1e-3")
        print(f"{'':24} {'forward':>8} {'e2e':>8} {'none':>8}")
        for label, fwd, e2e, none in leg_edit_table(model, datasets["train"], names, tcfg, n_cloud):
            print(f"{label:24} {fwd:8.2f} {e2e:8.2f} {none:8.2f}")
        if args.attention:
            print("forward decoder on the back-left-foot vertices, one hind foot back 30: mean softmax weight of "
                  "each token (anchors nearest first, then the global token) and the anchors' mean distance; "
                  "then the share of the dragged foot's offset that it and its partner move")
            for name in names:
                weights, distances, moved = decoder_attention(model, datasets["train"], name, tcfg, n_cloud)
                print(f"{name:12} weights {' '.join(f'{w:.3f}' for w in weights[:-1])} | {weights[-1]:.3f}")
                print(f"{'':12} distance {' '.join(f'{d:.3f}' for d in distances)}")
                print(f"{'':12} moves: one back {moved['one hind foot back 30'][0]:.2f}, partner "
                      f"{moved['one hind foot back 30'][1]:.2f}; both back {moved['both hind feet back 30'][0]:.2f}, "
                      f"{moved['both hind feet back 30'][1]:.2f}")
        return
    rng = np.random.default_rng(args.seed)
    errors = []
    for _ in range(args.pairs):
        pair = datasets[args.split].sample_pair(rng)
        example = make_example(pair, rng, tcfg, n_cloud, release_handles(pair.regions))
        errors.append(pair_errors(model, pair, example))
    mean = np.mean(errors, axis=0) * 1e3
    print(f"{args.run_dir} step {state['step']} (stage {state['stage']}): {args.split}, {args.pairs} pairs "
          f"(seed {args.seed}), release handles, vertex l2 x1e-3")
    print(f"{'':14} {'handles':>8} {'free':>8}")
    for name, (h, f) in zip(ROWS, mean):
        print(f"{name:14} {h:8.3f} {f:8.3f}")


if __name__ == "__main__":
    main()
