"""Generated towns (`gen:<family>:<seed>`): every family builds the same bytes for a name, loads,
passes the built-in towns' checks, is driven by SUMO's driver, and works in routes, drive
and generation jobs (with a range of seeds)."""

from __future__ import annotations

import json

import pytest

from datagen.job import job_from_dict
from logs.errors import PribootError
from priboot.cli import main
from priboot.towns.generated import FAMILIES, expand_town_names, generated_recipe


@pytest.mark.slow
@pytest.mark.parametrize("family", FAMILIES)
def test_every_family_builds_the_same_bytes_and_sumos_driver_drives_it(family, tmp_path, capsys):
    from priboot.map.town import Town
    from priboot.sim.agents import make_agent
    from priboot.sim.routes import sample_routes
    from priboot.sim.runner import drive_route
    from priboot.towns.build import build_generated_town

    name = f"gen:{family}:3"
    first = build_generated_town(name).read_bytes()
    assert build_generated_town(name, force=True).read_bytes() == first  # one name, one network
    assert b"generated on" not in first[:300] and b'function="crossing"' in first
    town = Town.load(name)
    assert town.name == f"gen-{family}-3" and town.total_road_length_m > 1000
    types = {j.type for j in town.junctions.values()}
    assert {"traffic_light", "priority", "allway_stop"} <= types  # every control the built-in towns have
    (route,) = sample_routes(town, 1, 250.0, 0, "regular")
    result = drive_route(town, route, make_agent("autopilot"))
    assert result.completion_pct > 90 and result.end_reason != "vehicle_blocked"
    assert main(["towns", "show", name, "--out", str(tmp_path / "town.png")]) == 0
    assert (tmp_path / "town.png").read_bytes()[:4] == b"\x89PNG"


def test_seeds_give_different_towns_and_families_their_geometry():
    from priboot.map.town import Town

    a, b = Town.load("gen:irregular:1"), Town.load("gen:irregular:2")
    assert a.network_hash != b.network_hash
    assert generated_recipe("gen:oneway:1")[1].oneway_share > 0 and generated_recipe("gen:curved:1")[1].bow_m > 0
    oneway = Town.load("gen:oneway:1")
    pairs = {tuple(sorted(nodes)) for e, nodes in oneway.edge_nodes.items() if oneway.edge_function[e] == "normal"}
    directed = [nodes for e, nodes in oneway.edge_nodes.items() if oneway.edge_function[e] == "normal"]
    assert len(directed) < 2 * len(pairs)  # some streets carry one direction only


@pytest.mark.slow  # in the full suite; the fast set stays under 3 min
def test_names_and_ranges_and_their_errors(tmp_path, capsys):
    assert expand_town_names(("grid", "gen:grid:2-4")) == ("grid", "gen:grid:2", "gen:grid:3", "gen:grid:4")
    for bad, message in (("gen:maze:1", "unknown generated-town family 'maze'"), ("gen:grid", "gen:<family>:<seed>"),
                         ("gen:grid:x", "gen:<family>:<seed>")):  # fmt: skip
        assert main(["routes", "sample", "--town", bad, "--out", str(tmp_path / "r.json")]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and "\n" not in err
    with pytest.raises(PribootError, match="must go up"):
        job_from_dict({"routes": {"towns": ["gen:grid:5-1"]}})
    job = job_from_dict({"routes": {"towns": ["gen:radial:0-1"], "count": 1, "min_length_m": 200.0}})
    from datagen.tasks import plan_tasks

    tasks = plan_tasks(job)
    assert [t.route.town for t in tasks] == ["gen:radial:0", "gen:radial:1"]
    assert main(["routes", "sample", "--town", "gen:curved:4", "--count", "2", "--min-length-m", "200",
                 "--out", str(tmp_path / "r.json")]) == 0  # fmt: skip
    routes = json.loads((tmp_path / "r.json").read_text())["routes"]
    assert {r["town"] for r in routes} == {"gen:curved:4"}
    drive = ["drive", "--routes", str(tmp_path / "r.json"), "--agent", "blind", "--out", str(tmp_path / "d.json")]
    assert main(drive) == 0
    capsys.readouterr()
    assert main(["towns", "build", "gen:grid:2-3"]) == 0  # a range builds ahead
    built = capsys.readouterr().out
    assert "gen:grid:2: " in built and "gen:grid:3: " in built
