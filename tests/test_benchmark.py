"""`priboot benchmark`: a suite's conditions driven by an agent, results files per condition,
the autopilot beside it (stored or fresh); the shipped suites load; bad suites are one line."""

from __future__ import annotations

import json

import pytest

from priboot.benchmark.suite import Condition, Suite, load_suite, save_suite, suite_names
from priboot.cli import main


def test_the_shipped_suites_load_and_hold_every_condition():
    assert {"small", "standard"} <= set(suite_names())
    assert sum(len(c.routes) for c in load_suite("standard").conditions) == 154
    small = load_suite("small")
    names = [c.name for c in small.conditions]
    assert names == ["train-towns-regular", "train-towns-dense", "unseen-town-random", "generated-towns",
                     "held-out-real-networks"]  # fmt: skip
    assert all(c.autopilot is not None and c.autopilot["routes"] == len(c.routes) for c in small.conditions)
    towns = {r.town for c in small.conditions for r in c.routes}
    assert "random" in towns and {"sumo:berlin-southeast", "sumo:braunschweig"} <= towns
    assert len({t for t in towns if t.startswith("gen:")}) >= 6


@pytest.mark.slow
def test_a_suite_is_driven_and_written_per_condition_beside_the_autopilot(tmp_path, grid_routes, capsys):
    from dataclasses import replace

    short = [replace(r, id=f"r{i}") for i, r in enumerate(grid_routes[:2])]
    suite = Suite(
        "tiny",
        3,
        "a test suite",
        (
            Condition("one", "two grid routes", tuple(short)),
            Condition("two", "one at dense", (replace(short[0], density="dense"),)),
        ),
    )
    path = tmp_path / "tiny.json"
    save_suite(suite, path)
    out = tmp_path / "out"
    assert main(["benchmark", "--agent", "blind", "--suite", str(path), "--out", str(out), "--no-progress"]) == 0
    printed, paired = capsys.readouterr().out.split("\n\npaired DS differences")
    assert "suite tiny v3" in printed and printed.count("blind") == 2 and printed.count("autopilot") == 2
    assert "blind - autopilot" in paired  # both drove: the driver-by-driver difference is printed too
    summary = json.loads((out / "summary.json").read_text())
    assert summary["autopilot"] == "fresh" and summary["conditions"]["one"]["routes"] == 2
    for name, n in (("one", 2), ("two", 1)):
        results = json.loads((out / f"{name}.json").read_text())
        assert len(results["_checkpoint"]["records"]) == n and results["priboot"]["condition"] == name
        assert results["sensors"] and results["priboot"]["suite_version"] == 3
    # the blind agent runs red lights and stop signs: the table shows it, the autopilot's row does not
    assert summary["conditions"]["one"]["ds"] < summary["autopilot_conditions"]["one"]["ds"]


