"""The semantic camera, its depth and the range scan: what lies where the geometry says, near
things in front of far ones, lights in their state, and one-line errors for bad settings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from logs.errors import PribootError
from logs.frame import ActorClass, Actors, EgoState, Frame, RouteProgress, SignalLinks, SignalState
from priboot.camera.config import CameraConfig, Semantic
from priboot.camera.lidar import RangeScanner
from priboot.camera.render import SemanticCamera
from priboot.cli import main


def _straight_lane(town, min_length_m=70.0):
    """A car lane whose first 70 m run straight: (start point, heading, width)."""
    for lane in sorted(town.lanes.values(), key=lambda ln: ln.id):
        shape = lane.shape_m
        if lane.function == "normal" and "passenger" in lane.allowed and len(shape) == 2:
            d = shape[1] - shape[0]
            if np.hypot(*d) >= min_length_m:
                return shape[0], math.atan2(d[1], d[0]), lane.width_m
    raise AssertionError("no straight lane")


def _frame(x, y, yaw, cars=(), signals=None):
    """An ego at (x, y, yaw) and cars at (ahead_m, left_m) of it, all facing its way."""
    ego = EgoState(x, y, yaw, 0.0, 0.0, 0.0, 0.0, 4.6, 1.9)
    c, s = math.cos(yaw), math.sin(yaw)
    if cars:
        pose = np.array([[x + a * c - lft * s, y + a * s + lft * c, yaw] for a, lft in cars])
        actors = Actors(ids=np.array([f"v{i}" for i in range(len(cars))]),
                        actor_class=np.full(len(cars), ActorClass.CAR, np.uint8), pose=pose,
                        velocity_mps=np.zeros((len(cars), 2)), extent_m=np.tile([4.5, 1.8], (len(cars), 1)),
                        blue_light=np.zeros(len(cars), bool))  # fmt: skip
    else:
        actors = Actors.empty()
    return Frame(0, 0.0, ego, actors, signals or SignalLinks.empty(), RouteProgress(0.0, 0.0, 0.0))


@pytest.fixture(scope="module")
def lane_pose(grid_town):
    start, heading, width = _straight_lane(grid_town)
    x, y = start + 8.0 * np.array([math.cos(heading), math.sin(heading)])
    return float(x), float(y), heading, width


def test_the_road_lies_ahead_below_the_horizon_and_the_sky_above(grid_town, lane_pose):
    x, y, yaw, _ = lane_pose
    config = CameraConfig()
    image = SemanticCamera(grid_town, config).render(_frame(x, y, yaw))
    h, w = image.labels.shape
    assert (h, w) == (config.height_px, config.width_px)
    assert image.labels[h - 1, w // 2] == Semantic.ROAD
    assert image.labels[0, w // 2] == Semantic.SKY and image.depth_m[0, w // 2] == config.max_range_m
    # the bottom row's ray meets the flat ground where its angle below the horizontal says; its
    # depth is that point's distance along the optical axis
    pitch = math.radians(config.pitch_deg)
    below = pitch + math.atan((h - 0.5 - 0.5 * h) / config.focal_px)
    ahead_m = config.height_m / math.tan(below)
    expected = ahead_m * math.cos(pitch) + config.height_m * math.sin(pitch)
    assert image.depth_m[h - 1, w // 2] == pytest.approx(expected, rel=0.01)
    # markings: a lane line shows somewhere in the lower half
    assert (image.labels[h // 2 :] == Semantic.LANE_MARKING).any()


def test_a_car_ahead_is_drawn_at_its_depth_and_hides_a_car_behind_it(grid_town, lane_pose):
    x, y, yaw, _ = lane_pose
    config = CameraConfig()
    camera = SemanticCamera(grid_town, config)
    near = camera.render(_frame(x, y, yaw, cars=[(15.0, 0.0)]))
    labels, depth = near.labels, near.depth_m
    cars = np.argwhere(labels == Semantic.CAR)
    assert len(cars)
    # the car's rear face: 15 m ahead of the ego's centre, less half its length, less the mount
    rear_m = 15.0 - 2.25 - config.forward_m
    row, col = config.height_px // 2, config.width_px // 2  # the optical axis meets the rear face
    assert labels[row, col] == Semantic.CAR
    assert depth[row, col] == pytest.approx(rear_m * math.cos(math.radians(config.pitch_deg)), abs=0.15)
    assert depth[labels == Semantic.CAR].min() == pytest.approx(depth[row, col], abs=0.6)
    # a second car straight behind the first is hidden wherever the first is drawn
    both = camera.render(_frame(x, y, yaw, cars=[(15.0, 0.0), (30.0, 0.0)]))
    assert np.array_equal(both.labels == Semantic.CAR, (labels == Semantic.CAR) | (both.labels == Semantic.CAR))
    assert np.all(both.depth_m[labels == Semantic.CAR] == depth[labels == Semantic.CAR])
    far_only = camera.render(_frame(x, y, yaw, cars=[(30.0, 0.0)]))
    assert (far_only.labels == Semantic.CAR).sum() < (labels == Semantic.CAR).sum()  # farther, smaller


def test_a_car_beside_and_behind_the_camera_is_clipped_not_smeared(grid_town, lane_pose):
    x, y, yaw, width = lane_pose
    camera = SemanticCamera(grid_town)
    beside = camera.render(_frame(x, y, yaw, cars=[(3.0, width)]))  # alongside, its rear behind the lens
    assert (beside.labels == Semantic.CAR).any()
    left_half = beside.labels[:, : beside.labels.shape[1] // 2] == Semantic.CAR
    assert left_half.sum() > (beside.labels[:, beside.labels.shape[1] // 2 :] == Semantic.CAR).sum()
    for row in beside.labels == Semantic.CAR:  # solid, not the outline of its overlapping faces
        cols = np.flatnonzero(row)
        assert len(cols) == 0 or cols[-1] - cols[0] + 1 == len(cols)
    behind = camera.render(_frame(x, y, yaw, cars=[(-10.0, 0.0)]))
    assert not (behind.labels == Semantic.CAR).any()


def test_traffic_light_heads_show_their_state(grid_town):
    lines = grid_town.signal_stop_lines
    i = 0
    lane = grid_town.lanes[str(lines.lane_ids[i])]
    end, before = lane.shape_m[-1], lane.shape_m[-2]
    yaw = math.atan2(*(end - before)[::-1])
    x, y = end - 15.0 * np.array([math.cos(yaw), math.sin(yaw)])
    camera = SemanticCamera(grid_town)
    # every link of the approach in one state, as SUMO gives one per link
    same_tls = np.flatnonzero(lines.tls_ids == lines.tls_ids[i])
    for state, semantic in ((SignalState.RED, Semantic.LIGHT_RED), (SignalState.GREEN_PRIORITY, Semantic.LIGHT_GREEN)):
        signals = SignalLinks(tls_ids=lines.tls_ids[same_tls], link_index=lines.link_index[same_tls],
                              state=np.full(len(same_tls), state, np.uint8))  # fmt: skip
        image = camera.render(_frame(float(x), float(y), yaw, signals=signals))
        assert (image.labels == semantic).any(), state
        assert not (
            image.labels == (Semantic.LIGHT_GREEN if semantic == Semantic.LIGHT_RED else Semantic.LIGHT_RED)
        ).any()
    assert not (camera.render(_frame(float(x), float(y), yaw)).labels >= Semantic.LIGHT_RED).any()


def test_the_range_scan_meets_the_car_ahead_and_the_kerbs_beside(grid_town, lane_pose):
    x, y, yaw, width = lane_pose
    scanner = RangeScanner(grid_town, CameraConfig(lidar_beams=8))
    ranges = scanner.scan(_frame(x, y, yaw, cars=[(12.0, 0.0)]))
    assert ranges.shape == (8,) and ranges.dtype == np.float32
    assert ranges[0] == pytest.approx(12.0 - 2.25, abs=0.3)  # straight ahead: the car's rear
    assert ranges[2] < 3 * width and ranges[6] < 3 * width  # left and right: the kerbs, within a few lanes
    assert scanner.scan(_frame(x, y, yaw))[0] > ranges[0]


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"fov_deg": 200.0}, "fov_deg must be within"),
        ({"width_px": 0}, "width_px must be a positive integer"),
        ({"near_m": 90.0}, "near_m .* must be below max_range_m"),
        ({"height_m": float("nan")}, "height_m must be a finite number"),
    ],
)
def test_bad_camera_settings_are_one_line(values, message):
    with pytest.raises(PribootError, match=message):
        CameraConfig(**values)


def test_camera_show_writes_a_picture_and_refuses_a_bad_pose(tmp_path, lane_pose, capsys):
    import cv2

    x, y, yaw, _ = lane_pose
    out = tmp_path / "cam.png"
    at = f"{x},{y},{math.degrees(yaw)}"
    assert main(["camera", "show", "--town", "grid", "--at", at, "--width-px", "128", "--height-px", "64",
                 "--out", str(out)]) == 0  # fmt: skip
    picture = cv2.imread(str(out))
    assert picture.shape == (128, 512, 3)  # labels beside depth, each pixel 2 x 2
    assert main(["camera", "show", "--at", "1,2", "--out", str(tmp_path / "x.png")]) == 2
    assert "--at must be X,Y,YAW" in capsys.readouterr().err


def test_the_env_offers_the_camera_depth_and_range_scan_as_observations():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    import priboot.env  # noqa: F401 (registers priboot/UrbanDrive-v0)

    config = CameraConfig(width_px=64, height_px=32, lidar_beams=16)
    env = gym.make("priboot/UrbanDrive-v0", route_length_m=120.0, observations=("camera", "depth", "lidar",
                   "measurements"), camera=config)  # fmt: skip
    try:
        check_env(env.unwrapped, skip_render_check=True)
        obs, _ = env.reset(seed=2)
        assert set(obs) == {"camera", "depth", "lidar", "measurements"}
        assert obs["camera"].shape == (32, 64) and obs["depth"].dtype == np.float32 and obs["lidar"].shape == (16,)
        assert (obs["camera"] == Semantic.ROAD).any()
    finally:
        env.close()
    with pytest.raises(PribootError, match="observations must name some of"):
        gym.make("priboot/UrbanDrive-v0", observations=("radar",))


@pytest.mark.slow
def test_generate_stores_the_camera_and_the_scan_and_the_dataset_reads_them_back(tmp_path):
    from datagen.dataset import GeneratedDataset
    from tests.jobs import small_job

    out = tmp_path / "data"
    job = small_job(tmp_path, "autopilot", ["camera", "lidar", "frame"], 10)
    assert main(["generate", str(job), "--no-progress"]) == 0
    assert main(["dataset", "verify", str(out), "--no-progress"]) == 0
    data = GeneratedDataset(out)
    sample = data[len(data) // 2]
    labels, depth, ranges = sample["camera_labels"], sample["camera_depth"], sample["lidar"]
    assert labels.shape == (128, 256) and labels.dtype == np.uint8 and (labels == Semantic.ROAD).any()
    assert depth.dtype == np.float32 and depth.shape == labels.shape and ranges.shape == (360,)
    # what was stored is what the camera draws of the stored Frame (depth to the centimetre)
    from priboot.map.town import Town

    again = SemanticCamera(Town.load("grid")).render(sample["frame"])
    assert np.array_equal(again.labels, labels)
    assert np.allclose(again.depth_m, depth, atol=0.006)


def test_camera_render_writes_a_video_of_a_logs_drive(tmp_path):
    from pathlib import Path

    log = Path(__file__).parent / "fixtures" / "bev_drive.mcap"
    out, pngs = tmp_path / "cam.mp4", tmp_path / "frames"
    args = ["camera", "render", str(log), "--out", str(out), "--png", str(pngs), "--every", "200",
            "--width-px", "64", "--height-px", "32"]  # fmt: skip
    assert main(args) == 0
    assert out.stat().st_size > 1000 and len(list(pngs.iterdir())) >= 2
    assert main(args) == 2  # an existing output is replaced only with --overwrite
    assert main([*args, "--overwrite"]) == 0


def test_a_box_across_the_near_plane_drawn_before_others_leaves_them_drawn(grid_town, lane_pose):
    """Far to near by their middles: a long truck alongside, cut at the near plane, comes before
    a car just ahead; the car is still drawn from its own corners."""
    from dataclasses import replace

    x, y, yaw, width = lane_pose
    frame = _frame(x, y, yaw, cars=[(6.0, width), (4.0, 0.0)])
    extent = frame.actors.extent_m.copy()
    extent[0] = (16.0, 2.5)  # the truck: its middle farther than the car's, its rear behind the lens
    actors = replace(frame.actors, extent_m=extent, actor_class=np.array([ActorClass.TRUCK, ActorClass.CAR], np.uint8))
    image = SemanticCamera(grid_town).render(replace(frame, actors=actors))
    assert (image.labels == Semantic.TRUCK).any()
    assert image.labels[image.labels.shape[0] // 2, image.labels.shape[1] // 2] == Semantic.CAR


def test_a_frames_picture_does_not_depend_on_where_the_camera_looked_before(grid_town, lane_pose):
    """The ground is sampled from a window drawn around the camera: one drawn for a pose 300 m
    away, then moved here, gives the picture a fresh camera gives."""
    x, y, yaw, width = lane_pose
    here = _frame(x, y, yaw, cars=[(12.0, 0.0)])
    travelled = SemanticCamera(grid_town)
    for step_m in range(0, 300, 7):  # the windows are drawn again on the way
        travelled.render(_frame(x - 300.0 + step_m, y + 0.3 * step_m, yaw + 0.01 * step_m))
    fresh = SemanticCamera(grid_town).render(here)
    assert np.array_equal(travelled.render(here).labels, fresh.labels)
    assert (fresh.labels == Semantic.LANE_MARKING).any() or (fresh.labels == Semantic.ROAD).all()


def test_each_ground_pixel_shows_what_lies_under_its_centre_ray(grid_town, lane_pose):
    """Every ground pixel's label is that of the ground point its centre's ray meets, as the
    town's own polygons say (checked near the car, where the raster is 5 cm)."""
    from priboot.camera.scene import ground_polygons
    from priboot.map.scanline import fill_spans, polygon_spans

    x, y, yaw, _ = lane_pose
    camera = SemanticCamera(grid_town)
    labels = camera.render(_frame(x, y, yaw)).labels
    rows = np.arange(labels.shape[0] - 12, labels.shape[0])  # the nearest rows: ground 2-3 m ahead
    cols = np.arange(labels.shape[1])
    rr, cc = np.meshgrid(rows, cols, indexing="ij")
    h = np.stack([cc.ravel(), rr.ravel(), np.ones(rr.size)], 1) @ camera.world_from_pixel(camera.camera_pose(
        _frame(x, y, yaw).ego)).T  # fmt: skip
    ground = h[:, :2] / h[:, 2:3]
    # the expected label: the last class (in painting order) whose polygon holds the point, on a 1 cm grid
    g = ground_polygons(grid_town)
    cell, lo = 0.01, ground.min(axis=0) - 1.0
    size = np.ceil((ground.max(axis=0) + 1.0 - lo) / cell).astype(int)
    expected_grid = np.full((size[1], size[0]), Semantic.TERRAIN, np.uint8)
    for k in range(len(g.semantic)):
        poly = (g.vertices_m[g.start[k] : g.start[k + 1]] - lo) / cell
        if (poly.max(axis=0) < 0).any() or (poly.min(axis=0) > size).any():
            continue
        fill_spans(expected_grid, polygon_spans([poly]), int(g.semantic[k]))
    at = np.floor((ground - lo) / cell).astype(int)
    expected = expected_grid[at[:, 1], at[:, 0]]
    agree = np.mean(labels[rr.ravel(), cc.ravel()] == expected)
    assert agree > 0.985, agree  # a 5 cm cell against a 1 cm one: only edges may differ
    assert set(np.unique(expected)) >= {Semantic.ROAD}


def test_a_stop_sign_shows_to_its_approach_and_not_from_behind(grid_town):
    """On a stop-controlled approach the sign stands at the kerb beside the stop line, facing
    the traffic that must stop; seen from beyond it, its back shows nothing."""
    lines = grid_town.stop_sign_lines
    lane = grid_town.lanes[str(lines.lane_ids[0])]
    end, before = lane.shape_m[-1], lane.shape_m[-2]
    direction = (end - before) / np.hypot(*(end - before))
    heading = math.atan2(direction[1], direction[0])
    approach = SemanticCamera(grid_town).render(_frame(*(end - 15.0 * direction), heading))
    signs = np.argwhere(approach.labels == Semantic.STOP_SIGN)
    assert len(signs) and signs[:, 1].mean() > approach.labels.shape[1] / 2  # on the right, as the kerb is
    assert approach.depth_m[approach.labels == Semantic.STOP_SIGN].min() == pytest.approx(14.0, abs=2.5)
    beyond = SemanticCamera(grid_town).render(_frame(*(end + 12.0 * direction), heading + math.pi))
    assert not (beyond.labels == Semantic.STOP_SIGN).any()
