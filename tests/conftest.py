"""Shared fixtures. They live in tests/helpers/ (registered here as plugins, so no test module imports
another); the plain helper functions are imported from helpers.* where they are needed."""

from __future__ import annotations

from pathlib import Path

import pytest

from helpers.paths import SHARED_DATA

pytest_plugins = ["helpers.mlflow_store", "helpers.httpserver"]


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"the real Snapir data folder {SHARED_DATA} is absent")
    return SHARED_DATA
