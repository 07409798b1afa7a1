"""tools/diagnose.py: the script's interface (the numbers need a trained checkpoint and the data cache)."""

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch", reason="tools/diagnose.py imports torch at start")

TOOLS = Path(__file__).resolve().parents[1]


def test_help_names_every_row():
    out = subprocess.run([sys.executable, str(TOOLS / "diagnose.py"), "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    for row in ("forward only", "end to end", "canonical", "--run-dir", "--legs", "--attention"):
        assert row in out.stdout


def test_missing_checkpoint_fails_cleanly(tmp_path):
    out = subprocess.run([sys.executable, str(TOOLS / "diagnose.py"), "--run-dir", str(tmp_path)],
                         capture_output=True, text=True)
    assert out.returncode != 0 and "last.pt: no checkpoint" in out.stderr and "Traceback" not in out.stderr


def test_unknown_leg_identity_fails_before_loading_anything(tmp_path):
    out = subprocess.run([sys.executable, str(TOOLS / "diagnose.py"), "--run-dir", str(tmp_path), "--legs", "nosuch_9"],
                         capture_output=True, text=True)
    assert out.returncode != 0 and "unknown identities ['nosuch_9']" in out.stderr and "Traceback" not in out.stderr


def test_attention_needs_legs(tmp_path):
    out = subprocess.run([sys.executable, str(TOOLS / "diagnose.py"), "--run-dir", str(tmp_path), "--attention"],
                         capture_output=True, text=True)
    assert out.returncode != 0 and "--attention needs --legs" in out.stderr and "Traceback" not in out.stderr


def test_recorded_attention_sees_the_decoder_weights_and_restores_attend():
    import pytest
    torch = pytest.importorskip("torch")
    layers = pytest.importorskip("nsdp_ref.layers")
    import diagnose
    original = layers.attend
    logits, values = torch.randn(1, 5, 8, 4), torch.randn(1, 5, 8, 4)
    with diagnose.recorded_attention() as record:
        out = layers.attend(logits, values)
    assert layers.attend is original and len(record) == 1
    torch.testing.assert_close(record[0].sum(dim=-2), torch.ones(1, 5, 4))
    torch.testing.assert_close(out, original(logits, values))
