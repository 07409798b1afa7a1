"""tools/diagnose.py: the script's interface (the numbers need a trained checkpoint and the data cache)."""

import subprocess
import sys
from pathlib import Path

TOOLS = Path(__file__).resolve().parents[1]


def test_help_names_every_row():
    out = subprocess.run([sys.executable, str(TOOLS / "diagnose.py"), "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    for row in ("forward only", "end to end", "canonical", "--run-dir", "--legs"):
        assert row in out.stdout


def test_missing_checkpoint_fails_cleanly(tmp_path):
    out = subprocess.run([sys.executable, str(TOOLS / "diagnose.py"), "--run-dir", str(tmp_path)],
                         capture_output=True, text=True)
    assert out.returncode != 0 and "last.pt: no checkpoint" in out.stderr and "Traceback" not in out.stderr


def test_unknown_leg_identity_fails_before_loading_anything(tmp_path):
    out = subprocess.run([sys.executable, str(TOOLS / "diagnose.py"), "--run-dir", str(tmp_path), "--legs", "nosuch_9"],
                         capture_output=True, text=True)
    assert out.returncode != 0 and "unknown identities ['nosuch_9']" in out.stderr and "Traceback" not in out.stderr
