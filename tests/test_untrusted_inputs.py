"""Hardening III: a resume, a retry or an --overwrite removes only what the command itself wrote;
every size read from a file or the wire is bounded before it is allocated; every value read
back is checked against what the code expects of it (dtype, shape, range, fitting the route)."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

from priboot.cli import main


def test_a_resume_deletes_only_the_jobs_own_leftovers(tiny_dataset, tmp_path):
    from datagen.generate import run_job

    source, job = tiny_dataset
    data = tmp_path / "data"
    shutil.copytree(source, data)
    shard = next((data / "shards").glob("*.tar"))
    route = shard.name.removesuffix("-000.tar")
    users = {  # a user's files in the dataset directory: none is the job's
        "shards/my-backup.tar": shard.read_bytes(), "shards/my-notes.tar.idx": b"{}", "thesis-draft.part": b"draft",
        "routes/notes.part": b"notes", "shards/my-backup-000.tar": b"not a route of this job",
        "routes/.other.json.abcdefgh.part": b"x",
    }  # fmt: skip
    ours = [  # what a killed run of this job leaves: partly written shards, records, manifest, probes
        f"shards/{route}-098.tar.part", f"shards/.{route}-098.tar.idx.k2m9x_0q.part",
        f"routes/.{route}.json.a1b2c3d4.part", ".manifest.json.zz9y8x7w.part", ".write-probe-q1w2e3r4.part",
        f"shards/{route}-099.tar", f"shards/{route}-099.tar.idx",
    ]  # fmt: skip
    for name, content in users.items():
        (data / name).write_bytes(content)
    for name in ours:
        (data / name).write_bytes(b"left by a killed run")
    report = run_job(replace(job, out=str(data)), "inline", progress=False)
    assert report.ran == 0
    for name, content in users.items():
        assert (data / name).read_bytes() == content, name
    assert [name for name in ours if (data / name).exists()] == []
    assert shard.is_file()  # the done route's own shard stays


def test_verify_reports_the_jobs_leftovers_not_the_users_files(tiny_dataset, tmp_path, capsys):
    source, _ = tiny_dataset
    data = tmp_path / "data"
    shutil.copytree(source, data)
    (data / "notes.part").write_text("mine")
    assert main(["dataset", "verify", str(data), "--no-progress"]) == 0
    route = next((data / "shards").glob("*.tar")).name.removesuffix("-000.tar")
    (data / "shards" / f"{route}-098.tar.part").write_bytes(b"x")
    assert main(["dataset", "verify", str(data), "--no-progress"]) == 2
    out = capsys.readouterr().out
    assert f"{route}-098.tar.part: a partly written file" in out and "notes.part" not in out


def test_a_benchmark_never_writes_over_its_own_suite_file_or_agent_config(tmp_path, grid_routes, capsys):
    from priboot.benchmark.suite import Condition, Suite, save_suite

    suite = Suite("mine", 1, "a user's suite", (Condition("one", "two grid routes", tuple(grid_routes[:2])),))
    path = tmp_path / "suite.json"
    save_suite(suite, path)
    data = json.loads(path.read_text())
    data["my_notes"] = "kept"  # a key priboot does not know: a rewrite would drop it
    path.write_text(json.dumps(data))
    before = path.read_bytes()
    args = ["benchmark", "--agent", "blind", "--suite", str(path), "--out", str(tmp_path), "--overwrite",
            "--no-progress"]
    assert main(args) == 2
    assert "is this command's own input" in capsys.readouterr().err
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["suite.json"]
    config = tmp_path / "elsewhere" / "one.json"  # an agent's config named like the condition's results file
    config.parent.mkdir()
    config.write_text("{}")
    agent = f"{Path(__file__).parents[1] / 'examples' / 'my_agent.py'}:CarefulFollower"
    args = ["benchmark", "--agent", agent, "--agent-config", str(config), "--suite", str(path), "--out",
            str(config.parent), "--overwrite", "--no-progress"]  # fmt: skip
    assert main(args) == 2 and config.read_text() == "{}"
    assert "is this command's own input" in capsys.readouterr().err


class _Payload:
    """A pickle that creates a file when it is loaded (what a hostile state file would do)."""

    def __init__(self, target: Path) -> None:
        self.target = target

    def __reduce__(self):
        return (Path.write_text, (self.target, "ran"))


def test_a_training_state_is_loaded_without_running_its_code(tmp_path):
    import numpy as np
    import pytest
    import torch

    from logs.errors import PribootError
    from priboot.expert.resume import FitProgress, Progress, TrainingState, restore_random_states

    state = TrainingState(tmp_path / "e.pt", {"args": {"lr": 1e-3}, "logs": []})
    model = torch.nn.Linear(3, 2)
    optimizer = torch.optim.AdamW(model.parameters())
    model(torch.ones(1, 3)).sum().backward()
    optimizer.step()
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda epoch: 0.5**epoch)
    generator = torch.Generator().manual_seed(4)
    np.random.seed(7)
    from priboot.expert.resume import random_states

    fit = FitProgress(1, model.state_dict(), optimizer.state_dict(), scheduler.state_dict(), model.state_dict(), 0.5, 0)
    state.save(Progress(0, False, model.state_dict(), {"train": [1.0]}, random_states(generator), fit))
    draws = (np.random.rand(3), torch.rand(2, generator=generator))
    loaded = state.load()  # weights_only=True: what a run writes loads that way
    restore_random_states(loaded.random_states, generator)
    assert np.array_equal(np.random.rand(3), draws[0]) and torch.equal(torch.rand(2, generator=generator), draws[1])
    assert loaded.fit is not None and loaded.fit.epochs_done == 1
    target = tmp_path / "pwned.txt"
    torch.save({"version": 4, "payload": _Payload(target)}, state.dir / "progress.pt")
    with pytest.raises(PribootError, match="holds objects other than tensors"):
        state.load()
    assert not target.exists()
