#!/usr/bin/env python3
"""Choose the ARAP refinement's lambda and iteration count on synthquad's val split (issue 16).

On the val split only (tools/synthquad split_parts: half the pairs seen identities x training motions, half
new identities x all motions; no S1 or S2 pair), with tools/evaluate.py's pairs, handles (release and free),
cache and metrics, this runs the network once per pair and handle set (`nsdp deform --refine none`, also the
table's network row), then refines that output for every (lambda, N) of the grid

  nsdp deform --model M --prediction <network output> --lambda L --iterations N

(= `nsdp deform --refine arap --lambda L --iterations N`, without rerunning the networks), plus the baseline
`nsdp deform --method arap --iterations A` (A = --arap-iterations, default 50), and prints a table of mean
l2 / CD / FNC per (lambda, N) and handle set, then the pick.

Rule. For a candidate c and handle set h, l2_c(h), CD_c(h), FNC_c(h) are the means over the val pairs on which
both c and ARAP succeeded, and l2_A(h), CD_A(h), FNC_A(h) ARAP's over the same pairs. The score is

  score(c) = mean over h in {release, free} of  l2_c(h) / l2_A(h) + CD_c(h) / CD_A(h)

(2.0 = ARAP's own; lower is better). c is eligible when FNC_c(h) >= FNC_A(h) - 1 point (0.01) for every h.
The pick is the eligible candidate with the lowest score; a tie goes to the earlier one in grid order (smaller
lambda, then fewer iterations). If no candidate is eligible, the lowest score is printed with a warning and
the exit status is 3. The last line of stdout is the pick as JSON: {"lambda": L, "iterations": N}.

Deterministic (fixed seeds, nsdp deform --seed 0 --threads 1); results are cached per pair under OUT (shared
with tools/evaluate.py), so a rerun or a wider grid only runs what is new. Progress goes to stderr, so it can
run in the background:

  nice -n 10 python tools/tune_refine.py > target/eval/tune_refine.out 2> /tmp/tune_refine.log &
  nice -n 10 python tools/tune_refine.py --pairs 10 --lambdas 0,1e-3 --iterations 5,20   # quick look

A refine job whose network output failed is counted failed (and its pair left out of that candidate's means).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import evaluate as E

DEFAULT_LAMBDAS = (0.0, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2)
DEFAULT_ITERATIONS = (5, 10, 20, 50)
SPLIT = "val"
EXIT_NO_ELIGIBLE = 3


def parse_list(p, option, text, kind):
    try:
        values = [kind(x) for x in text.split(",") if x.strip()]
    except ValueError:
        p.error(f"{option}: expected a comma list of numbers, got {text!r}")
    if not values or any(v < 0 for v in values) or len(set(values)) != len(values):
        p.error(f"{option}: expected distinct non-negative numbers, got {text!r}")
    return sorted(values)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    E.add_pair_args(p, 60)
    p.add_argument("--lambdas", default=",".join(E.number_text(x) for x in DEFAULT_LAMBDAS),
                   help="comma list of lambda values (default %(default)s)")
    p.add_argument("--iterations", default=",".join(str(n) for n in DEFAULT_ITERATIONS),
                   help="comma list of refinement iteration counts (default %(default)s)")
    args = p.parse_args(argv)
    args.lambdas = parse_list(p, "--lambdas", args.lambdas, float)
    args.iterations = parse_list(p, "--iterations", args.iterations, int)
    E.check_args(p, args, network=True)
    return args


# ----------------------------------------------------------------------------------------------------------
# the rule (pure)

def paired_means(results, reference):
    """Means (evaluate.mean_metrics) of `results` and of `reference` (both {pair index: result}) over the pairs
    where both succeeded, and how many of `results` failed: (mine, reference's, failed)."""
    ok = lambda r: r is not None and "error" not in r
    common = sorted(i for i, r in results.items() if ok(r) and ok(reference.get(i)))
    failed = sum(1 for r in results.values() if not ok(r))
    return (E.mean_metrics([results[i] for i in common]), E.mean_metrics([reference[i] for i in common]), failed)


def candidate_score(means, arap):
    """`means`, `arap`: {handle set: {"l2", "cd", "fnc"}} over the same pairs. Returns {"score": mean over
    the handle sets of l2/l2_arap + CD/CD_arap, "fnc_ok": FNC within 1 point of ARAP's in every handle set,
    "fnc_margin": the smallest FNC - FNC_arap (fraction, not points)}."""
    hsets = sorted(means)
    score = sum(means[h]["l2"] / arap[h]["l2"] + means[h]["cd"] / arap[h]["cd"] for h in hsets) / len(hsets)
    margin = min(means[h]["fnc"] - arap[h]["fnc"] for h in hsets)
    return {"score": float(score), "fnc_ok": all(E.fnc_within(means[h]["fnc"], arap[h]["fnc"]) for h in hsets),
            "fnc_margin": float(margin)}


def pick(candidates):
    """The eligible candidate (fnc_ok) with the lowest score, the first in list order on a tie; when none is
    eligible, the lowest score of all. Returns (candidate, rule met)."""
    if not candidates:
        raise ValueError("no candidate to pick from")
    eligible = [c for c in candidates if c["fnc_ok"]]
    pool = eligible or candidates
    best = min(range(len(pool)), key=lambda k: (pool[k]["score"], k))
    return pool[best], bool(eligible)


def choice_json(candidate):
    return json.dumps({"lambda": float(candidate["lambda"]), "iterations": int(candidate["iterations"])})


def format_tune_table(rows, chosen=None):
    """rows: {"name", "lambda", "iterations", "means": {hset: metrics}, "score", "fnc_ok", "failed"}; the
    baselines carry lambda = iterations = None."""
    head = "| λ | iterations | " + " | ".join(f"{h} l2 ×10⁻³ | {h} CD ×10⁻² | {h} FNC %" for h in E.HANDLE_SETS)
    lines = [head + " | score | FNC ≥ ARAP − 1 | pairs |",
             "| --- | ---: | " + " | ".join("---: | ---: | ---:" for _ in E.HANDLE_SETS) + " | ---: | --- | ---: |"]
    for r in rows:
        if r.get("lambda") is None:
            first = f"| {r['name']} | – | "
        else:
            first = f"| {E.number_text(r['lambda'])} | {r['iterations']} | "
        cells = []
        for h in E.HANDLE_SETS:
            m = r["means"].get(h, {})
            cells += [E.fmt(m.get("l2"), 1e3, 3), E.fmt(m.get("cd"), 1e2, 3), E.fmt(m.get("fnc"), 1e2, 2)]
        mark = " ← pick" if chosen is not None and r is chosen else ""
        pairs = min((r["means"][h]["pairs"] for h in r["means"]), default=0)
        pairs_text = f"{pairs}" + (f" ({r['failed']} failed)" if r.get("failed") else "")
        lines.append(first + " | ".join(cells) + f" | {r['score']:.4f}{mark} | {'yes' if r['fnc_ok'] else 'no'} | "
                     f"{pairs_text} |")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------------------

def by_pair(jobs, results, hset):
    return {j["index"]: r for j, r in zip(jobs, results) if j["handles"] == hset}


def summarise(name, jobs, results, arap_jobs, arap_results, lam=None, iterations=None):
    means, arap, failed = {}, {}, 0
    for h in E.HANDLE_SETS:
        means[h], arap[h], f = paired_means(by_pair(jobs, results, h), by_pair(arap_jobs, arap_results, h))
        failed += f
    if any(means[h]["pairs"] == 0 for h in E.HANDLE_SETS):
        return {"name": name, "lambda": lam, "iterations": iterations, "means": means, "score": float("inf"),
                "fnc_ok": False, "fnc_margin": float("-inf"), "failed": failed}
    return {"name": name, "lambda": lam, "iterations": iterations, "means": means, "failed": failed,
            **candidate_score(means, arap)}


def main(argv=None):
    args = parse_args(argv)
    t0 = time.time()
    cache = E.pair_cache(args)
    nsdp, version = E.install_nsdp(args.nsdp, args.out)
    tag, facts = E.model_context(args.model)
    cases, ds = E.prepare_split(SPLIT, args, cache)
    print(f"{len(cases)} val pairs ready under {cache} ({time.time() - t0:.0f} s); {version}; model "
          f"{facts['model']} (nsdp.refine: {facts['refine']})", file=sys.stderr, flush=True)

    settings = {"nsdp": nsdp, "model": str(args.model), "model_tag": tag, "arap_iterations": args.arap_iterations,
                "refine_lambda": None, "refine_iterations": None, "recompute": args.recompute}
    groups = [("network", None, None, E.make_jobs(cases, ["model"], settings)),
              ("arap", None, None, E.make_jobs(cases, ["arap"], settings))]
    for lam in args.lambdas:
        for n in args.iterations:
            jobs = E.make_jobs(cases, ["refine"], {**settings, "refine_lambda": lam, "refine_iterations": n})
            # the model jobs make_jobs adds are the network group's; run_jobs runs refine after them
            groups.append(("refine", lam, n, [j for j in jobs if j["method"] == "refine"]))
    flat = [job for *_, jobs in groups for job in jobs]
    print(f"{len(flat)} jobs: {len(args.lambdas)} × {len(args.iterations)} grid points + network + ARAP, "
          f"{len(cases)} pairs × {len(E.HANDLE_SETS)} handle sets", file=sys.stderr, flush=True)
    results = E.run_jobs(flat, args.jobs)
    per_group, k = [], 0
    for *_, jobs in groups:
        per_group.append(results[k:k + len(jobs)])
        k += len(jobs)

    arap_jobs, arap_results = groups[1][3], per_group[1]
    rows = [summarise("network (--refine none)", groups[0][3], per_group[0], arap_jobs, arap_results),
            summarise(f"ARAP (nsdp, {args.arap_iterations} iterations)", arap_jobs, arap_results,
                      arap_jobs, arap_results)]
    candidates = [summarise("refine", jobs, res, arap_jobs, arap_results, lam, n)
                  for (_, lam, n, jobs), res in zip(groups[2:], per_group[2:])]
    chosen, met = pick(candidates)
    failures = [r["error"] for r in results if "error" in r]

    lines = [f"Refinement grid on synthquad val: {len(cases)} pairs (pair seed {args.seed}), release and free "
             f"handles, model {facts['model']} (sha256 {facts['model_sha'][:12]}, nsdp.refine: {facts['refine']}), "
             f"{version}.", "",
             format_tune_table(rows + candidates, chosen), "",
             "score = mean over the handle sets of l2/l2_ARAP + CD/CD_ARAP (ARAP = 2); eligible: FNC at most "
             "1 point under ARAP's in both handle sets.",
             f"pick: λ = {E.number_text(chosen['lambda'])}, {chosen['iterations']} iterations (score "
             f"{chosen['score']:.4f}, FNC margin {chosen['fnc_margin'] * 100:+.2f} points)"
             + ("" if met else " -- WARNING: no candidate keeps FNC within 1 point of ARAP's; lowest score shown")]
    if failures:
        lines.append(f"failed runs: {len(failures)}, first: {failures[0]}")
    text = "\n".join(lines)
    E.atomic_write(Path(args.out) / "tune_refine.md", text + "\n")
    E.atomic_write(Path(args.out) / "tune_refine.json",
                   json.dumps({"rows": rows, "candidates": candidates, "pick": json.loads(choice_json(chosen)),
                               "rule_met": met, "failures": failures}, indent=1))
    print(text)
    print(choice_json(chosen))
    print(f"written {Path(args.out) / 'tune_refine.md'} ({time.time() - t0:.0f} s)", file=sys.stderr)
    if not met:
        return EXIT_NO_ELIGIBLE
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
