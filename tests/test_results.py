"""The results file: leaderboard keys and forms, read back with nothing but json; the CLI."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from metrics.events import Infraction
from metrics.events import InfractionKind as K
from metrics.monitor import RouteOutcome
from metrics.results import score_outcome, write_results
from metrics.rules import rule_set
from priboot.cli import main


def outcome(route_id, completed, events, completion=100.0, length=2000.0):
    return RouteOutcome(route_id, "grid", length, completion, completed, tuple(events), 120.0, 1200,
                        np.zeros((2, 2)), np.zeros((2, 2)))  # fmt: skip


def ev(kind, pct=None, distance=None):
    return Infraction(kind, 10.0, 1.0, 2.0, "x", other_id="v1", other_class="car", percentage=pct, distance_m=distance)


def test_results_file_has_the_leaderboard_layout(tmp_path):
    routes = [
        score_outcome(outcome("a", True, []), rule_set("lb2"), 1.0),
        score_outcome(
            outcome("a", True, [ev(K.COLLISION_VEHICLE), ev(K.OUTSIDE_ROUTE_LANES, 5.0, 100.0)]), rule_set("lb2"), 1.0
        ),  # fmt: skip
        score_outcome(outcome("b", False, [ev(K.VEHICLE_BLOCKED)], completion=25.0), rule_set("lb2"), 1.0),
    ]
    write_results(tmp_path / "results.json", routes, rule_set("lb2"), 1.0)
    data = json.loads((tmp_path / "results.json").read_text())
    records = data["_checkpoint"]["records"]
    assert [r["route_id"] for r in records] == ["RouteScenario_0_rep0", "RouteScenario_1_rep1", "RouteScenario_2_rep0"]
    assert all(re.fullmatch(r"RouteScenario_\d+_rep\d+", r["route_id"]) for r in records)
    assert [r["status"] for r in records] == ["Perfect", "Completed", "Failed - Agent got blocked"]
    second = records[1]
    assert second["scores"] == {"score_route": 100.0, "score_penalty": 0.57, "score_composed": 57.0}
    assert second["infractions"]["collisions_vehicle"] == [
        "Agent collided against object with type=car and id=v1 at (x=1.000, y=2.000, z=0.0)"
    ]
    assert float(second["infractions"]["outside_route_lanes"][0].split(" ")[8]) == 100.0
    assert second["num_infractions"] == 2 and second["meta"]["route_length"] == 2000.0
    assert set(second["infractions"]) >= {"collisions_pedestrian", "collisions_layout", "red_light", "stop_infraction",
                                         "route_dev", "vehicle_blocked", "route_timeout", "min_speed_infractions",
                                         "yield_emergency_vehicle_infractions", "scenario_timeouts"}  # fmt: skip
    assert second["irs"] == pytest.approx(100.0 * np.exp(-0.5 * 0.4) * 0.95)
    overall = data["_checkpoint"]["global_record"]
    assert overall["scores_mean"]["score_composed"] == pytest.approx((100.0 + 57.0 + 25.0) / 3)
    assert overall["status"] == "Failed" and overall["meta"]["exceptions"][0][0] == "RouteScenario_2_rep0"
    km = 2.0 + 2.0 + 0.5
    assert overall["infractions"]["collisions_vehicle"] == pytest.approx(round(1 / km, 3))
    assert overall["infractions"]["outside_route_lanes"] == pytest.approx(0.1)  # km outside, as the leaderboard
    assert data["_checkpoint"]["progress"] == [3, 3] and data["entry_status"] == "Finished" and data["eligible"]
    assert len(data["values"]) == len(data["labels"]) == 15
    assert data["priboot"]["rules"] == "lb2"


def test_priboot_score_replays_logs_and_rejects_bad_ones(tmp_path, grid_town, grid_routes, capsys):
    from logs.mcap_log import LogMetadata, LogWriter
    from priboot import __version__
    from priboot.sim.agents import make_agent
    from priboot.sim.routes import route_to_dict
    from priboot.sim.runner import drive_route

    route = grid_routes[2]
    meta = LogMetadata(grid_town.name, grid_town.network_hash, route_to_dict(route), route.density, route.seed, 0.1,
                       "blind", __version__, source="closed-loop")  # fmt: skip
    logs = tmp_path / "logs"
    with LogWriter(logs / "a.mcap", meta) as writer:
        drive_route(grid_town, route, make_agent("blind"), on_frame=writer.write)
    (logs / "broken.mcap").write_bytes(b"not a log")
    out, plot = tmp_path / "results.json", tmp_path / "routes.png"
    assert main(["score", str(logs), "--out", str(out), "--plot", str(plot), "--rules", "bench2drive"]) == 0
    printed = capsys.readouterr()
    assert "broken.mcap" in printed.err and "RouteScenario_0_rep0" in printed.out and "mean" in printed.out
    data = json.loads(out.read_text())
    assert len(data["_checkpoint"]["records"]) == 1 and data["priboot"]["rules"] == "bench2drive"
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    before = out.read_bytes()
    assert main(["score", str(logs / "broken.mcap"), "--out", str(out), "--overwrite"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("priboot: error:") and "broken.mcap" in err and "\n" not in err
    assert out.read_bytes() == before  # a failed run leaves the earlier results whole
    assert main(["score", str(logs / "a.mcap"), "--rules", "lb7", "--out", str(out), "--overwrite"]) == 2
    assert "lb7" in capsys.readouterr().err
