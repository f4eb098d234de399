import dataclasses
import math

import numpy as np
import pytest

from logs.errors import PribootError
from logs.frame import ActorClass, Actors, EgoState, Frame, RouteProgress, SignalLinks, SignalState
from priboot.bev import BevRenderer, check_raster, preset
from priboot.bev import static as static_module
from priboot.bev.config import BevConfig, Channel

YAW = 0.3


def ego_at(x, y, yaw, time_s=0.0, actors=None, signals=None, step=0):
    ego = EgoState(x, y, yaw, 0.0, 0.0, 0.0, 0.0, 4.6, 1.9)
    return Frame(step, time_s, ego, actors or Actors.empty(), signals or SignalLinks.empty(), RouteProgress(0, 100, 0))


def actors(rows):
    """rows: (class, x, y, yaw, length, width)"""
    return Actors(
        ids=np.array([f"a{i}" for i in range(len(rows))], dtype=str),
        actor_class=np.array([r[0] for r in rows], np.uint8),
        pose=np.array([r[1:4] for r in rows], float),
        velocity_mps=np.zeros((len(rows), 2)),
        extent_m=np.array([r[4:6] for r in rows], float),
        blue_light=np.zeros(len(rows), bool),
    )


def world_from_ego(x0, y0, yaw, forward_m, left_m):
    return (
        x0 + forward_m * math.cos(yaw) - left_m * math.sin(yaw),
        y0 + forward_m * math.sin(yaw) + left_m * math.cos(yaw),
    )


def channel(raster, config, name):
    return raster[config.channel_names.index(name)]


@pytest.fixture(scope="module")
def roach(grid_town):
    return BevRenderer(grid_town, preset("roach"))


def test_a_box_lands_on_the_expected_pixels_heading_up(roach):
    config = roach.config
    x0, y0 = 300.0, 300.0
    ax, ay = world_from_ego(x0, y0, YAW, 10.0, 0.0)
    frame = ego_at(x0, y0, YAW, actors=actors([(ActorClass.CAR, ax, ay, YAW, 4.0, 2.0)]))
    plane = channel(roach.render(frame), config, "vehicles")
    rows, cols = np.nonzero(plane)
    ppm = config.pixels_per_m
    ego_row, ego_col = config.ego_px
    # 10 m ahead = 50 px up; 4 m long = rows 40..60 px above the ego, 2 m wide = +-5 px
    assert rows.min() == pytest.approx(ego_row - 12 * ppm, abs=1)
    assert rows.max() == pytest.approx(ego_row - 8 * ppm, abs=1)
    assert cols.min() == pytest.approx(ego_col - 1 * ppm, abs=1)
    assert cols.max() == pytest.approx(ego_col + 1 * ppm, abs=1)
    # boundary pixels are included: at most one extra row and column
    assert 4 * ppm * 2 * ppm <= len(rows) <= (4 * ppm + 1) * (2 * ppm + 1)


def test_a_cone_shows_in_the_static_obstacles_channel_and_a_car_does_not(grid_town):
    renderer = BevRenderer(grid_town, preset("default-obstacles"))
    config = renderer.config
    x0, y0 = 300.0, 300.0
    cone = world_from_ego(x0, y0, YAW, 10.0, 0.0)
    car = world_from_ego(x0, y0, YAW, 20.0, 0.0)
    frame = ego_at(x0, y0, YAW, actors=actors([(ActorClass.STATIC, *cone, 0.0, 0.5, 0.5),
                                               (ActorClass.CAR, *car, YAW, 4.0, 2.0)]))  # fmt: skip
    raster = renderer.render(frame)
    ego_row, ego_col = config.ego_px
    ppm = config.pixels_per_m
    rows, cols = np.nonzero(channel(raster, config, "static_obstacles"))
    assert len(rows) and abs(rows.mean() - (ego_row - 10 * ppm)) <= 1 and abs(cols.mean() - ego_col) <= 1
    vehicles_rows, _ = np.nonzero(channel(raster, config, "vehicles"))
    assert vehicles_rows.min() < ego_row - 17 * ppm  # the car is a vehicle, and only that
    assert set(vehicles_rows.tolist()) >= set(rows.tolist())  # the cone stays in vehicles too, as in `default`
    assert config.channel_names[:-1] == preset("default").channel_names


