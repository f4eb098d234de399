"""Hardening III: a user's agent is untrusted code. It may block, exit, raise or return garbage;
priboot survives each, says so in one line naming the agent, the call, the step and the user's
own failing line, and keeps going where a batch job should."""

from __future__ import annotations

import json
import re
import textwrap

import pytest

from priboot.cli import main

HEAD = "import sys, time\nfrom priboot.sim.vehicle import SpeedSteer\n"


def _agent(tmp_path, name: str, body: str, top: str = "") -> str:
    """An agent file whose class A runs `body` as its act (reset does nothing)."""
    act = textwrap.indent(textwrap.dedent(body).strip("\n"), " " * 8)
    source = (f"{HEAD}{top}class A:\n    def reset(self, town, path):\n        pass\n\n"
              f"    def act(self, frame):\n{act}\n")  # fmt: skip
    path = tmp_path / f"{name}.py"
    path.write_text(source)
    return f"{path}:A"


AGENTS = {  # name: (top-level code, act's body, what the one line says)
    "blocks_in_act": ("", "time.sleep(1e9)", r"act at step 0 took longer than 1 s \(--agent-timeout-s\)"),
    "spins_in_act": ("", "while True:\n    pass", r"act at step 0 took longer than 1 s"),
    "swallows_the_limit_then_returns": (
        "", "try:\n    time.sleep(1e9)\nexcept BaseException:\n    pass\nreturn SpeedSteer(0.0, 0.0)",
        r"act at step 0 took longer than 1 s",
    ),
    "blocks_at_import": ("time.sleep(1e9)\n", "return SpeedSteer(0.0, 0.0)", r"loading .* took longer than 1 s"),
    "exits_in_act": ("", "sys.exit(3)", r"act at step 0 called sys.exit\(3\)"),
    "exits_at_import": ("sys.exit()\n", "return SpeedSteer(0.0, 0.0)", r"loading .* called sys.exit\(None\)"),
    "raises_in_act": ("", "x = {}\nreturn x['speed']",
                      r"act at step 0 failed: KeyError: 'speed' \(.*raises_in_act.py:\d+\)"),
    "returns_a_tuple": ("", "return (5.0, 0.0)", r"act at step 0 returned tuple .*must return a SpeedSteer or Control"),
    "returns_a_string": ("", "return 'fast'", r"act at step 0 returned str 'fast'"),
    "returns_strings_in_a_command": ("", "return SpeedSteer('5', '0')",
                                     r"returned SpeedSteer whose target_speed_mps='5', steer='0' is not a finite"),
    "returns_nan": ("", "return SpeedSteer(5.0, float('nan'))", r"returned SpeedSteer whose steer=nan is not a finite"),
    "returns_none": ("", "return None", r"act at step 0 returned NoneType"),
}  # fmt: skip


@pytest.mark.parametrize("name", sorted(AGENTS))
def test_drive_reports_a_misbehaving_agent_in_one_line_and_exits_2(name, tmp_path, capsys):
    top, body, message = AGENTS[name]
    spec = _agent(tmp_path, name, body, top)
    out = tmp_path / "results.json"
    args = ["drive", "--agent", spec, "--town", "grid", "--min-length-m", "100", "--agent-timeout-s", "1",
            "--out", str(out)]  # fmt: skip
    assert main(args) == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("priboot: error: agent ") and f"{name}.py" in lines[0], lines[0]
    assert re.search(message, lines[0]), lines[0]
    assert not out.exists()


