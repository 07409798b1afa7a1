#!/usr/bin/env python3
"""Compare the train losses of two training logs step by step (issue 19: does a fresh run of the recipe
reproduce the committed log?).

  python3 tools/train.py --recipe tools/train_config/default-recipe.yaml --run-dir /tmp/fresh --max-steps 300
  python3 tools/compare_logs.py runs/small/log.jsonl /tmp/fresh/log.jsonl --steps 300

Each log's train records are means over `log_every` steps; where a log repeats a step (a resume redid it),
the later record counts. Prints, per record, both losses and their relative difference, then the largest and
the median relative difference and the relative difference of the mean loss per window of --window steps.
Exit status 1 if a step is in one log only.
"""

import argparse
import json
import statistics
import sys
from pathlib import Path


def train_losses(path, steps, after=0):
    """{step: record} of the train records after `after` up to `steps` (a repeated step: its last record)."""
    out = {}
    for line in Path(path).read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            if r["kind"] == "train" and after < r["step"] <= steps:
                out[r["step"]] = r
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("reference", help="the committed log (e.g. runs/small/log.jsonl)")
    p.add_argument("fresh", help="the fresh run's log")
    p.add_argument("--steps", type=int, default=300, help="compare up to this step")
    p.add_argument("--after", type=int, default=0, help="compare only steps after this one (a resume's)")
    p.add_argument("--window", type=int, default=100, help="steps per window of mean losses")
    p.add_argument("--key", default="loss", help="the record key to compare (loss, backward_surface, ...)")
    args = p.parse_args(argv)
    ref = train_losses(args.reference, args.steps, args.after)
    new = train_losses(args.fresh, args.steps, args.after)
    if set(ref) != set(new):
        print(f"steps only in {args.reference}: {sorted(set(ref) - set(new))[:10]}; only in {args.fresh}: "
              f"{sorted(set(new) - set(ref))[:10]}")
        return 1
    rel = {}
    print(f"| step | {args.key} (reference) | {args.key} (fresh) | relative difference |")
    print("| ---: | ---: | ---: | ---: |")
    for step in sorted(ref):
        a, b = ref[step][args.key], new[step][args.key]
        rel[step] = (b - a) / a
        print(f"| {step} | {a:.6f} | {b:.6f} | {rel[step]:+.2e} |")
    identical = sum(ref[s][args.key] == new[s][args.key] for s in ref)
    print(f"\n{len(ref)} records to step {max(ref)}: {identical} bit-identical; relative difference largest "
          f"{max(abs(v) for v in rel.values()):.2e}, median {statistics.median(abs(v) for v in rel.values()):.2e}")
    for lo in range(args.after, max(ref), args.window):
        steps = [s for s in ref if lo < s <= lo + args.window]
        if steps:
            ma = statistics.fmean(ref[s][args.key] for s in steps)
            mb = statistics.fmean(new[s][args.key] for s in steps)
            print(f"steps {lo + 1}-{max(steps)}: mean {ma:.6f} (reference) / {mb:.6f} (fresh), "
                  f"relative difference {(mb - ma) / ma:+.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
