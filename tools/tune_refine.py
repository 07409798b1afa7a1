#!/usr/bin/env python3
"""Choose the ARAP refinement's energy, lambda and iteration count on val and val-real together (issues 16, 25).

On the splits for choosing (--splits, default val,val-real: synthquad's val, tools/synthquad split_parts, and
the real animals held out of training, tools/realanimals; never S1 or S2, never an evaluation set of the
paper), with tools/evaluate.py's pairs, handles (release and free), cache and metrics, this runs the network
once per pair and handle set (`nsdp deform --refine none`, also the table's network row), then refines that
output for every (energy E, lambda L, N) of the grid

  nsdp deform --model M --prediction <network output> --energy E --lambda L --iterations N

(= `nsdp deform --refine arap --energy E --lambda L --iterations N`, without rerunning the networks), plus
the baseline `nsdp deform --method arap --iterations A --energy E` for every energy of the grid and for the
reference energy (A = --arap-iterations, default 50). It prints the candidates' table (mean l2 / CD / FNC per
cell = (split, handle set)), the pick, and the baselines' table with the better baseline energy.

Rule (written before any result of the energy grid was looked at). The reference R is ONE fixed baseline for
every candidate: nsdp's ARAP with the reference energy (--reference-energy, default spokes), so scores of
different energies are comparable. For a candidate c and a cell k, l2_c(k), CD_c(k), FNC_c(k) are the means
over the pairs of k on which both c and R succeeded, and l2_R(k), CD_R(k), FNC_R(k) R's over the same pairs.
The score is

  score(c) = mean over the cells k of  l2_c(k) / l2_R(k) + CD_c(k) / CD_R(k)

(2.0 = R's own; lower is better; every split weighs the same whatever its pair count). c is eligible when
FNC_c(k) >= FNC_R(k) - 1 point (0.01) in every cell. The pick is the eligible candidate with the lowest
score; a tie goes to the earlier one in grid order (--energies as given, then smaller lambda, then fewer
iterations). If no candidate is eligible, the lowest score is printed with a warning and the exit status is
3. The last line of stdout is the pick as JSON: {"energy": E, "lambda": L, "iterations": N}.

The better baseline (issue 25 item 5: the better energy for `nsdp deform --method arap` too) is chosen by the
same rule among the baselines ARAP(E) of the grid's energies, against the same R (R itself scores 2.0); its
table also shows the means over the cells of l2, CD and FNC.

Deterministic (fixed seeds, nsdp deform --seed 0 --threads 1); results are cached per pair under OUT (shared
with tools/evaluate.py), so a rerun or a wider grid only runs what is new. Progress goes to stderr, so it can
run in the background:

  nice -n 10 python tools/tune_refine.py --jobs 1 > target/eval/tune_refine.out 2> /tmp/tune_refine.log &
  nice -n 10 python tools/tune_refine.py --pairs 5 --lambdas 0,1e-3 --iterations 5,20   # quick look

--pairs is one count for every split or one per split (default 40,60: 40 val, 60 val-real). A refine job
whose network output failed is counted failed (and its pair left out of that candidate's means).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import evaluate as E

DEFAULT_LAMBDAS = (0.0, 1e-4, 5e-4, 2e-3)
DEFAULT_ITERATIONS = (10, 20, 50)
TUNE_SPLITS = ("val", "val-real")  # the splits for choosing; S1 / S2 are test splits
DEFAULT_PAIRS = {"val": 40, "val-real": 60}
REFERENCE_ENERGY = "spokes"
EXIT_NO_ELIGIBLE = 3


def parse_list(p, option, text, kind):
    try:
        values = [kind(x) for x in text.split(",") if x.strip()]
    except ValueError:
        p.error(f"{option}: expected a comma list of numbers, got {text!r}")
    if not values or any(v < 0 for v in values) or len(set(values)) != len(values):
        p.error(f"{option}: expected distinct non-negative numbers, got {text!r}")
    return sorted(values)


def split_pairs(p, text, splits):
    """{split: pair count} from --pairs: None (DEFAULT_PAIRS), one count for all splits, or one per split."""
    if text is None:
        return {s: DEFAULT_PAIRS[s] for s in splits}
    try:
        counts = [int(x) for x in text.split(",")]
    except ValueError:
        p.error(f"--pairs: expected a count or one count per split ({','.join(splits)}), got {text!r}")
    if len(counts) == 1:
        counts = counts * len(splits)
    if len(counts) != len(splits) or min(counts) < 1:
        p.error(f"--pairs: expected one positive count or one per split ({','.join(splits)}), got {text!r}")
    return dict(zip(splits, counts))


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    E.add_pair_args(p, None, "pairs: one count for every split or one per split (default "
                    + ",".join(str(DEFAULT_PAIRS[s]) for s in TUNE_SPLITS) + ")")
    p.add_argument("--splits", default=",".join(TUNE_SPLITS),
                   help=f"comma list of {', '.join(TUNE_SPLITS)} (default %(default)s)")
    p.add_argument("--energies", default=",".join(E.ENERGIES),
                   help=f"comma list of ARAP energies, {', '.join(E.ENERGIES)} (default %(default)s)")
    p.add_argument("--reference-energy", choices=E.ENERGIES, default=REFERENCE_ENERGY,
                   help="energy of the reference ARAP every score divides by (default %(default)s)")
    p.add_argument("--lambdas", default=",".join(E.number_text(x) for x in DEFAULT_LAMBDAS),
                   help="comma list of lambda values (default %(default)s)")
    p.add_argument("--iterations", default=",".join(str(n) for n in DEFAULT_ITERATIONS),
                   help="comma list of refinement iteration counts (default %(default)s)")
    args = p.parse_args(argv)
    args.splits = [s for s in TUNE_SPLITS if s in E.comma_list(p, "--splits", args.splits, TUNE_SPLITS)]
    args.energies = E.comma_list(p, "--energies", args.energies, E.ENERGIES)
    args.lambdas = parse_list(p, "--lambdas", args.lambdas, float)
    args.iterations = parse_list(p, "--iterations", args.iterations, int)
    args.split_pairs = split_pairs(p, args.pairs, args.splits)
    args.pairs = min(args.split_pairs.values())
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


def candidate_score(means, reference):
    """`means`, `reference`: {cell: {"l2", "cd", "fnc"}} over the same pairs (a cell is a (split, handle set)).
    Returns {"score": mean over the cells of l2/l2_ref + CD/CD_ref, "fnc_ok": FNC within 1 point of the
    reference's in every cell, "fnc_margin": the smallest FNC - FNC_ref (fraction, not points)}."""
    cells = sorted(means)
    score = sum(means[k]["l2"] / reference[k]["l2"] + means[k]["cd"] / reference[k]["cd"] for k in cells) / len(cells)
    margin = min(means[k]["fnc"] - reference[k]["fnc"] for k in cells)
    return {"score": float(score), "fnc_margin": float(margin),
            "fnc_ok": all(E.fnc_within(means[k]["fnc"], reference[k]["fnc"]) for k in cells)}


def pick(candidates):
    """The eligible candidate (fnc_ok) with the lowest score, the first in list order on a tie; when none is
    eligible, the lowest score of all. Returns (candidate, rule met)."""
    if not candidates:
        raise ValueError("no candidate to pick from")
    eligible = [c for c in candidates if c["fnc_ok"]]
    pool = eligible or candidates
    best = min(range(len(pool)), key=lambda k: (pool[k]["score"], k))
    return pool[best], bool(eligible)


def grid(energies, lambdas, iterations):
    """The candidates (energy, lambda, iterations) in grid order: energies as given, then lambda, then N."""
    return [(e, lam, n) for e in energies for lam in sorted(lambdas) for n in sorted(iterations)]


def choice_json(candidate):
    return json.dumps({"energy": candidate["energy"], "lambda": float(candidate["lambda"]),
                       "iterations": int(candidate["iterations"])})


def cell_means(row):
    """Means over the cells of a row's l2, CD and FNC ({"l2", "cd", "fnc"}; None where a cell has none)."""
    out = {}
    for key in ("l2", "cd", "fnc"):
        values = [m.get(key) for m in row["means"].values()]
        out[key] = None if not values or None in values else sum(values) / len(values)
    return out


def cell_name(cell):
    split, hset = cell
    return f"{split} {hset}"


def format_tune_table(rows, cells, chosen=None, overall=False):
    """rows: {"name", "energy", "lambda", "iterations", "means": {cell: metrics}, "score", "fnc_ok", "failed"};
    rows without a lambda (network, baselines) show their name across the energy / λ / iterations columns.
    `overall` adds the means over the cells of l2, CD and FNC (the baselines' table)."""
    head = "| energy | λ | iterations | " + " | ".join(
        f"{cell_name(k)} l2 ×10⁻³ | CD ×10⁻² | FNC %" for k in cells)
    rule = "| --- | ---: | ---: | " + " | ".join("---: | ---: | ---:" for _ in cells)
    if overall:
        head += " | mean l2 ×10⁻³ | mean CD ×10⁻² | mean FNC %"
        rule += " | ---: | ---: | ---:"
    lines = [head + " | score | FNC ≥ ref − 1 | pairs |", rule + " | ---: | --- | ---: |"]
    for r in rows:
        if r.get("lambda") is None:
            first = f"| {r['name']} | – | – | "
        else:
            first = f"| {r['energy']} | {E.number_text(r['lambda'])} | {r['iterations']} | "
        cells_text = []
        for k in cells:
            m = r["means"].get(k, {})
            cells_text += [E.fmt(m.get("l2"), 1e3, 3), E.fmt(m.get("cd"), 1e2, 3), E.fmt(m.get("fnc"), 1e2, 2)]
        if overall:
            m = cell_means(r)
            cells_text += [E.fmt(m["l2"], 1e3, 3), E.fmt(m["cd"], 1e2, 3), E.fmt(m["fnc"], 1e2, 2)]
        mark = " ← pick" if chosen is not None and r is chosen else ""
        pairs = "/".join(str(r["means"][k]["pairs"]) if k in r["means"] else "0" for k in cells)
        pairs_text = pairs + (f" ({r['failed']} failed)" if r.get("failed") else "")
        lines.append(first + " | ".join(cells_text) + f" | {r['score']:.4f}{mark} | "
                     f"{'yes' if r['fnc_ok'] else 'no'} | {pairs_text} |")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------------------

def by_pair(jobs, results, cell):
    split, hset = cell
    return {j["index"]: r for j, r in zip(jobs, results) if j["split"] == split and j["handles"] == hset}


def summarise(name, cells, group, reference, energy=None, lam=None, iterations=None):
    """A table row: `group` and `reference` are (jobs, results) of one method on all pairs."""
    means, failed, ref_means = {}, 0, {}
    for k in cells:
        means[k], ref_means[k], f = paired_means(by_pair(*group, k), by_pair(*reference, k))
        failed += f
    row = {"name": name, "energy": energy, "lambda": lam, "iterations": iterations, "means": means,
           "failed": failed}
    if any(means[k]["pairs"] == 0 for k in cells):
        return {**row, "score": float("inf"), "fnc_ok": False, "fnc_margin": float("-inf")}
    return {**row, **candidate_score(means, ref_means)}


def json_rows(rows):
    """Rows with their cell keys as "split/handles" text (JSON keys are strings)."""
    return [{**r, "means": {f"{s}/{h}": m for (s, h), m in r["means"].items()}} for r in rows]


def main(argv=None):
    args = parse_args(argv)
    t0 = time.time()
    cache = E.pair_cache(args)
    nsdp, version = E.install_nsdp(args.nsdp, args.out)
    tag, facts = E.model_context(args.model)
    cases = []
    for split in args.splits:
        split_cases, _ = E.prepare_split(split, argparse.Namespace(**{**vars(args), "pairs": args.split_pairs[split]}),
                                         cache)
        cases += split_cases
    counts = ", ".join(f"{args.split_pairs[s]} {s}" for s in args.splits)
    print(f"{counts} pairs ready under {cache} ({time.time() - t0:.0f} s); {version}; model "
          f"{facts['model']} (nsdp.refine: {facts['refine']})", file=sys.stderr, flush=True)
    cells = [(s, h) for s in args.splits for h in E.HANDLE_SETS]

    settings = {"nsdp": nsdp, "model": str(args.model), "model_tag": tag, "arap_iterations": args.arap_iterations,
                "refine_lambda": None, "refine_iterations": None, "energy": None, "recompute": args.recompute}
    baseline_energies = list(dict.fromkeys([args.reference_energy, *args.energies]))
    groups = {"network": E.make_jobs(cases, ["model"], settings)}
    for energy in baseline_energies:
        groups[("arap", energy)] = E.make_jobs(cases, ["arap"], {**settings, "energy": energy})
    candidates_grid = grid(args.energies, args.lambdas, args.iterations)
    for energy, lam, n in candidates_grid:
        jobs = E.make_jobs(cases, ["refine"], {**settings, "energy": energy, "refine_lambda": lam,
                                               "refine_iterations": n})
        # the model jobs make_jobs adds are the network group's; run_jobs runs refine after them
        groups[(energy, lam, n)] = [j for j in jobs if j["method"] == "refine"]
    flat = [job for jobs in groups.values() for job in jobs]
    print(f"{len(flat)} jobs: {len(candidates_grid)} grid points ({len(args.energies)} energies × "
          f"{len(args.lambdas)} λ × {len(args.iterations)} iterations) + network + {len(baseline_energies)} ARAP, "
          f"{len(cases)} pairs × {len(E.HANDLE_SETS)} handle sets", file=sys.stderr, flush=True)
    results = E.run_jobs(flat, args.jobs)
    done, k = {}, 0
    for key, jobs in groups.items():
        done[key] = (jobs, results[k:k + len(jobs)])
        k += len(jobs)

    reference = done[("arap", args.reference_energy)]
    arap_name = lambda e: f"ARAP (nsdp, {args.arap_iterations} iterations, {e})"
    baselines = [summarise(arap_name(e), cells, done[("arap", e)], reference, e) for e in args.energies]
    better, better_met = pick(baselines)
    rows = [summarise("network (--refine none)", cells, done["network"], reference),
            summarise(arap_name(args.reference_energy) + ": the reference", cells, reference, reference)]
    candidates = [summarise("refine", cells, done[c], reference, *c) for c in candidates_grid]
    chosen, met = pick(candidates)
    failures = [r["error"] for r in results if "error" in r]

    lines = [f"Refinement grid on {' and '.join(args.splits)}: {counts} pairs (pair seed {args.seed}), release "
             f"and free handles, model {facts['model']} (sha256 {facts['model_sha'][:12]}, nsdp.refine: "
             f"{facts['refine']}), {version}.", "",
             format_tune_table(rows + candidates, cells, chosen), "",
             f"score = mean over the {len(cells)} (split, handle set) cells of l2/l2_ref + CD/CD_ref, ref = "
             f"{arap_name(args.reference_energy)} (ref = 2); eligible: FNC at most 1 point under ref's in every cell.",
             f"pick: {chosen['energy']}, λ = {E.number_text(chosen['lambda'])}, {chosen['iterations']} iterations "
             f"(score {chosen['score']:.4f}, FNC margin {chosen['fnc_margin'] * 100:+.2f} points)"
             + ("" if met else " -- WARNING: no candidate keeps FNC within 1 point of ref's; lowest score shown"),
             "", "Baselines (`nsdp deform --method arap`), the same pairs and rule:", "",
             format_tune_table(baselines, cells, better, overall=True), "",
             f"better baseline energy: {better['energy']} (score {better['score']:.4f})"
             + ("" if better_met else " -- WARNING: no baseline keeps FNC within 1 point of ref's")]
    if failures:
        lines.append(f"failed runs: {len(failures)}, first: {failures[0]}")
    text = "\n".join(lines)
    E.atomic_write(Path(args.out) / "tune_refine.md", text + "\n")
    E.atomic_write(Path(args.out) / "tune_refine.json",
                   json.dumps({"rows": json_rows(rows), "candidates": json_rows(candidates),
                               "baselines": json_rows(baselines), "pick": json.loads(choice_json(chosen)),
                               "rule_met": met, "baseline_energy": better["energy"], "failures": failures},
                              indent=1))
    print(text)
    print(choice_json(chosen))
    print(f"written {Path(args.out) / 'tune_refine.md'} ({time.time() - t0:.0f} s)", file=sys.stderr)
    if not met:
        return EXIT_NO_ELIGIBLE
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