def test_the_wide_pedestrians_preset_draws_a_person_at_least_a_metre_square_and_a_car_as_it_is(grid_town):
    x0, y0 = 300.0, 300.0
    person = world_from_ego(x0, y0, YAW, 10.0, 0.0)
    car = world_from_ego(x0, y0, YAW, 20.0, 0.0)
    frame = ego_at(x0, y0, YAW, actors=actors([(ActorClass.PEDESTRIAN, *person, YAW, 0.3, 0.5),
                                               (ActorClass.CAR, *car, YAW, 4.0, 2.0)]))  # fmt: skip
    drawn = {}
    for name in ("default", "default-wide-pedestrians"):
        renderer = BevRenderer(grid_town, preset(name))
        raster = renderer.render(frame)
        drawn[name] = (np.count_nonzero(channel(raster, renderer.config, "pedestrians")),
                       np.count_nonzero(channel(raster, renderer.config, "vehicles")))  # fmt: skip
    ppm = preset("default").pixels_per_m
    assert drawn["default"][0] < (1.0 * ppm) ** 2 <= drawn["default-wide-pedestrians"][0] <= (1.0 * ppm + 1) ** 2
    assert drawn["default"][1] == drawn["default-wide-pedestrians"][1]  # only people are widened
    assert preset("default-wide-pedestrians").channel_names == preset("default").channel_names
    # a config from before the field reads as drawn to scale; a bad width is refused, named
    legacy = {k: v for k, v in preset("default-wide-pedestrians").to_dict().items() if k != "pedestrian_min_m"}
    assert BevConfig.from_dict(legacy).pedestrian_min_m == 0.0
    with pytest.raises(PribootError, match="pedestrian_min_m"):
        dataclasses.replace(preset("default"), pedestrian_min_m=float("nan"))


def test_left_is_left_no_mirror_image(roach):
    x0, y0 = 300.0, 300.0
    lx, ly = world_from_ego(x0, y0, YAW, 0.0, 8.0)  # 8 m to the ego's left
    frame = ego_at(x0, y0, YAW, actors=actors([(ActorClass.PEDESTRIAN, lx, ly, 0.0, 1.0, 1.0)]))
    rows, cols = np.nonzero(channel(roach.render(frame), roach.config, "pedestrians"))
    assert cols.mean() == pytest.approx(roach.config.ego_px[1] - 8 * 5.0, abs=1.5)
    assert rows.mean() == pytest.approx(roach.config.ego_px[0], abs=1.5)


def test_overlapping_boxes_are_both_filled(roach):
    x0, y0 = 300.0, 300.0
    a = world_from_ego(x0, y0, YAW, 10.0, 0.0)
    b = world_from_ego(x0, y0, YAW, 11.0, 0.5)
    frame = ego_at(x0, y0, YAW, actors=actors([(0, *a, YAW, 4.0, 2.0), (0, *b, YAW, 4.0, 2.0)]))
    plane = channel(roach.render(frame), roach.config, "vehicles")
    row, col = roach.config.ego_px
    assert plane[int(row - 10.5 * 5), int(col)] == 255  # inside both boxes


def test_history_channels_show_past_poses_at_their_times(roach):
    x0, y0 = 300.0, 300.0
    drive = roach.start_drive(None)
    frames = []
    for step in range(21):  # an actor drives ahead at 2 m/s for 2 s while the ego stands
        t = 0.1 * step
        ax, ay = world_from_ego(x0, y0, YAW, 10.0 + 2.0 * t, 0.0)
        frame = ego_at(x0, y0, YAW, t, actors([(ActorClass.CAR, ax, ay, YAW, 1.0, 1.0)]), step=step)
        drive.observe(frame)
        frames.append(frame)
    raster = roach.render(frames[-1], drive)
    for name, t in (("vehicles@-1.5s", 0.5), ("vehicles@-1.0s", 1.0), ("vehicles@-0.5s", 1.5), ("vehicles", 2.0)):
        rows, _ = np.nonzero(channel(raster, roach.config, name))
        assert rows.mean() == pytest.approx(roach.config.ego_px[0] - (10.0 + 2.0 * t) * 5.0, abs=1.0), name


def _approach(town, stop_lines, row, back_m=12.0):
    """The ego on the stop line's lane, back_m before the line, facing it."""
    lane = town.lanes[stop_lines.lane_ids[row]]
    end, before = lane.shape_m[-1], lane.shape_m[-2]
    yaw = math.atan2(*(end - before)[::-1])
    x, y = end - back_m * np.array([math.cos(yaw), math.sin(yaw)])
    return float(x), float(y), yaw


