import json

import pytest

from logs.errors import PribootError
from priboot.map.route_path import build_route_path
from priboot.sim.routes import Route, load_routes, sample_routes, save_routes, validate_route


def test_sampled_routes_are_connected_long_enough_and_turn(grid_town, grid_routes):
    assert len(grid_routes) == 4
    for route in grid_routes:
        validate_route(grid_town, route)
        directions = [grid_town.successors[a][b] for a, b in zip(route.edges, route.edges[1:], strict=False)]
        assert "t" not in directions
        assert any(d in "lrLR" for d in directions)
        assert len(set(route.edges)) == len(route.edges)
        assert build_route_path(grid_town, route.edges, route.start_offset_m).length_m >= 350.0


def test_sampling_is_deterministic_for_a_seed(grid_town, grid_routes):
    assert sample_routes(grid_town, 4, 350.0, seed=3) == grid_routes
    assert sample_routes(grid_town, 4, 350.0, seed=4) != grid_routes


def test_route_path_follows_the_route_lanes(grid_town, grid_routes):
    route = grid_routes[0]
    path = build_route_path(grid_town, route.edges, route.start_offset_m)
    lanes = [grid_town.lanes[ln] for ln in path.lane_ids]
    assert [ln.edge_id for ln in lanes] == list(route.edges)
    start = path.point_at(path.start_m)
    s, offset = path.project(start)
    assert s == pytest.approx(0.0, abs=1e-6) and offset == pytest.approx(0.0, abs=1e-6)


def test_route_file_round_trip(tmp_path, grid_routes):
    path = tmp_path / "routes.json"
    save_routes(grid_routes, path)
    assert load_routes(path) == grid_routes
    data = json.loads(path.read_text())
    assert data["format"] == "priboot-routes" and data["version"] == 2


def test_broken_link_names_the_route_and_the_edges(grid_town, grid_routes):
    route = grid_routes[0]
    broken = Route(id="bad-1", town="grid", edges=(route.edges[0], route.edges[2]))
    with pytest.raises(
        PribootError,
        match=rf"route 'bad-1': broken link, edge '{route.edges[0]}' does not connect to '{route.edges[2]}'",
    ):
        validate_route(grid_town, broken)
    with pytest.raises(PribootError, match="edge 'nope' is not in town"):
        validate_route(grid_town, Route(id="bad-2", town="grid", edges=("nope",)))


ONE = '{"format": "priboot-routes", "version": 1, "routes": [{"id": "a", "town": "grid", "edges": ["x"]%s}]}'


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{not json", "is not valid JSON"),
        ('{"format": "other"}', "is not a priboot route set"),
        ('{"format": "priboot-routes", "version": 9, "routes": []}', "unsupported version 9"),
        (
            '{"format": "priboot-routes", "version": 1, "routes": [{"id": "a", "town": "grid"}]}',
            "route #0 lacks 'edges'",
        ),
        (
            ONE % ', "density": "rush"',
            "unknown density 'rush'",
        ),
        (
            ONE % ', "speed": 3',
            "unknown key",
        ),
        ('{"format": "priboot-routes", "version": 1, "routes": []}', "holds no routes"),
        ('{"format": "priboot-routes", "version": 1, "routes": 5}', '"routes" must be a list'),
        (ONE.replace('"id": "a"', '"id": null') % "", "non-empty string id, got None"),
        (ONE.replace('"id": "a"', '"id": "../x"') % "", "cannot name a file"),
        (ONE.replace('"id": "a"', '"id": "/abs/x"') % "", "cannot name a file"),
        (ONE.replace('"id": "a"', '"id": "%s"' % ("r" * 101)) % "", "longer than 100 bytes"),
        (ONE % ', "seed": -1', "seed must be an integer within 0-2147483647, got -1"),
        (ONE % f', "seed": {2**70}', "seed must be an integer within 0-2147483647"),
        (ONE % ', "seed": 1.5', "seed must be an integer"),
        (ONE % ', "start_offset_m": NaN', "start_offset_m must be finite"),
        (ONE % ', "start_offset_m": "5"', "start_offset_m must be a number"),
    ],
)
def test_malformed_route_files_are_refused_with_the_file_named(tmp_path, content, message):
    path = tmp_path / "routes.json"
    path.write_text(content)
    with pytest.raises(PribootError, match=message) as info:
        load_routes(path)
    assert str(path) in str(info.value)


def test_a_start_offset_beyond_the_first_edge_is_refused(grid_town, grid_routes):
    from dataclasses import replace

    from priboot.sim.routes import validate_route

    with pytest.raises(PribootError, match="start_offset_m 1000000000.0 is beyond its first edge"):
        validate_route(grid_town, replace(grid_routes[0], start_offset_m=1e9))


def test_impossible_sampling_request_says_what_to_change(grid_town):
    with pytest.raises(PribootError, match="shorter --min-length-m"):
        sample_routes(grid_town, 2, min_length_m=1e6, seed=0, max_tries=20)
