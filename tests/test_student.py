"""The example student (examples/student/student.py): it trains from a generated dataset, and it
drives through `--agent` without ever reaching the world's privileged state."""

from __future__ import annotations

import importlib.util
import json
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from priboot.cli import main

STUDENT = Path(__file__).resolve().parents[1] / "examples" / "student" / "student.py"
PRIVILEGED = ("junction_foes", "lanes_ahead_m", "follow_speed_mps", "stop_speed_mps", "next_link", "abandon_scenario")


def _student_module():
    spec = importlib.util.spec_from_file_location("example_student", STUDENT)
    module = importlib.util.module_from_spec(spec)
    sys.modules["example_student"] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def untrained(tmp_path_factory):
    """A student checkpoint of untrained weights (what it drives like is not the point here)."""
    import torch

    student = _student_module()
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("student") / "untrained.pt"
    torch.save({"model": student.StudentNet().state_dict()}, path)
    return path


@pytest.mark.slow  # an untrained student may crawl until the route's blocked rule ends it
def test_the_student_drives_with_the_worlds_privileged_accessors_blocked(tmp_path, untrained, monkeypatch):
    from priboot.sim import world

    def blocked(*_args, **_kwargs):
        raise AssertionError("the student read the world's privileged state")

    for name in PRIVILEGED:
        monkeypatch.setattr(world.World, name, blocked)
    out = tmp_path / "results.json"
    args = ["drive", "--agent", f"{STUDENT}:Student", "--agent-config", str(untrained), "--town", "grid",
            "--min-length-m", "100", "--density", "regular", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    results = json.loads(out.read_text())
    assert results["priboot"]["agent"] == "Student" and "user.camera.semantic" in results["sensors"]


@pytest.mark.slow
def test_the_student_trains_from_a_generated_dataset(tmp_path):
    from tests.jobs import small_job

    data = tmp_path / "data"
    job = small_job(tmp_path, "expert", ["camera", "measurements", "expert"], 4)
    assert main(["generate", str(job), "--no-progress"]) == 0
    student = _student_module()
    out = tmp_path / "student.pt"
    sys.argv = ["student.py", "train", "--data", str(data), "--out", str(out), "--epochs", "2", "--threads", "1"]
    student.main()
    agent = student.Student()
    agent.setup(str(out))  # what --agent-config hands it
    assert out.is_file() and agent.model is not None
    # a round from those weights: its curves go on from the offline stage's, in one picture
    round1 = tmp_path / "student1.pt"
    sys.argv = ["student.py", "train", "--data", str(data), "--out", str(round1), "--init", str(out), "--epochs", "1",
                "--threads", "1"]  # fmt: skip
    student.main()
    history = torch.load(round1, weights_only=True)["history"]
    assert len(history["validation loss"]) == len(history["train loss"]) == 3
    assert [epoch for epoch, _ in history["stages"]] == [0, 2]
    assert history["stages"][1][1].startswith("round 1")
    picture = cv2.imread(str(tmp_path / "student1.curves.png"))
    assert picture is not None and picture.shape[2] == 3
    (tmp_path / "student1.curves.png").unlink()
    sys.argv = ["student.py", "curves", str(round1)]  # drawn again from the checkpoint alone
    student.main()
    assert np.array_equal(cv2.imread(str(tmp_path / "student1.curves.png")), picture)


def test_a_bad_checkpoint_or_dataset_is_one_line_naming_it(tmp_path, capsys):
    student = _student_module()
    bogus = tmp_path / "bogus.pt"
    bogus.write_text("not a checkpoint")
    train = ["train", "--data", str(tmp_path), "--out", str(tmp_path / "s.pt")]
    for argv in (["curves", str(bogus)], train, [*train, "--init", str(bogus)]):
        sys.argv = ["student.py", *argv]
        with pytest.raises(SystemExit) as exit_:
            student.main()
        err = capsys.readouterr().err
        assert exit_.value.code == 2 and err.count("\n") == 1 and str(tmp_path) in err
        assert ("bogus.pt" in err) == ("--init" in argv or "curves" in argv)
    assert not (tmp_path / "s.pt").exists()
    with pytest.raises(ValueError, match="bogus.pt: not a student checkpoint"):
        student.Student().setup(str(bogus))  # what --agent-config hands it: the agent loader reports it


def test_the_student_replaces_only_its_own_outputs(tmp_path, untrained, tiny_dataset, capsys):
    student = _student_module()
    data, _ = tiny_dataset
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes")
    dataset = tmp_path / "ds"
    shutil.copytree(data, dataset)
    manifest = (dataset / "manifest.json").read_bytes()
    picture = tmp_path / "old.curves.png"
    picture.write_bytes(b"not a picture")
    for out in (notes, dataset / "manifest.json", tmp_path / "old.pt"):  # a text, a dataset's manifest, a non-PNG
        sys.argv = ["student.py", "train", "--data", str(dataset), "--out", str(out), "--overwrite"]
        with pytest.raises(SystemExit) as exit_:
            student.main()
        err = capsys.readouterr().err
        assert exit_.value.code == 2 and err.count("\n") == 1 and "--overwrite replaces only" in err, err
    assert notes.read_text() == "my notes" and (dataset / "manifest.json").read_bytes() == manifest
    assert picture.read_bytes() == b"not a picture"
    curves = untrained.with_name("untrained.curves.png")
    history = {"train loss": [1.0], "validation loss": [1.0], "stages": [[0, "offline"]]}
    checkpoint = tmp_path / "with-history.pt"
    torch.save({"model": torch.load(untrained, weights_only=True)["model"], "history": history}, checkpoint)
    sys.argv = ["student.py", "curves", str(checkpoint)]
    student.main()  # a new picture: written
    drawn = checkpoint.with_name("with-history.curves.png")
    first = drawn.read_bytes()
    drawn.write_bytes(first[:-1] + b"x")  # still a PNG by its magic: replaced only with --overwrite
    with pytest.raises(SystemExit) as exit_:
        student.main()
    assert exit_.value.code == 2 and "already exists" in capsys.readouterr().err
    sys.argv = ["student.py", "curves", str(checkpoint), "--overwrite"]
    student.main()
    assert drawn.read_bytes() == first and not curves.exists()
