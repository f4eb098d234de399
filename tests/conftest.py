"""Shared fixtures. Towns are built into a cache private to the test session."""

from __future__ import annotations

import os
import shutil
import tempfile

import pytest

# A cache of our own (not the user's), removed when the session ends; a given one is left alone.
_OWN_CACHE = None if "PRIBOOT_CACHE_DIR" in os.environ else tempfile.mkdtemp(prefix="priboot-test-cache-")
if _OWN_CACHE is not None:
    os.environ["PRIBOOT_CACHE_DIR"] = _OWN_CACHE


def pytest_unconfigure(config):
    if _OWN_CACHE is not None:
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)


@pytest.fixture(scope="session")
def grid_town():
    from priboot.map.town import Town

    return Town.load("grid")


@pytest.fixture(scope="session")
def grid_routes(grid_town):
    from priboot.sim.routes import sample_routes

    return sample_routes(grid_town, 4, min_length_m=350.0, seed=3, density="regular")


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """One short route, BEV and measurements stored: every dataset surface, in seconds."""
    from datagen.generate import run_job
    from datagen.job import JobSpec, RouteSpec, StoreSpec

    out = tmp_path_factory.mktemp("tiny") / "data"
    job = JobSpec(out=str(out), workers=1, routes=RouteSpec(towns=("grid",), densities=("regular",), seeds=(3,),
                                                             count=1, min_length_m=150.0),
                  store=StoreSpec(fields=("bev", "measurements", "expert"), frames_per_shard=100))  # fmt: skip
    run_job(job, "inline", progress=False)
    return out, job
