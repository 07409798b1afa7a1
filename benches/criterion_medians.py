#!/usr/bin/env python3
"""Print the criterion medians of the nsdp benches as a Markdown table.

  benches/criterion_medians.py [--criterion target/criterion]

Reads `<group>/<bench>/<param>/new/estimates.json` (the last `cargo bench` run) and prints, per benchmark,
the median time and its 95 % confidence interval; for the decoder also queries per second (and per core at
1 thread). Deterministic: no randomness involved.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def fmt(seconds: float) -> str:
    if seconds < 1e-3:
        return f"{seconds * 1e6:.1f} µs"
    return f"{seconds * 1e3:.1f} ms" if seconds < 1 else f"{seconds:.3f} s"


def natural(name: str):
    return [int(part) if part.isdigit() else part for part in name.replace("threads", "threads/").split("/")]


def rows(criterion: Path):
    found = sorted(criterion.glob("*/**/new/estimates.json"), key=lambda e: natural(e.parent.parent.as_posix()))
    for est in found:
        bench = est.parent.parent.relative_to(criterion).as_posix()
        if not bench.split("/")[0] in ("decoder", "encoder", "deform"):
            continue
        median = json.loads(est.read_text())["median"]
        bench_json = json.loads((est.parent / "benchmark.json").read_text())
        yield bench, median, bench_json.get("throughput")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--criterion", default=str(ROOT / "target" / "criterion"), help="criterion output folder")
    args = p.parse_args(argv)
    found = list(rows(Path(args.criterion)))
    if not found:
        print(f"no criterion results under {args.criterion}: run cargo bench first", file=sys.stderr)
        return 2
    print("| benchmark | median | 95 % CI of the median | throughput |")
    print("| --- | ---: | ---: | ---: |")
    for bench, median, throughput in found:
        t = median["point_estimate"] / 1e9
        ci = median["confidence_interval"]
        extra = ""
        if throughput and "Elements" in throughput:
            n = throughput["Elements"]
            extra = f"{n / t:,.0f} queries/s"
        print(f"| {bench} | {fmt(t)} | {fmt(ci['lower_bound'] / 1e9)} – {fmt(ci['upper_bound'] / 1e9)} | {extra} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
