"""Fixtures of the data-layer tests: small synthetic trials (built by tests/helpers/estimator.py)."""

from __future__ import annotations

from collections.abc import Callable

import pandas as pd
import pytest

from tests.helpers.estimator import synthetic_trial


@pytest.fixture
def make_trial() -> Callable[..., pd.DataFrame]:
    """Factory fixture: ``make_trial(duration_s=..., stride_s=..., seed=..., exo=...)``."""
    return synthetic_trial


@pytest.fixture
def trial_df() -> pd.DataFrame:
    return synthetic_trial(duration_s=10.0)