@pytest.mark.slow
def test_several_agents_drive_the_same_routes_in_one_run(tmp_path, grid_routes, capsys):
    from dataclasses import replace

    suite = Suite("pair", 1, "a test suite", (Condition("one", "one grid route", (replace(grid_routes[0], id="r0"),)),))
    path = tmp_path / "pair.json"
    save_suite(suite, path)
    out = tmp_path / "out"
    from priboot.expert.checkpoint import DEFAULT_CHECKPOINT

    # the checkpoint goes to the expert only; each agent drives once however often it is named
    args = ["benchmark", "--agent", "expert,labeller", "--agent", "expert", "--checkpoint", str(DEFAULT_CHECKPOINT),
            "--suite", str(path), "--out", str(out)]  # fmt: skip
    assert main([*args, "--no-progress"]) == 0
    rows = [line.split() for line in capsys.readouterr().out.splitlines() if line.startswith("one ")]
    assert [r[1] for r in rows] == ["expert", "labeller", "autopilot"]  # each agent, then the reference
    for agent in ("expert", "labeller"):
        summary = json.loads((out / agent / "summary.json").read_text())
        assert summary["agent"] == agent and summary["conditions"]["one"]["routes"] == 1
        results = json.loads((out / agent / "one.json").read_text())
        assert results["priboot"]["agent"] == agent
    assert json.loads((out / "expert" / "summary.json").read_text())["checkpoint"] == str(DEFAULT_CHECKPOINT)
    assert not (out / "summary.json").exists()
    assert main(["benchmark", "--agent", ",", "--suite", str(path), "--out", str(out)]) == 2
    assert "--agent names no agent" in capsys.readouterr().err
    assert main(["benchmark", "--agent", "blind", "--checkpoint", "x.pt", "--suite", str(path), "--out", str(out)]) == 2
    assert "--checkpoint is for the expert agent, not blind" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{", "cannot be read as JSON"),
        ('{"format": "other"}', "is not a priboot-suite file"),
        (
            '{"format": "priboot-suite", "version": 1, "name": "x", "suite_version": 1, "conditions": []}',
            "conditions must be named uniquely",
        ),
        (
            '{"format": "priboot-suite", "version": 1, "name": "x", "suite_version": 1, "conditions": '
            '[{"name": "c", "routes": [{"id": "../a", "town": "grid", "edges": ["e"]}]}]}',
            "cannot name a file",
        ),
    ],
)
def test_bad_suites_get_one_line(tmp_path, capsys, content, message):
    path = tmp_path / "suite.json"
    path.write_text(content)
    assert main(["benchmark", "--suite", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and str(path) in err and "\n" not in err
    assert main(["benchmark", "--suite", "longest6", "--out", str(tmp_path / "o")]) == 2
    assert "unknown benchmark suite 'longest6'" in capsys.readouterr().err


@pytest.mark.slow
def test_the_labeller_drives_itself_in_drive_and_in_a_generation_job(tmp_path, capsys):
    from datagen.generate import run_job
    from datagen.job import JobSpec, RouteSpec, StoreSpec

    results = tmp_path / "labeller.json"
    assert main(["drive", "--agent", "labeller", "--count", "1", "--min-length-m", "200", "--seed", "2",
                 "--out", str(results)]) == 0  # fmt: skip
    (record,) = json.loads(results.read_text())["_checkpoint"]["records"]
    assert record["scores"]["score_route"] > 90 and json.loads(results.read_text())["priboot"]["agent"] == "labeller"
    job = JobSpec(
        out=str(tmp_path / "data"),
        agent="labeller",
        workers=1,
        routes=RouteSpec(count=1, min_length_m=150.0, seeds=(3,)),
        store=StoreSpec(fields=("measurements",)),
    )
    report = run_job(job, progress=False)  # fmt: skip
    assert not report.failed and report.manifest.routes[0].status == "completed"
    capsys.readouterr()
    assert main(["drive", "--agent", "labeller", "--checkpoint", "x.pt"]) == 2
    assert "--checkpoint is for the expert agent" in capsys.readouterr().err


def crash_on_second_route(job):
    """A worker that dies as SUMO's segfault does, on one route; drives the others."""
    import os

    from priboot.benchmark.run import _drive

    if job[3]["id"] == "r1":
        os._exit(139)
    return _drive(job)


@pytest.mark.slow
def test_a_route_that_crashes_its_worker_is_left_out_and_the_run_goes_on(grid_routes):
    from dataclasses import replace

    from priboot.benchmark.run import drive_conditions

    routes = tuple(replace(r, id=f"r{i}") for i, r in enumerate(grid_routes[:3]))
    crashed: list = []
    driven = drive_conditions((Condition("c", "", routes),), ("blind",), "", 2, False, crashed, crash_on_second_route)
    assert [s.outcome.route_id for s in driven[("c", "blind")]] == ["r0", "r2"]
    assert crashed == [{"condition": "c", "agent": "blind", "route": "r1", "town": routes[1].town}]


@pytest.mark.slow
def test_repetitions_drive_each_route_with_other_seeds_and_pair_the_drivers(tmp_path, grid_routes, capsys):
    from dataclasses import replace

    from priboot.benchmark.repetitions import repetition_seed
    from priboot.benchmark.suite import Condition, Suite, save_suite

    routes = tuple(replace(r, id=f"r{i}") for i, r in enumerate(grid_routes[:2]))
    suite = tmp_path / "tiny.json"
    dense = tuple(replace(r, density="dense") for r in routes)  # conditions share route ids, as the suites' do
    save_suite(Suite("tiny", 1, "", (Condition("one", "", routes), Condition("two", "", dense))), suite)
    out = tmp_path / "out"
    args = ["benchmark", "--agent", "blind", "--suite", str(suite), "--out", str(out), "--repetitions", "2",
            "--no-progress"]  # fmt: skip
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "2 repetitions" in printed and "blind - autopilot" in printed
    results = json.loads((out / "one.json").read_text())
    records = results["_checkpoint"]["records"]
    assert [r["priboot_route_id"] for r in records] == ["r0_rep0", "r0_rep1", "r1_rep0", "r1_rep1"]
    assert [r["route_id"] for r in records] == ["RouteScenario_0_rep0", "RouteScenario_0_rep1", "RouteScenario_2_rep0",
                                                "RouteScenario_2_rep1"]  # the leaderboard's: route index, repetition
    from priboot.sim.routes import route_from_dict

    driven = {r["id"]: route_from_dict(r) for c in json.loads((out / "suite.json").read_text())["conditions"]
              for r in c["routes"]}  # fmt: skip
    assert driven["r0_rep0"].seed == routes[0].seed and driven["r0_rep1"].seed == repetition_seed(routes[0].seed, 1)
    assert driven["r0_rep1"].seed != routes[0].seed
    summary = json.loads((out / "summary.json").read_text())
    one = summary["conditions"]["one"]
    assert one["routes"] == 4 and one["repetitions"] == 2 and len(one["ds_by_repetition"]) == 2
    assert one["ds"] == pytest.approx(sum(one["ds_by_repetition"]) / 2, abs=0.02)
    paired = summary["paired"]["autopilot"]
    assert paired["one"]["pairs"] == paired["two"]["pairs"] == 4 and paired["suite"]["pairs"] == 8
    for name in ("one", "two"):  # paired within each condition: the difference of its means
        theirs, auto = summary["conditions"][name], summary["autopilot_conditions"][name]
        assert paired[name]["mean"] == pytest.approx(theirs["ds"] - auto["ds"], abs=0.02)
    assert paired["suite"]["mean"] == pytest.approx((paired["one"]["mean"] + paired["two"]["mean"]) / 2, abs=0.02)


def test_bad_repetitions_and_a_suite_without_routes_are_one_line(tmp_path, capsys):
    for value in ("0", "-2"):
        assert main(["benchmark", "--repetitions", value, "--out", str(tmp_path / "o")]) == 2
        assert "--repetitions must be a whole number >= 1" in capsys.readouterr().err
    empty = tmp_path / "empty.json"
    empty.write_text(json.dumps({"format": "priboot-suite", "version": 1, "name": "empty", "suite_version": 1,
                                 "conditions": [{"name": "one", "routes": []}]}))  # fmt: skip
    assert main(["benchmark", "--suite", str(empty), "--out", str(tmp_path / "o")]) == 2
    assert "hold routes" in capsys.readouterr().err and not (tmp_path / "o").exists()


def test_the_validation_suite_is_the_standard_suites_twin_on_routes_and_seeds_of_its_own():
    """Levers are ranked on `validation`; `standard` is the test: the two share their conditions
    and sizes, and no route, traffic seed or generated town."""
    validation, standard = load_suite("validation"), load_suite("standard")
    assert [c.name for c in validation.conditions] == [c.name for c in standard.conditions]
    assert [len(c.routes) for c in validation.conditions] == [len(c.routes) for c in standard.conditions]
    assert all(c.autopilot is not None for c in validation.conditions)

    def drives(suite):
        return {(r.town, r.edges, r.start_offset_m, r.seed) for c in suite.conditions for r in c.routes}

    assert not drives(validation) & drives(standard)
    assert not {r.seed for c in validation.conditions for r in c.routes} & {
        r.seed for c in standard.conditions for r in c.routes}  # fmt: skip
    generated = {r.town for c in validation.conditions for r in c.routes if r.town.startswith("gen:")}
    assert generated and all(int(t.rsplit(":", 1)[1]) >= 2000 for t in generated)  # training: below 1000
    assert not generated & {r.town for c in standard.conditions for r in c.routes}
    training_seeds = {*range(100, 106), 200, *(s * 1000 + r for s in range(10) for r in range(1, 10))}
    assert not {r.seed for c in validation.conditions for r in c.routes} & training_seeds
    # the paired difference this suite is sized for: ~300 drives at --repetitions 2
    assert 2 * sum(len(c.routes) for c in validation.conditions) >= 300


def _results_file(folder, condition: str, ds_by_route: dict[str, float]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    records = [{"priboot_route_id": r, "scores": {"score_composed": ds}} for r, ds in ds_by_route.items()]
    (folder / f"{condition}.json").write_text(json.dumps({"_checkpoint": {"records": records}}))


def test_paired_compares_two_runs_drive_by_drive_and_refuses_a_folder_without_results(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "paired.py"
    _results_file(tmp_path / "lever", "regular", {"a_rep0": 80.0, "a_rep1": 90.0, "b_rep0": 70.0})
    _results_file(tmp_path / "base", "regular", {"a_rep0": 70.0, "a_rep1": 86.0, "b_rep0": 70.0, "c_rep0": 5.0})
    run = subprocess.run([sys.executable, str(script), str(tmp_path / "lever"), str(tmp_path / "base"),
                          "--names", "lever,base"], capture_output=True, text=True, check=True)  # fmt: skip
    regular = next(line.split() for line in run.stdout.splitlines() if line.startswith("regular"))
    # only the three drives both made: differences +10, +4, 0
    assert regular[1:5] == ["3", "80.0", "75.3", "+4.67"]
    missing = subprocess.run([sys.executable, str(script), str(tmp_path / "nothing"), str(tmp_path / "base")],
                             capture_output=True, text=True)  # fmt: skip
    assert missing.returncode != 0 and "nothing holds no benchmark results" in missing.stderr.strip()
    assert len(missing.stderr.strip().splitlines()) == 1
