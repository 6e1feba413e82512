"""Fixtures for the server tests: a migrated database, the real app behind httpx, signed-in users.

The builders behind them live in tests/helpers/server.py."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.helpers.server import Api, backend_params, make_settings, open_api, register_test_model


@pytest.fixture(params=backend_params())
def backend(request: pytest.FixtureRequest) -> str:
    return str(request.param)


@pytest.fixture
def api(tmp_path: Path) -> Iterator[Api]:
    settings = make_settings(tmp_path)
    register_test_model(settings)
    yield from open_api(settings)
