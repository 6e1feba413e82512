"""Suite-wide fixtures: keep every test away from the user's real data folder."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

# The shared helpers assert their preconditions; rewrite them like test modules so failures say why.
pytest.register_assert_rewrite("tests.helpers")

REPO_ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS_DIR = REPO_ROOT / "test-artifacts"


@pytest.fixture(autouse=True, scope="session")
def _isolated_data_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """Point EXOSTRIDE_DATA_DIR at a temporary folder for the whole run."""
    data_dir = tmp_path_factory.mktemp("exostride-data")
    old = os.environ.get("EXOSTRIDE_DATA_DIR")
    os.environ["EXOSTRIDE_DATA_DIR"] = str(data_dir)
    os.environ.pop("EXOSTRIDE_DB_URL", None)
    yield data_dir
    if old is None:
        os.environ.pop("EXOSTRIDE_DATA_DIR", None)
    else:
        os.environ["EXOSTRIDE_DATA_DIR"] = old


@pytest.fixture(scope="session")
def artifacts_dir() -> Path:
    """Where tests save screenshots and other artifacts for people to look at."""
    ARTIFACTS_DIR.mkdir(exist_ok=True)
    return ARTIFACTS_DIR
