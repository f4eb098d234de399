import gzip
import shutil

import numpy as np
import pytest

from logs.errors import PribootError
from priboot.map.town import Town
from priboot.towns import network_path, recipe_names
from priboot.towns.build import build_network_text, build_town
from priboot.towns.recipe import load_recipe

BUILTIN = ("arterial", "grid", "random", "spider")


def test_at_least_four_builtin_towns_each_a_distinct_network_with_signals_and_stop_junctions():
    assert set(BUILTIN) <= set(recipe_names())
    hashes = set()
    for name in BUILTIN:
        town = Town.load(name)
        assert sum(lane.is_vehicle_lane for lane in town.lanes.values()) >= 100, name
        assert len(set(town.signal_stop_lines.tls_ids.tolist())) >= 5, f"{name}: few traffic lights"
        assert len(town.stop_sign_lines) >= 10, f"{name}: few stop-sign lines"
        hashes.add(town.network_hash)
    assert len(hashes) == len(BUILTIN), "two built-in towns are the same network"


def test_town_builds_are_byte_identical():
    recipe = load_recipe("grid")
    first = build_network_text(recipe)
    assert first == build_network_text(recipe)
    assert "generated on" not in first  # the timestamped header is stripped


def test_cache_is_reused_and_rebuilt_when_the_recipe_changes(monkeypatch, tmp_path):
    monkeypatch.setenv("PRIBOOT_CACHE_DIR", str(tmp_path))
    path = build_town("grid")
    mtime = path.stat().st_mtime_ns
    assert build_town("grid") == path and path.stat().st_mtime_ns == mtime
    from priboot.towns import build as build_module

    original = build_module.load_recipe

    def edited(name):
        recipe = original(name)
        from dataclasses import replace

        return replace(recipe, source_text=recipe.source_text + "\n# edited\n")

    monkeypatch.setattr(build_module, "load_recipe", edited)
    rebuilt = build_town("grid")
    assert rebuilt != path and rebuilt.is_file()
    assert not path.exists()  # the stale build is removed


@pytest.mark.parametrize("name", BUILTIN)
def test_every_town_has_signals_stops_priority_sidewalks_and_crossings(name):
    town = Town.load(name)
    types = {j.type for j in town.junctions.values()}
    assert {"traffic_light", "priority", "allway_stop"} <= types
    functions = {ln.function for ln in town.lanes.values()}
    assert {"crossing", "walkingarea"} <= functions
    assert any(ln.is_sidewalk for ln in town.lanes.values())
    assert len(town.signal_stop_lines) > 0 and len(town.stop_sign_lines) > 0
    lane_counts = {sum(town.lanes[ln].is_vehicle_lane for ln in town.edge_lanes[e]) for e in town.vehicle_edges()}
    assert lane_counts <= {1, 2, 3} and len(lane_counts) >= 1


def test_towns_have_one_to_three_lanes_and_mixed_speed_limits():
    counts, speeds = set(), set()
    for name in BUILTIN:
        town = Town.load(name)
        for e in town.vehicle_edges():
            lanes = [town.lanes[ln] for ln in town.edge_lanes[e] if town.lanes[ln].is_vehicle_lane]
            counts.add(len(lanes))
            speeds.add(round(lanes[0].speed_limit_mps, 1))
    assert counts == {1, 2, 3}
    assert len(speeds) >= 3


def test_signal_stop_lines_lie_across_the_end_of_their_lane(grid_town):
    lines = grid_town.signal_stop_lines
    for seg, lane_id in zip(lines.segment_m[:20], lines.lane_ids[:20], strict=True):
        lane = grid_town.lanes[lane_id]
        np.testing.assert_allclose(seg.mean(axis=0), lane.shape_m[-1], atol=1e-9)
        assert np.linalg.norm(seg[1] - seg[0]) == pytest.approx(lane.width_m)
    assert set(grid_town.stop_sign_lines.kind) == {"stop", "allway_stop"}


def test_drivable_area_holds_lanes_not_sidewalks_or_open_ground(grid_town):
    area = grid_town.drivable_area
    vehicle_lanes = [ln for ln in grid_town.lanes.values() if ln.is_vehicle_lane and ln.function == "normal"]
    mids = np.array([ln.shape_m[0] + 0.5 * (ln.shape_m[-1] - ln.shape_m[0]) for ln in vehicle_lanes])
    assert area.contains(mids).all()
    sidewalks = [ln for ln in grid_town.lanes.values() if ln.is_sidewalk]
    sw_mids = np.array([ln.shape_m[0] + 0.5 * (ln.shape_m[-1] - ln.shape_m[0]) for ln in sidewalks])
    assert not area.contains(sw_mids).any()
    assert not area.contains(np.array([[-30.0, -30.0], [1e5, 0.0], [230.0, 230.0]])).any()  # outside, block interior


