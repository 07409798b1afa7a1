"""Shared fixtures: the release-small reference data and the import path of nsdp_ref."""

import sys
from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parents[1]
REPO = TOOLS.parent
RELEASE_SMALL = REPO.parent / "shared" / "reference" / "release-small"
GOLDEN = REPO / "tests" / "golden"

sys.path.insert(0, str(TOOLS))


@pytest.fixture(scope="session")
def release_small_dir() -> Path:
    if not (RELEASE_SMALL / "io.safetensors").exists():
        pytest.skip(f"release-small reference data not found at {RELEASE_SMALL}")
    return RELEASE_SMALL
