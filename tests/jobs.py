"""Small generation jobs for tests: one short grid route, written as a job file."""

from __future__ import annotations

import json
from pathlib import Path


def small_job(folder: Path, agent: str, fields: list[str], every_n_steps: int, min_length_m: float = 150.0) -> Path:
    """A job file in `folder` whose dataset goes to `folder/data`: one route on grid, one worker."""
    job = folder / "job.toml"
    job.write_text(
        f'out = "{folder / "data"}"\nagent = "{agent}"\nworkers = 1\n'
        f"[routes]\ncount = 1\nmin_length_m = {min_length_m}\n"
        f"[store]\nfields = {json.dumps(fields)}\nevery_n_steps = {every_n_steps}\n"
    )
    return job