@pytest.mark.parametrize(
    ("state", "shown"),
    [(SignalState.RED, "tl_red"), (SignalState.GREEN_PRIORITY, "tl_green"), (SignalState.YELLOW, "tl_yellow")],
)
def test_a_light_shows_on_its_stop_line_in_its_channel_only(grid_town, state, shown):
    renderer = BevRenderer(grid_town, preset("priboot"))
    lines = grid_town.signal_stop_lines
    x, y, yaw = _approach(grid_town, lines, 0)
    signals = SignalLinks(lines.tls_ids[:1], lines.link_index[:1], np.array([state], np.uint8))
    raster = renderer.render(ego_at(x, y, yaw, signals=signals))
    config = renderer.config
    rows, cols = np.nonzero(channel(raster, config, shown))
    assert len(rows) > 0
    assert rows.mean() == pytest.approx(config.ego_px[0] - 12.0 * config.pixels_per_m, abs=2)
    assert cols.mean() == pytest.approx(config.ego_px[1], abs=2)
    for other in {"tl_red", "tl_green", "tl_yellow"} - {shown}:
        assert not channel(raster, config, other).any(), other


def test_roach_traffic_light_values(grid_town, roach):
    lines = grid_town.signal_stop_lines
    x, y, yaw = _approach(grid_town, lines, 0)
    for state, value in ((SignalState.RED, 255), (SignalState.YELLOW, 170), (SignalState.GREEN_PRIORITY, 80)):
        signals = SignalLinks(lines.tls_ids[:1], lines.link_index[:1], np.array([state], np.uint8))
        plane = channel(roach.render(ego_at(x, y, yaw, signals=signals)), roach.config, "tl_stop_lines")
        assert set(np.unique(plane)) == {0, value}


def test_a_stop_sign_line_shows_in_its_channel(grid_town):
    base = preset("default")
    config = dataclasses.replace(base, name="static-stops", channels=(*base.channels, Channel("stop_signs")))
    renderer = BevRenderer(grid_town, config)
    x, y, yaw = _approach(grid_town, grid_town.stop_sign_lines, 0, back_m=10.0)
    rows, cols = np.nonzero(channel(renderer.render(ego_at(x, y, yaw)), config, "stop_signs"))
    near = np.abs(rows - (config.ego_px[0] - 10.0 * config.pixels_per_m)) <= 2
    assert near.any() and np.abs(cols[near] - config.ego_px[1]).min() <= 2


def _stop_line_ahead_px(drive, frame, back_m):
    """Pixels of the stop mask on the row of a stop line back_m ahead of the ego's centre."""
    config = drive.renderer.config
    rows, cols = np.nonzero(channel(drive.push(frame), config, "stop_signs_pending"))
    near = (np.abs(rows - (config.ego_px[0] - back_m * config.pixels_per_m)) <= 2) & (
        np.abs(cols - config.ego_px[1]) <= 4
    )
    return int(near.sum())


def _drive_to_stop_line(town, stop_speed_mps):
    """Frames of an ego that approaches stop line 0 at 5 m/s and, 4 m before it (its bumper in
    the stop zone), drives on at stop_speed_mps for a second."""
    frames, t = [], 0.0
    for back_m, speed in [(12.0, 5.0), (9.0, 5.0), (6.0, 5.0), (4.0, stop_speed_mps), (4.0, stop_speed_mps)]:
        x, y, yaw = _approach(town, town.stop_sign_lines, 0, back_m=back_m)
        frame = ego_at(x, y, yaw, time_s=t)
        frames.append((dataclasses.replace(frame, ego=dataclasses.replace(frame.ego, speed_mps=speed)), back_m))
        t += 0.5
    return frames


def test_the_stop_mask_hides_a_stop_line_once_the_ego_has_stopped_at_it(grid_town):
    renderer = BevRenderer(grid_town, preset("default"))
    drive = renderer.start_drive(None)
    seen = [_stop_line_ahead_px(drive, frame, back) for frame, back in _drive_to_stop_line(grid_town, 0.0)]
    assert all(n > 0 for n in seen[:3]), seen  # approaching: the line shows
    assert seen[3:] == [0, 0]  # stopped in the zone: it is obeyed, the mask drops it
    frame, back = _drive_to_stop_line(grid_town, 0.0)[0]
    # another drive on the same renderer has its own stops; time going back in one begins anew
    assert _stop_line_ahead_px(renderer.start_drive(None), frame, back) > 0
    assert _stop_line_ahead_px(drive, frame, back) > 0


