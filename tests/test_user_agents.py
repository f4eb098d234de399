"""Your own agent: `--agent path/to/agent.py:Name` (or `package.module:Name`) with
`--agent-config`, in `drive`, `benchmark` (spawned workers) and `generate`, and from Python with
an agent factory; a broken agent is one line before any route is driven."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from logs.errors import PribootError
from priboot.benchmark.suite import Condition, Suite, save_suite
from priboot.cli import main
from priboot.sim.agent_file import agent_label, load_agent, resolve_agent_spec
from priboot.sim.vehicle import EgoDriver

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "my_agent.py"
EXAMPLE_SPEC = f"{EXAMPLE}:CarefulFollower"


class StandStill:
    """A factory at a module's top level (the Python API's workers import it by name)."""

    sensors = ("test.nothing",)

    def reset(self, town, path):
        pass

    def act(self, frame):
        from priboot.sim.vehicle import SpeedSteer

        return SpeedSteer(target_speed_mps=0.0, steer=0.0)


def test_an_agent_file_is_made_with_its_config_and_the_protocol_filled_in(tmp_path):
    config = tmp_path / "cfg.json"
    config.write_text(json.dumps({"speed_share": 0.5}))
    agent = load_agent(resolve_agent_spec(EXAMPLE_SPEC), str(config))
    assert agent.inner.speed_share == 0.5 and agent.driver is EgoDriver.EXTERNAL
    assert agent.name == "CarefulFollower" == agent_label(EXAMPLE_SPEC) and agent.sensors == ("user.frame",)
    module_agent = load_agent("tests.test_user_agents:StandStill")  # a module's entry point
    assert module_agent.sensors == ("test.nothing",) and not hasattr(module_agent, "attach_world")


BROKEN = {
    "syntax.py": ("def broken(:\n", "A", "SyntaxError"),
    "imports.py": ("import no_such_module_anywhere\n", "A", "No module named 'no_such_module_anywhere'"),
    "raises.py": ("class A:\n    def __init__(self):\n        raise ValueError('no weights')\n", "A",
                  r"A\(\) failed: ValueError: no weights .*raises.py:3"),
    "not_agent.py": ("class A:\n    pass\n", "A", "made no agent .it lacks reset and act"),
    "missing.py": ("class A:\n    pass\n", "B", "'B' is not defined there"),
    "bad_driver.py": ("class A:\n    driver = 3\n    def reset(self, t, p): pass\n    def act(self, f): pass\n", "A",
                      "driver must be an EgoDriver"),
}  # fmt: skip


@pytest.mark.parametrize("name", sorted(BROKEN))
def test_a_broken_agent_is_one_line_naming_it_before_any_route_is_driven(tmp_path, capsys, name):
    source, entry, message = BROKEN[name]
    (tmp_path / name).write_text(source)
    out = tmp_path / "results.json"
    spec = f"{tmp_path / name}:{entry}"
    assert main(["drive", "--agent", spec, "--town", "grid", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and name in err
    import re

    assert re.search(message, err), err
    assert not out.exists()  # nothing driven, nothing written
    with pytest.raises(PribootError, match=message):
        load_agent(spec)


def test_agent_config_and_file_errors_are_one_line(tmp_path, capsys):
    out = str(tmp_path / "r.json")
    assert main(["drive", "--agent", f"{tmp_path}/none.py:A", "--out", out]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["drive", "--agent", EXAMPLE_SPEC, "--agent-config", str(tmp_path / "nope.json"), "--out", out]) == 2
    assert "--agent-config: no such file" in capsys.readouterr().err
    assert main(["drive", "--agent", "blind", "--agent-config", str(EXAMPLE), "--out", out]) == 2
    assert "--agent-config is for your own agent" in capsys.readouterr().err
    (tmp_path / "plain.py").write_text(StandStillSource)
    config = tmp_path / "c.json"
    config.write_text("{}")
    assert main(["drive", "--agent", f"{tmp_path}/plain.py:A", "--agent-config", str(config), "--out", out]) == 2
    assert "has no setup(config_path)" in capsys.readouterr().err
    assert not Path(out).exists()


StandStillSource = (
    "from priboot.sim.vehicle import SpeedSteer\n"
    "class A:\n    def reset(self, town, path): pass\n"
    "    def act(self, frame): return SpeedSteer(0.0, 0.0)\n"
)


def test_drive_takes_an_agent_file_and_its_config(tmp_path, monkeypatch):
    config = tmp_path / "cfg.json"
    config.write_text(json.dumps({"speed_share": 0.6}))
    out = tmp_path / "results.json"
    monkeypatch.chdir(EXAMPLE.parents[1])  # a path relative to where it runs, as a user types it
    args = ["drive", "--agent", "examples/my_agent.py:CarefulFollower", "--agent-config", str(config),
            "--town", "grid", "--min-length-m", "150", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    results = json.loads(out.read_text())
    assert results["priboot"]["agent"] == "CarefulFollower" and results["priboot"]["agent_config"] == str(config)
    assert results["sensors"] == ["user.frame"]
    (record,) = results["_checkpoint"]["records"]
    assert record["scores"]["score_route"] > 50.0  # it drives: the route is mostly completed


def _tiny_suite(tmp_path, grid_routes) -> Path:
    routes = tuple(replace(r, id=f"r{i}") for i, r in enumerate(grid_routes[:2]))
    path = tmp_path / "tiny.json"
    save_suite(Suite("tiny", 1, "a test suite", (Condition("one", "two grid routes", routes),)), path)
    return path


@pytest.mark.slow
def test_benchmark_loads_an_agent_file_in_its_spawned_workers_beside_a_built_in_agent(tmp_path, grid_routes, capsys):
    config = tmp_path / "cfg.json"
    config.write_text(json.dumps({"speed_share": 0.6}))
    out = tmp_path / "out"
    args = ["benchmark", "--agent", f"{EXAMPLE_SPEC},blind", "--agent-config", str(config), "--suite",
            str(_tiny_suite(tmp_path, grid_routes)), "--out", str(out), "--workers", "2", "--no-progress"]  # fmt: skip
    assert main(args) == 0
    rows = [line.split() for line in capsys.readouterr().out.splitlines() if line.startswith("one ")]
    assert [r[1] for r in rows] == ["CarefulFollower", "blind", "autopilot"]
    summary = json.loads((out / "CarefulFollower" / "summary.json").read_text())
    assert summary["conditions"]["one"]["routes"] == 2 and summary["agent_config"] == str(config)
    assert summary["agent"] == EXAMPLE_SPEC and not summary["crashed"]


@pytest.mark.slow
def test_the_python_api_benchmarks_an_agent_factory(tmp_path, grid_routes):
    from priboot.benchmark.api import benchmark_agent

    report = benchmark_agent(StandStill, str(_tiny_suite(tmp_path, grid_routes)), tmp_path / "out", workers=2,
                             progress=False)  # fmt: skip
    (agent,) = report.agents
    assert agent == "tests.test_user_agents:StandStill" or agent.endswith(":StandStill")
    figures = report.figures[agent]["one"]
    assert figures["routes"] == 2 and figures["rc"] < 5.0  # it stands still: the route is not completed
    assert report.autopilot["one"]["rc"] > 90.0
    with pytest.raises(PribootError, match="top level"):
        benchmark_agent(lambda: StandStill(), "small", tmp_path / "out2")


@pytest.mark.slow
def test_generate_drives_an_agent_file(tmp_path):
    from tests.jobs import small_job

    job = small_job(tmp_path, EXAMPLE_SPEC, ["measurements"], 1)
    assert main(["generate", str(job), "--no-progress"]) == 0
    manifest = json.loads((tmp_path / "data" / "manifest.json").read_text())
    assert manifest["frames"] > 0 and manifest["agent"] == EXAMPLE_SPEC


@pytest.mark.slow
def test_generate_takes_the_agent_and_its_config_on_the_command_line(tmp_path):
    from tests.jobs import small_job

    config = tmp_path / "cfg.json"
    config.write_text(json.dumps({"speed_share": 0.6}))
    job = small_job(tmp_path, "autopilot", ["measurements"], 1)
    args = ["generate", str(job), "--agent", EXAMPLE_SPEC, "--agent-config", str(config), "--seeds", "5,6"]
    assert main([*args, "--no-progress"]) == 0
    manifest = json.loads((tmp_path / "data" / "manifest.json").read_text())
    assert manifest["frames"] > 0 and manifest["agent"] == EXAMPLE_SPEC
    assert json.loads((tmp_path / "data" / "job.json").read_text())["job"]["routes"]["seeds"] == [5, 6]
