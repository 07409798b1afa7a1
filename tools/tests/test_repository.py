"""The repository does not grow by training binaries (issue 19; docs/MODEL.md "Repository growth")."""

import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
# The resume states that may get new versions (runs/real-a256 from issue 25 on), and three tracked from before
# the rule (frozen).
ALLOWED = {"runs/small-a256/last.pt", "runs/real-a256/last.pt", "runs/small/last.pt", "runs/small-delta/last.pt",
           "runs/small-a192/last.pt"}
BINARY = (".pt", ".pth", ".ckpt", ".pt.tmp", ".npz", ".pkl")


def tracked(*patterns):
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("not a git checkout")
    out = subprocess.run(["git", "ls-files", *patterns], cwd=REPO, capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def test_no_training_binary_is_tracked_but_the_resume_states():
    under_runs = tracked("runs")
    binaries = {f for f in under_runs if f.endswith(BINARY)} | {f for f in tracked("*.pt", "*.pth", "*.ckpt")}
    assert binaries <= ALLOWED, sorted(binaries - ALLOWED)
    assert {f for f in under_runs if not f.endswith(BINARY)} <= {
        f"runs/{Path(f).parent.name}/{name}" for f in under_runs for name in ("config.json", "log.jsonl")}


def test_gitignore_keeps_new_training_binaries_out():
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("not a git checkout")
    paths = ["runs/new-run/last.pt", "runs/small-a256/best.pt", "runs/new-run/stdout.log", "x.pt",
             "runs/small-a256/last.pt.tmp"]
    out = subprocess.run(["git", "check-ignore", "--no-index", *paths, "runs/small-a256/last.pt",
                          "runs/real-a256/last.pt", "runs/new-run/log.jsonl"], cwd=REPO, capture_output=True,
                         text=True)
    assert set(out.stdout.split()) == set(paths)