def test_the_stop_mask_keeps_a_stop_line_the_ego_only_slowed_for(grid_town):
    drive = BevRenderer(grid_town, preset("default")).start_drive(None)
    seen = [_stop_line_ahead_px(drive, frame, back) for frame, back in _drive_to_stop_line(grid_town, 0.5)]
    assert all(n > 0 for n in seen), seen  # 0.5 m/s is not a stop (the leaderboard's 0.1 m/s)


def test_the_stop_mask_has_no_history_channels():
    with pytest.raises(PribootError, match="stop_signs_pending@-0.5s"):
        BevConfig("bad", (64, 64), 3.0, (50.0, 32.0), (Channel("stop_signs_pending", -0.5),))


def test_render_from_the_egos_own_pose_equals_the_plain_render(roach, grid_routes):
    from priboot.sim.agents import make_agent
    from priboot.sim.runner import drive_route

    frames = []
    drive_route(roach.town, grid_routes[0], make_agent("autopilot"), on_frame=frames.append)
    frame = frames[150]
    plain = roach.render(frame)
    posed = roach.render(frame, pose=(frame.ego.x_m, frame.ego.y_m, frame.ego.yaw_rad))
    np.testing.assert_array_equal(plain, posed)
    other = roach.render(frame, pose=(frame.ego.x_m + 1.0, frame.ego.y_m, frame.ego.yaw_rad + 0.2))
    assert not np.array_equal(plain, other)
    assert channel(plain, roach.config, "drivable")[int(roach.config.ego_px[0]), int(roach.config.ego_px[1])] == 255


def test_roach_preset_has_roachs_channel_order_and_values(roach):
    names = roach.config.channel_names
    hist = ("@-1.5s", "@-1.0s", "@-0.5s", "")
    assert names == (
        "drivable", "route", "lane_markings",
        *(f"vehicles{h}" for h in hist), *(f"pedestrians{h}" for h in hist), *(f"tl_stop_lines{h}" for h in hist),
    )  # fmt: skip
    assert roach.config.size_px == (192, 192) and roach.config.pixels_per_m == 5.0
    assert roach.config.size_px[0] - roach.config.ego_px[0] == 40
    raster = roach.render(ego_at(300.0, 245.0, 0.0))  # on a two-lane street of the grid
    assert raster.shape == (15, 192, 192) and raster.dtype == np.uint8
    assert set(np.unique(channel(raster, roach.config, "lane_markings"))) <= {0, 120, 255}


def test_static_layers_are_cached_in_memory_and_on_disk(grid_town, monkeypatch, tmp_path):
    monkeypatch.setenv("PRIBOOT_CACHE_DIR", str(tmp_path))
    config = preset("default")
    monkeypatch.setattr(static_module, "_memory", {})
    first = BevRenderer(grid_town, config)
    assert BevRenderer(grid_town, config).static is first.static
    assert list((tmp_path / "bev").glob("*.npz"))
    monkeypatch.setattr(static_module, "_memory", {})
    from_disk = BevRenderer(grid_town, config).static
    assert from_disk is not first.static
    np.testing.assert_array_equal(from_disk.image, first.static.image)


@pytest.mark.parametrize("preset_name", ["default", "roach"])
def test_a_city_drawn_in_tiles_renders_exactly_as_drawn_whole_with_bounded_memory(preset_name, monkeypatch):
    """A real city's static layers drawn in tiles on demand give the same pixels as the whole
    grid, from poses all over the town, with at most MAX_TILES tiles held."""
    from priboot.map.town import Town

    town = Town.load("sumo:braunschweig")
    config = preset(preset_name)
    monkeypatch.setattr(static_module, "_memory", {})
    assert BevRenderer(town, config, use_disk_cache=False).static.tiled  # a city of 1.6 x 2.1 km: tiled
    whole = static_module.static_layers(town, config, use_disk=False, tiled=False)
    tiles = static_module.TiledStaticLayers(town, config, max_tiles=4)
    renderer = BevRenderer(town, config, use_disk_cache=False)
    rng = np.random.default_rng(0)
    lanes = [lane for lane in town.lanes.values() if lane.is_vehicle_lane]
    for _ in range(60):
        lane = lanes[rng.integers(len(lanes))]
        x, y = lane.shape_m[rng.integers(len(lane.shape_m))] + rng.normal(0, 3, 2)
        m = renderer.raster_from_world((float(x), float(y), float(rng.uniform(-np.pi, np.pi))))
        expected, got = np.zeros(renderer._shape, np.uint8), np.zeros(renderer._shape, np.uint8)
        renderer.static = whole
        renderer._draw_static(expected, m)
        renderer.static = tiles
        renderer._draw_static(got, m)
        np.testing.assert_array_equal(got, expected)
        assert len(tiles._tiles) <= 4
    assert tiles.memory_bytes < whole.memory_bytes / 10


