"""Shared fixtures. Towns are built into a cache private to the test session."""

from __future__ import annotations

import os
import tempfile

import pytest

os.environ.setdefault("PRIBOOT_CACHE_DIR", tempfile.mkdtemp(prefix="priboot-test-cache-"))


@pytest.fixture(scope="session")
def grid_town():
    from priboot.town import Town

    return Town.load("grid")


@pytest.fixture(scope="session")
def grid_routes(grid_town):
    from priboot.routes import sample_routes

    return sample_routes(grid_town, 4, min_length_m=350.0, seed=3, density="regular")
