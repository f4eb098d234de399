"""Real-world networks that ship with SUMO (`sumo:<name>`): each loads as a Town, gets routes,
is driven by the autopilot with logs recorded, re-scored from the logs, rendered as BEV,
and gives a small dataset; plus the env on one of them, and a left-hand network."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from datagen.job import JobSpec, RouteSpec, StoreSpec
from priboot.cli import main
from priboot.towns.build import sumo_tool
from priboot.towns.sumo_networks import NETWORKS

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("name", sorted(NETWORKS))
def test_a_real_network_drives_records_scores_renders_and_generates(name, tmp_path, capsys):
    from datagen.generate import run_job
    from datagen.manifest import read_manifest
    from priboot.map.town import Town

    town_name = f"sumo:{name}"
    town = Town.load(town_name)
    assert town.total_road_length_m > 400 and town.vehicle_edges()
    xmin, ymin, xmax, ymax = town.road_bounds_m
    assert xmin >= town.bounds_m[0] - 1e-6 and xmax <= town.bounds_m[2] + 1e-6 and xmax > xmin and ymax > ymin

    logs, results = tmp_path / "logs", tmp_path / "drive.json"
    drive = ["drive", "--town", town_name, "--agent", "autopilot", "--count", "2", "--min-length-m", "150"]
    assert main([*drive, "--seed", "1", "--log-dir", str(logs), "--out", str(results)]) == 0
    driven = json.loads(results.read_text())["_checkpoint"]["records"]
    assert len(driven) == 2 and all(r["scores"]["score_route"] > 0 for r in driven)
    assert main(["score", str(logs), "--out", str(tmp_path / "score.json")]) == 0
    rescored = json.loads((tmp_path / "score.json").read_text())["_checkpoint"]["records"]
    assert [r["scores"] for r in rescored] == [r["scores"] for r in driven]  # a log scores as it was driven

    log = sorted(logs.glob("*.mcap"))[0]
    assert main(["bev", "render", str(log), "--out", str(tmp_path / "drive.mp4"), "--png", str(tmp_path / "png"),
                 "--every", "100"]) == 0  # fmt: skip
    assert (tmp_path / "drive.mp4").stat().st_size > 0 and list((tmp_path / "png").glob("*.png"))

    job = JobSpec(
        out=str(tmp_path / "data"), agent="autopilot", workers=1,
        routes=RouteSpec(towns=(town_name,), seeds=(2,), count=1, min_length_m=150.0),
        store=StoreSpec(fields=("bev", "measurements", "boxes"), every_n_steps=5),
    )  # fmt: skip
    report = run_job(job, progress=False)
    manifest = read_manifest(tmp_path / "data")
    assert not report.failed and manifest.routes[0].status == "completed" and manifest.frames > 0
    capsys.readouterr()


def test_the_env_runs_on_a_real_network():
    import gymnasium as gym

    import priboot.env  # noqa: F401

    env = gym.make("priboot/UrbanDrive-v0", town="sumo:braunschweig", route_length_m=150.0)
    try:
        obs, _ = env.reset(seed=0)
        for _ in range(20):
            obs, *_ = env.step(np.array([5.0, 0.0], np.float32))
        assert env.observation_space.contains(obs)
    finally:
        env.close()


def test_a_left_hand_network_and_one_without_sidewalks_run(tmp_path, capsys):
    net = tmp_path / "left.net.xml"
    subprocess.run([sumo_tool("netgenerate"), "--grid", "--grid.number", "3", "--grid.length", "120",
                    "--default.lanenumber", "2", "--lefthand", "-j", "traffic_light", "-o", str(net)],
                   check=True, capture_output=True)  # fmt: skip
    assert 'lefthand="true"' in net.read_text()[:3000]
    results = tmp_path / "left.json"
    args = ["drive", "--town", str(net), "--agent", "autopilot", "--count", "2", "--min-length-m", "150"]
    assert main([*args, "--seed", "0", "--out", str(results)]) == 0
    records = json.loads(results.read_text())["_checkpoint"]["records"]
    assert [r["status"] for r in records] == ["Completed"] * 2 or all(r["scores"]["score_route"] > 90 for r in records)
    err = capsys.readouterr().err
    assert err.count("has no sidewalks: its worlds run without pedestrians") == 1  # said once, not an error


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda d: sumo_network_file("game/rail/net.net.xml"), "has no road a passenger car may use"),
        (lambda d: "sumo:atlantis", "unknown SUMO network 'sumo:atlantis'"),
    ],
)
def test_unusable_networks_get_one_line(make, message, tmp_path, capsys):
    assert main(["routes", "sample", "--town", make(tmp_path), "--count", "1", "--out", str(tmp_path / "r.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err


def sumo_network_file(relative: str) -> str:
    import sumo

    return str(Path(sumo.SUMO_HOME) / "tools" / relative)


def test_import_osm_is_deterministic_and_gives_a_network_to_drive(tmp_path, capsys):
    import sumo

    from priboot.map.town import Town
    from priboot.sim.agents import make_agent
    from priboot.sim.routes import sample_routes
    from priboot.sim.runner import drive_route

    osm = Path(sumo.SUMO_HOME) / "tools" / "game" / "racing" / "spreewaldring.osm"  # the .osm SUMO ships
    first, second = tmp_path / "a.net.xml.gz", tmp_path / "b.net.xml"
    assert main(["towns", "import-osm", str(osm), "--out", str(first)]) == 0
    assert "km of road" in capsys.readouterr().out
    assert main(["towns", "import-osm", str(osm), "--out", str(second)]) == 0
    import gzip

    assert gzip.decompress(first.read_bytes()) == second.read_bytes()  # the same extract, the same bytes
    assert main(["towns", "import-osm", str(osm), "--out", str(tmp_path / "c.net.xml.gz")]) == 0
    assert (tmp_path / "c.net.xml.gz").read_bytes() == first.read_bytes()  # gzip without a time in it
    text = second.read_text()
    assert "generated on" not in text[:500] and 'function="crossing"' in text and 'function="walkingarea"' in text
    town = Town.load(str(first))
    assert town.vehicle_edges() and any(lane.is_sidewalk for lane in town.lanes.values())  # sidewalks guessed
    (route,) = sample_routes(town, 1, 150.0, 0, "regular", min_turns=0)  # a track: no turns to take
    result = drive_route(town, route, make_agent("autopilot"))
    assert result.completion_pct > 90
    capsys.readouterr()
    assert main(["towns", "import-osm", str(tmp_path / "none.osm"), "--out", str(tmp_path / "x.net.xml")]) == 2
    assert "none.osm does not exist" in capsys.readouterr().err
    (tmp_path / "bad.osm").write_text("<osm><node id='1' lat='x'/></osm>")
    assert main(["towns", "import-osm", str(tmp_path / "bad.osm"), "--out", str(tmp_path / "x.net.xml")]) == 2
    assert not (tmp_path / "x.net.xml").exists() and "bad.osm" in capsys.readouterr().err


def _shipped_network_files() -> list[str]:
    import sumo

    tools = Path(sumo.SUMO_HOME) / "tools"
    return sorted(str(p.relative_to(tools)) for p in tools.rglob("*.net.xml*") if p.name.endswith((".xml", ".gz")))


@pytest.mark.parametrize("relative", _shipped_network_files())
def test_every_network_sumo_ships_drives_or_says_in_one_line_why_not(relative, tmp_path, capsys):
    """Whatever a user brings: each network file in SUMO's tools/ either gives a route the
    autopilot drives, or a one-line error naming the network (no car roads, no route)."""
    network = sumo_network_file(relative)
    args = ["drive", "--town", network, "--agent", "autopilot", "--count", "1", "--min-length-m", "120"]
    code = main([*args, "--seed", "0", "--out", str(tmp_path / "r.json")])
    err = capsys.readouterr().err.strip().splitlines()
    if code == 0:
        (record,) = json.loads((tmp_path / "r.json").read_text())["_checkpoint"]["records"]
        assert record["scores"]["score_route"] > 0
    else:
        assert code == 2 and len([e for e in err if e.startswith("priboot: error")]) == 1
        assert Path(network).stem.split(".")[0] in err[-1] and "Traceback" not in "\n".join(err)
