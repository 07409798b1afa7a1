#!/usr/bin/env python3
"""Print the criterion medians of the nsdp benches as a Markdown table.

  PYTHONPATH=tools python3 benches/criterion_medians.py [--criterion target/criterion] [--targets BENCH_VS_TORCH.json]

Reads `<group>/<bench>/<param>/new/estimates.json` (the last `cargo bench` run) and prints, per benchmark,
the median time and its 95 % confidence interval, the FLOPs the bench does (counted from the workload's
configuration by tools/bench_vs_torch.py) and the rate; for the decoder also queries per second. With --targets, also the issue-5 targets, from these medians and the JSON of
tools/bench_vs_torch.py --json. Deterministic: no randomness involved.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WORKLOAD = ROOT / "target" / "bench-workload"


def bench_flops(bench: str) -> int | None:
    """FLOPs of one iteration of `bench` on the workload (see the bench sources for what each one runs)."""
    from bench_vs_torch import decoder_flops, deformation_flops, encoder_flops
    from nsdp_ref.config import Config
    info = json.loads((WORKLOAD / "workload.json").read_text())
    cfg = Config.from_json(json.dumps(info["config"]))
    n, handles, samples = info["vertices"], info["handle_vertices"], cfg.encoder.npoints_per_layer[0]
    per_encoding = decoder_flops(cfg, 0)["per_encoding"]
    group, name, param = bench.split("/")
    if group == "decoder":  # against a cached encoding: per-query work only
        return sum(decoder_flops(cfg, int(param)).values()) - per_encoding
    if group == "encoder":  # TdNet::encode also precomputes the decoder's per-encoding constants
        return sum(encoder_flops(cfg, n, deform=name.startswith("forward")).values()) + per_encoding
    vertices = deformation_flops(cfg, n, [n], n, n)
    sampled = deformation_flops(cfg, samples, [samples, n], samples + handles, n)
    parts = {"whole_vertices": vertices, "whole_samples": sampled, "redeform_vertices": vertices,
             "redeform_samples": sampled}.get(name)
    if parts is None:
        return None
    if name.startswith("redeform"):
        return parts["forward.encoder"] + parts["forward.decoder"]
    return parts["total"]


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


def medians(criterion: Path) -> dict[str, float]:
    return {bench: m["point_estimate"] / 1e9 for bench, m, _ in rows(criterion)}


def targets(med: dict[str, float], vs_torch: dict) -> list[str]:
    """Issue 5's targets, each with the measured value and met / not met."""
    from statistics import median
    runs = vs_torch["runs"]
    out = ["| target | measured | met |", "| --- | --- | --- |"]

    def row(name, value, ok):
        out.append(f"| {name} | {value} | {'yes' if ok else '**no**'} |")

    for mode in ("vertices", "samples"):
        if "2" not in runs or mode not in runs["2"]:
            continue
        e = runs["2"][mode]
        speedup = median(e["torch_s"]) / median(e["nsdp_engine_s"])
        row(f"whole deformation ≥ 10× faster than PyTorch at 2 threads ({mode})", f"{speedup:.1f}×", speedup >= 10)
        share = vs_torch["flops"][mode]["total"] / median(e["nsdp_engine_s"]) / 1e9 / runs["2"]["matmul_gflops"]["best"]
        row(f"≥ 50 % of the matmul peak at 2 threads ({mode})", f"{100 * share:.1f} %", share >= 0.5)
    q = med.get("decoder/threads1/4096")
    if q:
        row("decoder ≥ 20,000 queries/s per core (4,096 queries, 1 thread)", f"{4096 / q:,.0f} queries/s", 4096 / q >= 20000)
    for mode in ("vertices", "samples"):
        if "1" in runs and "2" in runs and mode in runs["1"]:
            s = median(runs["1"][mode]["nsdp_engine_s"]) / median(runs["2"][mode]["nsdp_engine_s"])
            row(f"2 threads ≥ 1.8× faster than 1 (bench_vs_torch, nsdp engine, {mode})", f"{s:.2f}×", s >= 1.8)
        a, b = med.get(f"deform/whole_{mode}/threads1"), med.get(f"deform/whole_{mode}/threads2")
        if a and b:
            row(f"2 threads ≥ 1.8× faster than 1 (criterion whole_{mode})", f"{a / b:.2f}×", a / b >= 1.8)
    for mode in ("vertices", "samples"):
        for t in (1, 2):
            a, b = med.get(f"deform/whole_{mode}/threads{t}"), med.get(f"deform/redeform_{mode}/threads{t}")
            if a and b:
                row(f"re-deformation ≥ 1.8× faster than the first ({mode}, {t} thread{'s' if t > 1 else ''})",
                    f"{a / b:.2f}×", a / b >= 1.8)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--criterion", default=str(ROOT / "target" / "criterion"), help="criterion output folder")
    p.add_argument("--targets", help="JSON of tools/bench_vs_torch.py --json: also print the issue-5 targets")
    args = p.parse_args(argv)
    found = list(rows(Path(args.criterion)))
    if not found:
        print(f"no criterion results under {args.criterion}: run cargo bench first", file=sys.stderr)
        return 2
    peaks = {}
    if args.targets:
        runs = json.loads(Path(args.targets).read_text())["runs"]
        peaks = {int(t): run["matmul_gflops"]["best"] for t, run in runs.items()}
    print("| benchmark | median | 95 % CI of the median | GFLOP | GFLOP/s | % of matmul peak | throughput |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for bench, median, throughput in found:
        t = median["point_estimate"] / 1e9
        ci = median["confidence_interval"]
        extra = ""
        if throughput and "Elements" in throughput:
            n = throughput["Elements"]
            extra = f"{n / t:,.0f} queries/s"
        flops = bench_flops(bench)
        rate = f"{flops / t / 1e9:.1f}" if flops else ""
        threads = int(next(p for p in bench.split("/") if p.startswith("threads"))[7:])
        share = f"{100 * flops / t / 1e9 / peaks[threads]:.1f} %" if flops and threads in peaks else ""
        print(f"| {bench} | {fmt(t)} | {fmt(ci['lower_bound'] / 1e9)} – {fmt(ci['upper_bound'] / 1e9)} | "
              f"{flops / 1e9:.3f} | {rate} | {share} | {extra} |")
    if args.targets:
        print()
        print("\n".join(targets(medians(Path(args.criterion)), json.loads(Path(args.targets).read_text()))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
