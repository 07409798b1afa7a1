"""Shared fixtures: the release-small reference data (tools/ is on the import path through tools/pyproject.toml's pytest pythonpath)."""

from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parents[1]
REPO = TOOLS.parent
RELEASE_SMALL = REPO.parent / "shared" / "reference" / "release-small"
GOLDEN = REPO / "tests" / "golden"


@pytest.fixture(scope="session")
def release_small_dir() -> Path:
    if not (RELEASE_SMALL / "io.safetensors").exists():
        pytest.skip(f"release-small reference data not found at {RELEASE_SMALL}")
    return RELEASE_SMALL
