#!/usr/bin/env python3
"""Apply an export rule of docs/MODEL.md: a candidate model against the default, on val and val-real only.

  python3 tools/export_rule.py --run-dir runs/real-a256-ncc --nsdp target/rule2/nsdp-bin --out target/rule2/eval \\
      --work target/rule4 --network-fnc

The candidate is the run's best.pt (or `--export-from last`), exported by `tools/train.py --export` and given the
default's refinement settings by `tools/set_refine.py` — or a model file given as `--candidate`. Both models are
evaluated by `tools/evaluate.py` (`--methods model,refine`, the same binary, pairs and settings; results already
under `--out` are reused), and the rule's conditions are checked from the two tables:

  (a) val-real: the refined l2, mean of the two handle sets, lower than the default's;
  (b) val: the refined l2, mean of the two handle sets, at most --val-ratio (1.02) x the default's;
  (c) no refined FNC more than --fnc-drop (0.1 point) under the default's, in any of the four split x handle cells;
  (d) with --network-fnc: the network alone's FNC on val-real, mean of the two handle sets, higher than the default's.

It prints each condition with its numbers and "replace" or "keep the default"; it writes no model into models/
and reads no test split (S1/S2 are read once, by hand, for the model kept). Exit status 0 either way; 1 when a
step fails.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

TOOLS = Path(__file__).resolve().parent
SPLITS = ("val", "val-real")
HANDLES = ("release", "free")


def cells(table):
    """{(split, handles, method): row} of an evaluate.py table.json."""
    return {(r["split"], r["handles"], r["method"]): r for r in table["rows"]}


def mean(rows, split, method, key):
    return sum(rows[(split, h, method)][key] for h in HANDLES) / len(HANDLES)


def verdict(default, candidate, val_ratio=1.02, fnc_drop=0.001, network_fnc=False):
    """The rule's conditions from two models' rows (`cells` of val and val-real together): a list of
    (label, holds, text) and whether the candidate replaces the default (every condition holds)."""
    checks = []
    d, c = mean(default, "val-real", "refine", "l2"), mean(candidate, "val-real", "refine", "l2")
    checks.append(("(a) val-real refined l2", c < d, f"{c * 1e3:.3f} against {d * 1e3:.3f} ({c / d - 1:+.1%})"))
    d, c = mean(default, "val", "refine", "l2"), mean(candidate, "val", "refine", "l2")
    checks.append(("(b) val refined l2", c <= val_ratio * d, f"{c * 1e3:.3f} against {d * 1e3:.3f} ({c / d:.3f}x, "
                                                          f"at most {val_ratio:g}x)"))
    drops = {(s, h): candidate[(s, h, "refine")]["fnc"] - default[(s, h, "refine")]["fnc"]
             for s in SPLITS for h in HANDLES}
    checks.append(("(c) refined FNC", all(v >= -fnc_drop - 1e-12 for v in drops.values()),
                   ", ".join(f"{s} {h} {v * 100:+.2f}" for (s, h), v in drops.items())
                   + f" points (at most {fnc_drop * 100:g} under)"))
    if network_fnc:
        d, c = mean(default, "val-real", "model", "fnc"), mean(candidate, "val-real", "model", "fnc")
        checks.append(("(d) val-real network FNC", c > d, f"{c * 100:.2f} against {d * 100:.2f} ({(c - d) * 100:+.2f})"))
    return checks, all(ok for _, ok, _ in checks)


def run(cmd):
    print("$ " + " ".join(str(a) for a in cmd), flush=True)
    done = subprocess.run([str(a) for a in cmd])
    if done.returncode:
        raise SystemExit(f"export_rule: {cmd[1] if len(cmd) > 1 else cmd[0]} failed (exit {done.returncode})")


def evaluate(args, model, split, pairs):
    """The rows of one model on one split (evaluate.py rewrites OUT/table.json per call: read at once)."""
    run([sys.executable, TOOLS / "evaluate.py", "--splits", split, "--pairs", pairs, "--methods", "model,refine",
         "--refine-lambda", args.refine_lambda, "--refine-iterations", args.refine_iterations, "--energy",
         args.energy, "--jobs", args.jobs, "--nsdp", args.nsdp, "--model", model, "--out", args.out])
    return cells(json.loads((Path(args.out) / "table.json").read_text()))


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--run-dir", help="a training run: its best.pt (or --export-from last) is the candidate")
    which.add_argument("--candidate", help="a model file (.safetensors) as the candidate, used as it is")
    p.add_argument("--export-from", choices=["best", "last"], default="best")
    p.add_argument("--work", default="target/export-rule", help="where the exported candidate is written")
    p.add_argument("--default", default="models/default.safetensors", help="the model in place (default: %(default)s)")
    p.add_argument("--nsdp", default="target/release/nsdp", help="the nsdp binary for both models")
    p.add_argument("--out", default="target/export-rule/eval", help="evaluate.py's --out (results reused)")
    p.add_argument("--val-pairs", type=int, default=40)
    p.add_argument("--val-real-pairs", type=int, default=60)
    p.add_argument("--refine-lambda", default="0.0001")
    p.add_argument("--refine-iterations", default="20")
    p.add_argument("--energy", default="spokes")
    p.add_argument("--jobs", default="2")
    p.add_argument("--val-ratio", type=float, default=1.02, help="(b)'s bound on val (default %(default)s)")
    p.add_argument("--fnc-drop", type=float, default=0.001, help="(c)'s largest FNC drop, a fraction (0.001 = 0.1 point)")
    p.add_argument("--network-fnc", action="store_true", help="add (d): a higher network FNC on val-real")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    if args.candidate:
        candidate = Path(args.candidate)
    else:
        candidate = Path(args.work) / "candidate.safetensors"
        candidate.parent.mkdir(parents=True, exist_ok=True)
        run([sys.executable, TOOLS / "train.py", "--run-dir", args.run_dir, "--export", candidate,
             "--export-from", args.export_from])
        run([sys.executable, TOOLS / "set_refine.py", candidate, "--lambda", args.refine_lambda, "--iterations",
             args.refine_iterations, "--energy", args.energy])
    rows = {}
    for name, model in (("default", args.default), ("candidate", candidate)):
        rows[name] = {**evaluate(args, model, "val", args.val_pairs),
                      **evaluate(args, model, "val-real", args.val_real_pairs)}
    checks, replace = verdict(rows["default"], rows["candidate"], args.val_ratio, args.fnc_drop, args.network_fnc)
    print(f"\n{candidate} against {args.default}:")
    for label, ok, text in checks:
        print(f"  {label}: {text}: {'holds' if ok else 'FAILS'}")
    print("replace the default" if replace else "keep the default")
    return 0


if __name__ == "__main__":
    sys.exit(main())
