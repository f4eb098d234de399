"""Hardening III: a resume, a retry or an --overwrite removes only what the command itself wrote;
every size read from a file or the wire is bounded before it is allocated; every value read
back is checked against what the code expects of it (dtype, shape, range, fitting the route)."""

from __future__ import annotations

import shutil
from dataclasses import replace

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
