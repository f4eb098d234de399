"""The RLfOLD learner of examples/rlfold: it trains, imitates, gates, resumes and drives."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from logs.errors import PribootError

ROOT = Path(__file__).resolve().parents[1]
TRAIN = ROOT / "examples" / "rlfold" / "train.py"
AGENT = ROOT / "examples" / "rlfold" / "agent.py"
SMALL = ["--envs", "2", "--learning-starts", "40", "--batch-size", "32", "--replay", "2000", "--updates-per-step",
         "1", "--route-length-m", "150", "--eval-routes", "0", "--no-progress"]  # fmt: skip


def _load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def _run(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TRAIN), *args], capture_output=True, text=True, timeout=600, cwd=cwd)


def _history(path: Path) -> dict:
    return torch.load(path, weights_only=True)["history"]


@pytest.mark.slow  # 2 x 240 env steps with updates: ~40 s
def test_rlfold_imitates_and_gates_and_plain_sac_never_asks(tmp_path):
    done = _run("--out", "rl.pt", "--steps", "240", "--eval-every", "60", "--save-every", "120", *SMALL, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    history = _history(tmp_path / "rl.pt")
    assert history["env steps"] == [60, 120, 180, 240]
    rates = history["query rate"]
    assert rates[0] > 0.5  # the untrained speed head is unsure: the expert drives most steps
    assert all(q > 0.1 for q in rates)  # and the gate keeps firing while the head learns
    losses = history["imitation loss"][1:]  # the first window holds no update
    assert losses[-1] < losses[0]
    assert (tmp_path / "rl.curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    done = _run("--out", "sac.pt", "--expert", "off", "--steps", "120", "--eval-every", "60", *SMALL, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    sac = _history(tmp_path / "sac.pt")
    assert sac["query rate"] == [0.0, 0.0] and all(np.isnan(sac["imitation loss"]))
    with np.load(tmp_path / "sac.pt.state" / "replay.npz") as replay:  # no transition holds an expert's label
        assert replay["size"] > 0 and not replay["has_expert"].any()


@pytest.mark.slow  # a cut run resumed, then its policy in priboot benchmark: ~40 s
def test_a_resumed_run_goes_on_from_its_state_and_its_agent_drives_in_the_benchmark(tmp_path):
    first = _run("--out", "rl.pt", "--steps", "120", "--eval-every", "60", "--save-every", "60", *SMALL, cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    again = _run("--out", "rl.pt", "--steps", "120", *SMALL, cwd=tmp_path)
    assert again.returncode == 2 and "already exists" in again.stderr
    changed = _run("--out", "rl.pt", "--steps", "180", "--resume", *SMALL, "--gamma", "0.9", cwd=tmp_path)
    assert changed.returncode == 2 and "other settings (gamma)" in changed.stderr
    resumed = _run("--out", "rl.pt", "--steps", "180", "--eval-every", "60", "--save-every", "60", "--resume", *SMALL,
                   cwd=tmp_path)  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "resumed at 120 env steps" in resumed.stdout
    assert _history(tmp_path / "rl.pt")["env steps"] == [60, 120, 180]

    from priboot.map.town import Town
    from priboot.sim.routes import route_to_dict, sample_routes

    route = sample_routes(Town.load("grid"), 1, 150.0, 5, "regular")[0]
    suite = {"format": "priboot-suite", "version": 1, "name": "one", "suite_version": 1, "what": "one route",
             "conditions": [{"name": "grid", "what": "a route", "routes": [route_to_dict(route)]}]}  # fmt: skip
    (tmp_path / "one.json").write_text(json.dumps(suite))
    bench = subprocess.run(
        [sys.executable, "-m", "priboot", "benchmark", "--agent", f"{AGENT}:RLfOLD", "--agent-config",
         str(tmp_path / "rl.pt"), "--suite", str(tmp_path / "one.json"), "--workers", "1", "--out", "b",
         "--no-progress"], capture_output=True, text=True, timeout=600, cwd=tmp_path,
    )  # fmt: skip
    assert bench.returncode == 0, bench.stderr[-2000:]
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())  # one agent: its files in --out
    assert summary["agent"].endswith("agent.py:RLfOLD") and summary["conditions"]["grid"]["routes"] == 1


def test_bad_settings_and_files_get_one_line(tmp_path):
    train = _load("rlfold_train_under_test", TRAIN)
    for bad, match in [({"gate": "sometimes"}, "unknown gate"), ({"envs": 0}, "envs must be a whole number"),
                       ({"gamma": 1.0}, "gamma must lie in"), ({"expert": "off", "gate": "always"}, "needs an expert"),
                       ({"device": "tpu"}, "device must be cpu, cuda or cuda:N")]:  # fmt: skip
        with pytest.raises(PribootError, match=match):
            train.Config(**bad)
    config = train.Config(gate="expert-spread")
    with pytest.raises(PribootError, match="needs an expert with spread heads"):  # the shipped expert has none
        train.gate(config, np.ones(2), {"expert": {"command": np.zeros((2, 2))}})
    spread = {"expert": {"command": np.zeros((2, 2)), "spread": np.array([[1.5, 0.1], [0.5, 0.1]])}}
    assert train.gate(config, np.zeros(2), spread).tolist() == [True, False]
    assert train.gate(train.Config(gate="rl-std"), np.array([0.9, 0.5]), {}).tolist() == [True, False]
    assert not train.gate(train.Config(expert="off"), np.array([5.0, 5.0]), {}).any()  # plain SAC never asks

    module = _load("rlfold_agent_under_test", AGENT)
    with pytest.raises(ValueError, match="default.pt: not an RLfOLD checkpoint"):
        module.load_checkpoint(ROOT / "priboot" / "expert" / "default.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="junk.pt: not an RLfOLD checkpoint"):
        module.load_checkpoint(tmp_path / "junk.pt")

    replay = train.Replay(10, 360)
    replay.add({k: np.zeros((3, *a.shape[1:]), a.dtype) for k, a in replay.arrays.items()})
    replay.save(tmp_path / "replay.npz")
    small = train.Replay(10, 90)  # another range scan: the saved arrays do not fit
    with pytest.raises(PribootError, match=r"'scan' is .*expected float16\[3, 90\]"):
        small.load(tmp_path / "replay.npz")
    (tmp_path / "cut.npz").write_bytes((tmp_path / "replay.npz").read_bytes()[:500])
    with pytest.raises(PribootError, match="cut.npz: not a whole saved replay"):
        replay.load(tmp_path / "cut.npz")
    done = _run("--out", "x.pt", "--resume", cwd=tmp_path)
    assert done.returncode == 2 and "no run to resume there" in done.stderr


@pytest.mark.slow  # 1 route, 3 short drives: ~15 s
def test_the_demonstrator_check_counts_windows_on_both_drivers_states(tmp_path):
    train = _load("rlfold_train_for_check", TRAIN)
    config = train.Config(route_length_m=150.0)
    beams = 360
    train.write_checkpoint(tmp_path / "rl.pt", train.Learner(config, beams), config, {}, beams)
    check = ROOT / "examples" / "rlfold" / "check_demonstrator.py"
    args = [sys.executable, str(check), "rl.pt", "--episodes", "1", "--every-s", "1", "--last-s", "2", "--horizon-s",
            "1", "--out", "t.json", "--no-progress"]  # fmt: skip
    done = subprocess.run(args, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    table = json.loads((tmp_path / "t.json").read_text())
    learner, own = table["windows"]
    assert own["states"] == "expert's own" and own["windows"] == 2  # the expert is still on its route at 1 s and 2 s
    assert 1 <= learner["windows"] <= 2 and table["paired"]["windows"] == learner["windows"]
    assert "learner's" in done.stdout and "paired over" in done.stdout
    again = subprocess.run(args, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert again.returncode == 2 and "t.json already exists" in again.stderr
    (tmp_path / "notes.json").write_text('{"mine": 1}')
    foreign = subprocess.run([*args[:-2], "notes.json", "--overwrite"], capture_output=True, text=True, timeout=600,
                             cwd=tmp_path)  # fmt: skip
    assert foreign.returncode == 2 and "is not a demonstrator check's table" in foreign.stderr
    bad = subprocess.run([sys.executable, str(check), str(ROOT / "priboot" / "expert" / "default.pt")],
                         capture_output=True, text=True, timeout=600, cwd=tmp_path)  # fmt: skip
    assert bad.returncode == 2 and "not an RLfOLD checkpoint" in bad.stderr and bad.stderr.count("\n") == 1