def test_an_agent_that_exits_in_reset_or_is_sys_exit_itself_is_one_line(tmp_path, capsys):
    path = tmp_path / "exits_in_reset.py"
    path.write_text(HEAD + "class A:\n    def reset(self, town, path):\n        sys.exit(0)\n"
                           "    def act(self, frame):\n        return SpeedSteer(0.0, 0.0)\n")  # fmt: skip
    for spec, message in ((f"{path}:A", r"reset called sys.exit\(0\)"), ("sys:exit", r"exit\(\) called sys.exit")):
        assert main(["drive", "--agent", spec, "--town", "grid", "--out", str(tmp_path / "r.json")]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and re.search(message, err), err


def test_a_bad_timeout_is_one_line(tmp_path, capsys):
    spec = _agent(tmp_path, "fine", "return SpeedSteer(0.0, 0.0)")
    for value in ("0", "-1", "nan", "inf"):
        assert main(["drive", "--agent", spec, "--agent-timeout-s", value, "--out", str(tmp_path / "r.json")]) == 2
        assert "--agent-timeout-s must be a number of seconds > 0" in capsys.readouterr().err


@pytest.mark.slow
def test_generate_records_a_blocking_or_nan_agent_as_a_failed_route_and_goes_on(tmp_path, capsys):
    """Two routes: the agent drives the first it is given and blocks (then returns NaN) on the
    second; the job records that one as failed with the reason, keeps the other, exits 2."""
    spec = _agent(tmp_path, "second_route_fails", """
        if frame.step == 0:
            self.routes = getattr(self, "routes", 0) + 1
        if self.routes > 1 and frame.step == 5:
            time.sleep(1e9)
        return SpeedSteer(3.0, 0.0)
    """)
    nan_spec = _agent(tmp_path, "nan_at_step_7", """
        return SpeedSteer(3.0, float("nan") if frame.step == 7 else 0.0)
    """)
    for agent, reason in ((spec, "act at step 5 took longer than 1 s"),
                          (nan_spec, "act at step 7 returned SpeedSteer whose steer=nan")):  # fmt: skip
        out = tmp_path / f"data-{agent.rsplit('/', 1)[1].split('.')[0]}"
        job = tmp_path / "job.toml"
        job.write_text(f'out = "{out}"\nagent = "{agent.rsplit(":", 1)[0]}:A"\nworkers = 1\nretries = 0\n'
                       "agent_timeout_s = 1.0\n[routes]\ncount = 2\nmin_length_m = 100.0\n"
                       '[store]\nfields = ["measurements"]\n')  # fmt: skip
        assert main(["generate", str(job), "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert "Traceback" not in err and f"{1 if agent == spec else 2} routes failed" in err, err
        manifest = json.loads((out / "manifest.json").read_text())
        statuses = sorted(r["status"] for r in manifest["routes"])
        failed = [r for r in manifest["routes"] if r["status"] == "failed"]
        expected = ["completed", "failed"] if agent == spec else ["failed", "failed"]
        assert statuses == expected, statuses
        assert all(reason in r["error"] for r in failed), failed
        assert manifest["frames"] == sum(r["frames"] for r in manifest["routes"] if r["status"] == "completed")


@pytest.mark.slow
def test_generate_refuses_an_agent_that_exits_at_import_before_any_route(tmp_path, capsys):
    path = tmp_path / "exits.py"
    path.write_text("import sys\nsys.exit(0)\n")
    job = tmp_path / "job.toml"
    job.write_text(f'out = "{tmp_path / "data"}"\nagent = "{path}:A"\nworkers = 1\n[routes]\ncount = 1\n'
                   '[store]\nfields = ["measurements"]\n')  # fmt: skip
    assert main(["generate", str(job), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "called sys.exit(0)" in err and "Traceback" not in err
    assert not (tmp_path / "data" / "manifest.json").exists()


def test_the_python_api_limits_an_agent_off_the_main_thread_too(tmp_path):
    """An agent driven from a thread of the user's: the limit is an exception raised in that thread."""
    import threading

    from priboot.sim.agent_guard import AgentError, guarded

    errors = []

    def spin() -> None:
        try:
            guarded("'spinner'", "act at step 0", 0.3, None, lambda: [None for _ in iter(int, 1)])
        except AgentError as exc:
            errors.append(str(exc))

    thread = threading.Thread(target=spin)
    thread.start()
    thread.join(10)
    assert not thread.is_alive() and errors and "took longer than 0.3 s" in errors[0]


@pytest.mark.slow
def test_benchmark_lists_a_failing_agents_routes_and_goes_on(tmp_path, grid_routes, capsys):
    from dataclasses import replace

    from priboot.benchmark.suite import Condition, Suite, save_suite

    suite = tmp_path / "tiny.json"
    routes = tuple(replace(r, id=f"r{i}") for i, r in enumerate(grid_routes[:2]))
    save_suite(Suite("tiny", 1, "two grid routes", (Condition("one", "two grid routes", routes),)), suite)
    spec = _agent(tmp_path, "raises_on_r1", """
        if frame.step == 3 and self.path.length_m == self.lengths[1]:
            raise RuntimeError("my bug")
        return SpeedSteer(3.0, 0.0)
    """, top="LENGTHS = None\n")
    source = (tmp_path / "raises_on_r1.py").read_text().replace(
        "        pass\n", "        self.path = path\n        self.lengths = LENGTHS\n", 1)
    from priboot.map.route_path import build_route_path
    from priboot.map.town import Town

    town = Town.load("grid")
    lengths = [build_route_path(town, r.edges, r.start_offset_m).length_m for r in routes]
    (tmp_path / "raises_on_r1.py").write_text(source.replace("LENGTHS = None", f"LENGTHS = {lengths!r}"))
    args = ["benchmark", "--agent", spec, "--suite", str(suite), "--out", str(tmp_path / "out"), "--workers", "2",
            "--no-progress"]  # fmt: skip
    assert main(args) == 0
    captured = capsys.readouterr()
    assert re.search(r"route r1 .* failed, left out of the figures: agent .*act at step 3 failed: RuntimeError: my "
                     r"bug \(.*raises_on_r1.py:\d+\)", captured.err), captured.err  # fmt: skip
    assert re.search(r"one +A +1 \(\+1 failed\)", captured.out), captured.out
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert [c["route"] for c in summary["crashed"]] == ["r1"] and "my bug" in summary["crashed"][0]["error"]
