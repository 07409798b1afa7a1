"""Command line: build the identity cache, export a split as OBJ sequences, write examples/, preview."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from .dataset import SPLITS, Dataset
from .identity import GENERATOR_VERSION
from nsdp_mesh.obj import write_obj


def cmd_build(args) -> None:
    start = time.time()
    for split in args.splits:
        ds = Dataset(split, root=args.root, seed=args.seed)
        print(f"{split}: {len(ds.identities)} identities x {len(ds.motions)} motion families "
              f"({', '.join(ds.motions)})", flush=True)
    print(f"cache ready under {Path(args.root) / f'seed{args.seed}-v{GENERATOR_VERSION}'} "
          f"({time.time() - start:.0f} s)")


def cmd_export(args) -> None:
    """One folder per sequence (frame_000.obj ... with identical connectivity) plus manifest.json."""
    ds = Dataset(args.split, root=args.root, seed=args.catalogue_seed, lazy=True)
    if args.identities:
        unknown = set(args.identities) - set(ds.identities)
        if unknown:
            sys.exit(f"synthquad export: {sorted(unknown)} not in split {args.split}")
        ds.identities = list(args.identities)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sequences = []
    for i in range(args.sequences):
        rng = np.random.default_rng([args.seed, i])
        motion = ds.motions[i % len(ds.motions)]        # balanced over families, random identity
        seq = ds.sample_sequence(rng, motion=motion)
        ident = seq.identity
        folder = f"{i:04d}_{ident.name}_{motion}"
        (out / folder).mkdir(exist_ok=True)
        if args.times == "random":   # independent uniform times, as sample_pair draws them
            times = rng.uniform(0.0, 1.0, size=args.frames)
        else:
            times = np.linspace(0.0, 1.0, args.frames)
        for f, t in enumerate(times):
            verts = seq.world(t) if args.space == "mesh" else seq.model(t)
            write_obj(out / folder / f"frame_{f:03d}.obj", verts, ident.faces)
        write_obj(out / folder / "canonical.obj",
                  ident.verts if args.space == "mesh" else ds.canonical(ident.name), ident.faces)
        sequences.append({"folder": folder, "identity": ident.name, "body_type": ident.body_type,
                          "motion": motion, "frames": args.frames, "times": [float(t) for t in times],
                          "seed": [args.seed, i], "vertices": len(ident.verts), "faces": len(ident.faces),
                          "scale": ident.scale, "params": seq.params})
        print(f"[{i + 1}/{args.sequences}] {folder}", file=sys.stderr, flush=True)
    manifest = {"generator": "synthquad", "generator_version": GENERATOR_VERSION, "split": args.split,
                "catalogue_seed": args.catalogue_seed, "seed": args.seed, "space": args.space,
                "space_note": ("model space (SPEC 4): centroid removed per frame, scale 0.35/sigma_1 of the "
                               "identity's rest pose" if args.space == "model" else "world metres, z up, head -y"),
                "command": " ".join(["python -m synthquad"] + sys.argv[1:]), "sequences": sequences}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    print(f"wrote {len(sequences)} sequences to {out}")


def cmd_examples(args) -> None:
    from .examples import make_examples
    for path in make_examples(args.root, args.out, seed=args.seed):
        print(f"wrote {path}")


def cmd_preview(args) -> None:
    from .preview import contact_sheet
    ds = Dataset(args.split, root=args.root, seed=args.catalogue_seed, lazy=True)
    print(f"wrote {contact_sheet(ds, args.identity, args.out, t=args.time, seed=args.seed)}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m synthquad", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build", help="build and cache every identity (progress on stderr)")
    b.add_argument("--root", default="data/synthquad", help="cache folder (default data/synthquad)")
    b.add_argument("--seed", type=int, default=0, help="catalogue seed (default 0)")
    b.add_argument("--splits", nargs="+", default=["train", "s2"], choices=SPLITS,
                   help="splits whose identities to build (train covers s1; val = train's plus 10 new)")
    b.set_defaults(func=cmd_build)
    e = sub.add_parser("export", help="write a split as OBJ sequences plus manifest.json")
    e.add_argument("--split", required=True, choices=SPLITS)
    e.add_argument("--out", required=True, help="output folder")
    e.add_argument("--sequences", type=int, default=20, help="number of sequences (default 20)")
    e.add_argument("--frames", type=int, default=10, help="frames per sequence, evenly spaced (default 10)")
    e.add_argument("--seed", type=int, default=0, help="seed of the sequences (default 0)")
    e.add_argument("--catalogue-seed", type=int, default=0, help="seed of the identities (default 0, as training)")
    e.add_argument("--root", default="data/synthquad", help="identity cache folder")
    e.add_argument("--times", choices=["even", "random"], default="even",
                   help="even: frames at linspace(0, 1, F) (default); random: F independent uniform times, "
                        "in drawing order (with --frames 2: source/target pairs as sample_pair draws them)")
    e.add_argument("--identities", nargs="+", help="restrict to these identities of the split")
    e.add_argument("--space", choices=["model", "mesh"], default="model",
                   help="model: SPEC 4 model space as in training (default); mesh: world metres with root motion")
    e.set_defaults(func=cmd_export)
    x = sub.add_parser("examples", help="write the repository's examples/ (S2 fox + handle files)")
    x.add_argument("--out", default="examples")
    x.add_argument("--root", default="data/synthquad")
    x.add_argument("--seed", type=int, default=0)
    x.set_defaults(func=cmd_examples)
    v = sub.add_parser("preview", help="PNG contact sheet: one identity in every motion family of a split")
    v.add_argument("--identity", required=True, help="e.g. fox_05")
    v.add_argument("--split", default="s2", choices=SPLITS, help="whose motion families to show (default s2)")
    v.add_argument("--out", required=True, help="output .png")
    v.add_argument("--time", type=float, default=0.6, help="normalised time of the frames (default 0.6)")
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--catalogue-seed", type=int, default=0)
    v.add_argument("--root", default="data/synthquad")
    v.set_defaults(func=cmd_preview)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
