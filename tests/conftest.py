"""Shared fixtures. They live in tests/helpers/ (registered here as plugins, so no test module imports
another); the plain helper functions are imported from helpers.* where they are needed."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

from helpers.paths import SHARED_DATA

pytest_plugins = ["helpers.mlflow_store", "helpers.httpserver"]

# The fuzz suite's profiles (tests/fuzz): `ci` by default, `--hypothesis-profile=long` for the long run.
_FUZZ = {"deadline": None, "suppress_health_check": [HealthCheck.function_scoped_fixture]}
settings.register_profile("ci", max_examples=12, derandomize=True, **_FUZZ)
settings.register_profile("long", max_examples=300, **_FUZZ)
settings.load_profile("ci")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"the real Snapir data folder {SHARED_DATA} is absent")
    return SHARED_DATA