def test_footprint_query_is_vectorised_and_sees_a_car_leave_the_road(grid_town):
    lane = next(ln for ln in grid_town.lanes.values() if ln.is_vehicle_lane and ln.length_m > 50)
    d = lane.shape_m[-1] - lane.shape_m[0]
    yaw = np.arctan2(d[1], d[0])
    mid = lane.shape_m[0] + 0.5 * d
    normal = np.array([-np.sin(yaw), np.cos(yaw)])
    offsets = np.linspace(0.0, 40.0, 81)  # from the lane's centre out across the kerb, half a metre apart
    poses = np.array([[*(mid + o * normal), yaw] for o in offsets])
    extents = np.tile([4.6, 1.9], (len(poses), 1))
    fraction = grid_town.drivable_area.footprint_fraction(poses, extents)
    assert fraction.shape == (len(poses),)
    assert fraction[0] == pytest.approx(1.0) and fraction[-1] == pytest.approx(0.0)
    assert ((fraction > 0.0) & (fraction < 1.0)).any()  # a car astride the kerb is partly on the road
    area = grid_town.drivable_area
    one_by_one = [area.footprint_fraction(p[None], e[None])[0] for p, e in zip(poses, extents, strict=True)]
    np.testing.assert_array_equal(fraction, one_by_one)  # the batch is the same query, each pose alone


def test_a_large_drivable_raster_is_kept_on_disk_and_a_damaged_copy_is_drawn_again(grid_town, monkeypatch, tmp_path):
    import priboot.map.drivable as drivable

    monkeypatch.setenv("PRIBOOT_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(drivable, "DISK_CACHE_ABOVE_BYTES", 0)  # grid's 1 MB raster counts as large
    drawn = Town.load("grid").drivable_area
    (cached,) = (tmp_path / "drivable").iterdir()
    assert grid_town.network_hash[:16] in cached.name
    np.testing.assert_array_equal(drawn.bits, grid_town.drivable_area.bits)  # the same as drawn in memory
    monkeypatch.setattr(drivable.DrivableArea, "__init__", lambda *a: pytest.fail("drawn, not read from disk"))
    read = Town.load("grid").drivable_area
    np.testing.assert_array_equal(read.bits, drawn.bits)
    assert read.shape_px == drawn.shape_px and np.array_equal(read.origin_m, drawn.origin_m)
    assert read.contains(np.array([[1e6, 1e6]])).tolist() == [False]
    monkeypatch.undo()
    monkeypatch.setenv("PRIBOOT_CACHE_DIR", str(tmp_path))
    cached.write_bytes(cached.read_bytes()[:1000])  # cut short
    np.testing.assert_array_equal(Town.load("grid").drivable_area.bits, drawn.bits)


def test_unknown_town_lists_the_known_ones():
    with pytest.raises(PribootError, match="unknown town 'atlantis'; known towns: arterial, grid"):
        network_path("atlantis")


def test_network_files_are_accepted_by_path_plain_or_gzipped(tmp_path, grid_town):
    plain = tmp_path / "mytown.net.xml"
    shutil.copy(grid_town.path, plain)
    gz = tmp_path / "mytown.net.xml.gz"
    gz.write_bytes(gzip.compress(plain.read_bytes()))
    for path in (plain, gz):
        town = Town.load(str(path))
        assert town.name == "mytown"
        assert town.network_hash == grid_town.network_hash
        assert len(town.lanes) == len(grid_town.lanes)


def test_non_sumo_or_missing_network_files_are_refused(tmp_path):
    bad = tmp_path / "notes.net.xml"
    bad.write_text("<routes></routes>")
    with pytest.raises(PribootError, match="is not a SUMO network file"):
        Town.load(str(bad))
    with pytest.raises(PribootError, match="does not exist"):
        Town.load(str(tmp_path / "missing.net.xml"))
    broken = tmp_path / "broken.net.xml"
    broken.write_text('<net version="1.20"><edge id="a" ')
    with pytest.raises(PribootError, match="broken.net.xml"):
        Town.load(str(broken))