def test_bad_input_is_refused(roach):
    with pytest.raises(PribootError, match="unknown BEV preset 'carla'"):
        preset("carla")
    with pytest.raises(PribootError, match="unknown channel kind 'trees'"):
        BevConfig("x", (64, 64), 2.0, (32.0, 32.0), (Channel("trees"),))
    with pytest.raises(PribootError, match="invalid time offset"):
        BevConfig("x", (64, 64), 2.0, (32.0, 32.0), (Channel("drivable", -1.0),))
    with pytest.raises(PribootError, match="three finite numbers"):
        roach.render(ego_at(0.0, 0.0, 0.0), pose=(0.0, float("nan"), 0.0))
    with pytest.raises(PribootError, match=r"must be uint8 \(15, 192, 192\)"):
        check_raster(np.zeros((3, 192, 192), np.uint8), roach.config)


def test_on_the_route_only_the_light_of_the_routes_movement_shows(grid_town):
    from priboot.map.route_path import build_route_path

    lines = grid_town.signal_stop_lines
    to_edge = np.array([grid_town.lanes[ln].edge_id for ln in lines.to_lane_ids])
    rows_by_lane: dict[str, list[int]] = {}
    for row, lane in enumerate(lines.lane_ids.tolist()):
        rows_by_lane.setdefault(lane, []).append(row)
    lane, rows = next((ln, r) for ln, r in rows_by_lane.items() if len({to_edge[i] for i in r}) >= 2)
    taken, other = rows[0], next(r for r in rows if to_edge[r] != to_edge[rows[0]])
    renderer = BevRenderer(grid_town, preset("priboot"))
    on_route = renderer.start_drive(build_route_path(grid_town, [grid_town.lanes[lane].edge_id, to_edge[taken]]))
    x, y, yaw = _approach(grid_town, lines, taken)
    states = np.array([SignalState.GREEN_PRIORITY, SignalState.RED], np.uint8)
    signals = SignalLinks(lines.tls_ids[[taken, other]], lines.link_index[[taken, other]], states)
    frame = ego_at(x, y, yaw, signals=signals)
    raster = on_route.render(frame)
    assert channel(raster, renderer.config, "tl_green").any()
    assert not channel(raster, renderer.config, "tl_red").any()
    assert channel(renderer.render(frame), renderer.config, "tl_red").any()  # without a route every link shows
    assert not channel(on_route.render(frame), renderer.config, "tl_red").any()  # each drive keeps its own


def test_every_preset_renders_a_recorded_drive_exactly_as_before(grid_town):
    """Pixel identity on a recorded drive (grid, dense: vehicles, bicycles, pedestrians, an
    emergency vehicle, lights in every state and stop signs the ego stops at): the sha256 of
    every raster, recorded from the renderer of 2026-12-15. A faster renderer must match it; a
    change to what the BEV shows must re-record `fixtures/bev_drive_rasters.json` on purpose."""
    import hashlib
    import json
    from pathlib import Path

    from logs.mcap_log import read_log
    from priboot.map.route_path import build_route_path

    fixtures = Path(__file__).parent / "fixtures"
    expected = json.loads((fixtures / "bev_drive_rasters.json").read_text())
    meta, frames = read_log(fixtures / expected["log"])
    assert meta.network_hash == grid_town.network_hash and len(frames) == expected["frames"]
    path = build_route_path(grid_town, tuple(meta.route["edges"]), meta.route["start_offset_m"])
    for name, digest in expected["sha256"].items():
        drive = BevRenderer(grid_town, preset(name)).start_drive(path)
        h = hashlib.sha256()
        for frame in frames:
            h.update(drive.push(frame).tobytes())
        assert h.hexdigest() == digest, f"preset {name!r} no longer renders the recorded drive as before"
