"""The expert: samples, perturbations, privileged labels, model, checkpoints, training, driving."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from logs.errors import PribootError
from logs.frame import ActorClass, Actors, EgoState, Frame, RouteProgress, SignalLinks, SignalState
from logs.mcap_log import read_log
from priboot.bev.config import preset
from priboot.expert.features import LAYOUT, MEASUREMENT_SIZE, navigation_command, to_ego_frame, to_world_frame
from priboot.expert.model import ExpertNet, ModelConfig
from priboot.expert.path import PATH_DISTANCES_M, PATH_POINTS, compose_path, recovery_m, recovery_offsets
from priboot.expert.policy import steer_along_path
from priboot.expert.samples import SampleConfig, decompress_raster, samples_from_log
from priboot.sim.vehicle import VehicleParams

BEV = preset("default")


@pytest.fixture(scope="module")
def small_logs(tmp_path_factory, grid_town, grid_routes):
    from priboot.sim.recorder import profile_for, record_route

    directory = tmp_path_factory.mktemp("expert-logs")
    return [record_route(grid_town, route, profile_for(5, i), directory / f"{route.id}.mcap").path
            for i, route in enumerate(grid_routes[:2])]  # fmt: skip


def test_samples_have_the_shapes_the_centre_line_path_and_the_logged_speed_as_labels(small_logs):
    config = SampleConfig(perturb_fraction=0.0)
    samples = samples_from_log(small_logs[0], BEV, config)
    meta, frames = read_log(small_logs[0])
    assert len(samples) == len(range(0, len(frames) - 10, 2))  # every 2nd frame with 1 s logged after it
    raster = decompress_raster(samples.rasters[0], BEV)
    assert raster.shape == (len(BEV.channels), *BEV.size_px) and raster.dtype == np.uint8
    assert samples.measurements.shape == (len(samples), MEASUREMENT_SIZE)
    assert samples.path_offsets.shape == (len(samples), PATH_POINTS)
    k = 100  # sample k is frame 2k
    frame = frames[2 * k]
    # the path label is the ego's offset from the centre line, faded out (the labeller's own)
    expected = recovery_offsets(frame.route.lateral_offset_m, frame.ego.speed_mps)
    np.testing.assert_allclose(samples.path_offsets[k], expected, atol=1e-6)
    assert samples.target_speed[k] == pytest.approx(frames[2 * k + 10].ego.speed_mps)  # the logs' speed 1 s on
    # the speed profile: the logged speeds 0.5, 1, 1.5 and 2 s on
    expected_profile = [frames[2 * k + n].ego.speed_mps for n in (5, 10, 15, 20)]
    np.testing.assert_allclose(samples.speed_profile[k], expected_profile, rtol=1e-6)
    # past the log's end, the profile holds the last logged speed
    np.testing.assert_allclose(samples.speed_profile[-1, -1], frames[-1].ego.speed_mps, rtol=1e-6)
    assert samples.measurements[k, 0] == pytest.approx(frame.ego.speed_mps / 10.0)
    assert samples.measurements[k, LAYOUT.command_start :].sum() == 1.0  # one navigation command
    # the route points the measurements carry are the route's centre line ahead, in the ego frame
    route = LAYOUT.route_points(samples.measurements[k])
    assert route[0, 1] == pytest.approx(-frame.route.lateral_offset_m, abs=0.05)  # the ego's projection
    gaps = np.linalg.norm(np.diff(route, axis=0), axis=1)
    np.testing.assert_allclose(gaps, 1.5, atol=0.05)  # 1.5 m apart along the line


@pytest.mark.slow  # in the full suite; the fast set stays under 3 min
def test_perturbed_copies_are_labelled_from_their_own_offset_to_the_centre_line(small_logs):
    config = SampleConfig(perturb_fraction=1.0, lateral_m=1.0, heading_deg=12.0)
    samples = samples_from_log(small_logs[0], BEV, config)
    meta, frames = read_log(small_logs[0])
    plain = samples_from_log(small_logs[0], BEV, SampleConfig(perturb_fraction=0.0))
    assert samples.perturbed.sum() > 50 and np.all(samples.weight[samples.perturbed] == config.perturbed_weight)
    plain_rows = np.flatnonzero(~samples.perturbed)
    for row in np.flatnonzero(samples.perturbed)[:40]:
        k = int(np.searchsorted(plain_rows, row)) - 1
        frame = frames[2 * k]
        offset, dyaw = samples.perturbation[row]
        yaw = frame.ego.yaw_rad
        pose = (frame.ego.x_m - offset * math.sin(yaw), frame.ego.y_m + offset * math.cos(yaw), yaw + dyaw)
        # the composed path, back in the world from the perturbed pose, starts beside the ego and
        # ends on the route's centre line once the offset has faded
        path = to_world_frame(compose_path(LAYOUT.route_points(samples.measurements[row]), samples.path_offsets[row]),
                              *pose)  # fmt: skip
        start = frame.route.lateral_offset_m + offset
        assert samples.path_offsets[row, 0] == pytest.approx(start, abs=0.15)
        if recovery_m(frame.ego.speed_mps) <= PATH_DISTANCES_M[-1]:
            assert abs(samples.path_offsets[row, -1]) < 1e-6
        assert np.all(np.isfinite(path))
    assert len(plain) == (~samples.perturbed).sum()


def test_recovery_offsets_fade_smoothly_over_two_seconds_at_the_egos_speed():
    assert recovery_m(0.0) == 6.0 and recovery_m(5.0) == 10.0 and recovery_m(40.0) == 30.0
    offsets = recovery_offsets(1.0, 5.0)  # fades over 10 m: gone from the 7th point (10.5 m) on
    assert 0.9 < offsets[0] < 1.0 and np.all(np.diff(offsets) <= 0) and np.all(offsets[6:] == 0.0)
    np.testing.assert_array_equal(recovery_offsets(0.0, 5.0), 0.0)


def test_a_zero_offset_path_is_the_route_centre_line_itself():
    """The network cannot cut a corner by mistake: no offset is the centre line, whatever the bend."""
    angles = np.linspace(0.0, math.pi / 2, 11)  # a quarter circle of radius 10 m, 1.57 m apart
    route = np.stack([10.0 * np.sin(angles), 10.0 - 10.0 * np.cos(angles)], axis=1)
    np.testing.assert_allclose(compose_path(route, np.zeros(10)), route[1:], atol=1e-6)
    left = compose_path(route, np.full(10, 1.0))  # 1 m to the left is 1 m nearer the bend's centre
    np.testing.assert_allclose(np.hypot(left[:, 0], left[:, 1] - 10.0), 9.0, atol=0.02)


def test_navigation_commands_come_from_the_route_turns(grid_town, grid_routes):
    from priboot.map.route_path import build_route_path

    path = build_route_path(grid_town, grid_routes[0].edges, 5.0)
    entry, direction = path.turns[0]
    expected = {"l": 1, "r": 2, "s": 3}[direction]
    assert navigation_command(path, entry - path.start_m - 10.0) == expected
    assert navigation_command(path, entry - path.start_m - 60.0) == 0


def test_pure_pursuit_steers_along_the_path():
    v = VehicleParams()
    straight = np.array([[1.5 * k, 0.0] for k in range(1, 11)])
    assert steer_along_path(straight, 10.0, v) == pytest.approx(0.0)
    left = np.array([[1.5 * k, 0.05 * (1.5 * k) ** 2] for k in range(1, 11)])
    assert steer_along_path(left, 10.0, v) > 0.05
    assert steer_along_path(left * [1, -1], 10.0, v) < -0.05
    assert steer_along_path(np.zeros((4, 2)), 0.0, v) == 0.0  # no path: wheels straight


def _frame_on_route(frame: Frame, path, s_m: float, speed: float, actors=None, signals=None) -> Frame:
    from dataclasses import replace

    p, q = path.point_at(path.start_m + s_m), path.point_at(path.start_m + s_m + 1.0)
    yaw = math.atan2(q[1] - p[1], q[0] - p[0])
    ego = replace(frame.ego, x_m=float(p[0]), y_m=float(p[1]), yaw_rad=yaw, speed_mps=speed)
    route = replace(frame.route, distance_along_m=s_m, lateral_offset_m=0.0)
    return replace(frame, ego=ego, route=route, actors=actors or Actors.empty(), signals=signals or SignalLinks.empty())


def test_round_routes_reach_every_town_in_turn_when_towns_outnumber_them():
    from priboot.expert.rounds import round_route_counts

    rounds = [round_route_counts(15, 12, r) for r in (1, 2, 3)]
    assert all(sum(c) == 12 and set(c) <= {0, 1} for c in rounds)
    assert all(any(c[k] for c in rounds[:2]) for k in range(15))  # two rounds cover all 15 towns
    assert round_route_counts(3, 12, 1) == [4, 4, 4]
    assert sorted(round_route_counts(3, 13, 2)) == [4, 4, 5]


def test_bootstrapping_labels_follow_the_driver_model_for_gaps_and_stop_lines(grid_town, grid_routes):
    from priboot.expert.labels import MIN_GAP_M, STOP_LINE_MARGIN_M, DriverModelLabeller
    from priboot.expert.samples import TARGET_SPEED_INDEX
    from priboot.sim.routes import Route
    from priboot.sim.world import EgoDriver, World

    route = Route(**{**grid_routes[0].__dict__, "density": "empty"})
    with World(grid_town, route, EgoDriver.EXTERNAL) as world:
        labeller = DriverModelLabeller(world, grid_town, world.path)

        def speed_1s(frame):  # the label's target speed: its profile's speed 1 s ahead
            return float(labeller.label(frame)[1][TARGET_SPEED_INDEX])

        base = world.frame()
        path = world.path
        free = speed_1s(_frame_on_route(base, path, 20.0, 8.0))
        assert free > 8.0  # the open road: speed up towards the limit

        def with_leader(gap_m):  # a standing car gap_m ahead, bumper to bumper, in the lane's direction
            centre = path.point_at(path.start_m + 20.0 + gap_m + 4.6)
            ahead = path.point_at(path.start_m + 20.0 + gap_m + 5.6)
            yaw = math.atan2(ahead[1] - centre[1], ahead[0] - centre[0])
            car = Actors(np.array(["v"]), np.array([ActorClass.CAR], np.uint8), np.array([[*centre, yaw]]),
                         np.zeros((1, 2)), np.array([[4.6, 1.8]]), np.array([False]))  # fmt: skip
            return _frame_on_route(base, path, 20.0, 8.0, actors=car)

        accel = world.profile.accel_mps2

        def rolled(step):  # the driver model rolled forward 1 s at the world's 0.1 s step
            v, done = 8.0, 0.0
            for _ in range(10):
                v = max(0.0, min(v + accel * 0.1, step(v, done)))
                done += v * 0.1
            return v

        gap = 15.0
        offsets, profile = labeller.label(with_leader(gap))
        target = float(profile[TARGET_SPEED_INDEX])
        assert profile[0] > target > profile[-1]  # slowing down all the way for the standing car
        assert target == pytest.approx(rolled(lambda v, d: world.follow_speed_mps(v, gap - MIN_GAP_M - d, 0.0, 4.5)))
        assert target < 8.0 < free
        np.testing.assert_array_equal(offsets, 0.0)  # on the centre line: the path stays on it
        assert speed_1s(with_leader(2.0)) == pytest.approx(0.0, abs=0.3)  # too close: stop

        # a red light on the route's movement: the driver model's stop speed for the line
        lines = grid_town.signal_stop_lines
        rows, arcs = labeller._signal_rows, labeller._signal_progress_m
        row, arc = int(rows[np.argmin(arcs)]), float(arcs.min())
        signals = SignalLinks(lines.tls_ids[[row]], lines.link_index[[row]].astype(np.int32),
                              np.array([SignalState.RED], np.uint8))  # fmt: skip
        s = arc - 2.3 - 12.0  # front bumper 12 m before the line
        target = speed_1s(_frame_on_route(base, path, s, 8.0, signals=signals))
        assert target == pytest.approx(rolled(lambda v, d: world.stop_speed_mps(v, 12.0 - STOP_LINE_MARGIN_M - d)))
        assert target < 8.0
        green = SignalLinks(signals.tls_ids, signals.link_index, np.array([SignalState.GREEN_PRIORITY], np.uint8))
        on_green = speed_1s(_frame_on_route(base, path, s, 8.0, signals=green))
        unsignalled = speed_1s(_frame_on_route(base, path, s, 8.0))
        assert on_green == pytest.approx(unsignalled)  # green: only the road ahead (its bends) sets the speed
        assert on_green > target + 2.0


def _copied_logs(tmp_path, logs):
    """A logs directory of its own for a training run."""
    folder = tmp_path / "logs"
    folder.mkdir()
    for p in logs:
        (folder / p.name).write_bytes(p.read_bytes())
    return folder


@pytest.mark.slow
def test_a_tiny_training_run_lowers_the_loss_and_the_checkpoint_round_trips(tmp_path, small_logs):
    from priboot.expert.checkpoint import load_checkpoint
    from priboot.expert.train import TrainArgs, train

    logs = _copied_logs(tmp_path, small_logs)
    out = tmp_path / "tiny.pt"
    args = TrainArgs(logs=logs, out=out, epochs=3, patience=3, val_fraction=0.5, render_workers=1,
                     sample=SampleConfig(every=4, perturb_fraction=0.3))  # fmt: skip
    metrics = train(args)
    model, bev, record = load_checkpoint(out)
    assert record["curves"]["train"][-1] < record["curves"]["train"][0]
    assert bev == BEV and record["metrics"]["val_loss"] == pytest.approx(metrics["val_loss"])
    assert {d["name"] for d in record["training_data"]} == {p.name for p in small_logs}
    assert out.with_suffix(".png").read_bytes()[:4] == b"\x89PNG"
    x = torch.randint(0, 255, (2, len(bev.channels), *bev.size_px), dtype=torch.uint8)
    m = torch.rand(2, MEASUREMENT_SIZE)
    again, _, _ = load_checkpoint(out)
    with torch.no_grad():
        assert torch.equal(model(x, m)[0], again(x, m)[0])
    # The same seed trains the same weights, up to float rounding: with 2 threads, oneDNN's CPU
    # kernels do not promise bitwise-equal reductions (seen: differences up to 1.5e-4 in weights
    # of about 1e-2 once other tests had run before this one); another seed differs by ~1e-1.
    out2 = tmp_path / "tiny2.pt"
    train(TrainArgs(**{**args.__dict__, "out": out2}))
    second, _, _ = load_checkpoint(out2)
    for a, b in zip(model.state_dict().values(), second.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-2, atol=1e-3)


@pytest.mark.slow
def test_an_interrupted_training_run_resumes_where_it_stopped(tmp_path, small_logs, monkeypatch):
    from priboot.expert import resume
    from priboot.expert.checkpoint import load_checkpoint
    from priboot.expert.train import TrainArgs, train

    logs = _copied_logs(tmp_path, small_logs)
    args = TrainArgs(logs=logs, out=tmp_path / "whole.pt", epochs=3, patience=3, val_fraction=0.5, render_workers=1,
                     threads=1, sample=SampleConfig(every=4, perturb_fraction=0.3))  # fmt: skip
    train(args)
    whole, _, whole_record = load_checkpoint(args.out)

    cut = TrainArgs(**{**args.__dict__, "out": tmp_path / "cut.pt"})
    with pytest.raises(PribootError, match="no training state"):
        train(TrainArgs(**{**cut.__dict__, "resume": True}))
    save = resume.TrainingState.save

    def killed_after_first_epoch(self, progress):
        save(self, progress)
        raise KeyboardInterrupt

    monkeypatch.setattr(resume.TrainingState, "save", killed_after_first_epoch)
    with pytest.raises(KeyboardInterrupt):
        train(cut)
    monkeypatch.setattr(resume.TrainingState, "save", save)
    assert not cut.out.exists() and (tmp_path / "cut.pt.state" / "progress.pt").is_file()
    with pytest.raises(PribootError, match="another run"):
        train(TrainArgs(**{**cut.__dict__, "resume": True, "lr": 5e-4}))
    train(TrainArgs(**{**cut.__dict__, "resume": True}))
    resumed, _, record = load_checkpoint(cut.out)
    assert len(record["curves"]["train"]) == len(whole_record["curves"]["train"]) == 3
    # one thread: the resumed run's epochs 2 and 3 are the uninterrupted run's, weight for weight
    for a, b in zip(whole.state_dict().values(), resumed.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    assert record["curves"]["train"] == pytest.approx(whole_record["curves"]["train"], rel=1e-5)


@pytest.mark.slow
def test_a_run_cut_in_a_bootstrapping_round_resumes_without_driving_it_again(tmp_path, small_logs, monkeypatch):
    from priboot.expert import resume, rounds
    from priboot.expert.checkpoint import load_checkpoint
    from priboot.expert.train import TrainArgs, train

    logs = _copied_logs(tmp_path, small_logs)
    args = TrainArgs(logs=logs, out=tmp_path / "cut.pt", epochs=1, rounds=1, round_routes=1, round_epochs=2,
                     patience=3, val_fraction=0.5, render_workers=1, threads=1, speed_profile=True,
                     sample=SampleConfig(every=4, perturb_fraction=0.3))  # fmt: skip
    save, saves = resume.TrainingState.save, []

    def killed_in_the_round(self, progress):
        save(self, progress)
        saves.append((progress.phase, progress.phase_done, progress.fit is not None))
        if progress.phase == 1 and progress.fit is not None:  # after the round's first epoch
            raise KeyboardInterrupt

    monkeypatch.setattr(resume.TrainingState, "save", killed_in_the_round)
    with pytest.raises(KeyboardInterrupt):
        train(args)
    assert saves == [(0, True, False), (1, False, False), (1, False, True)]
    assert (tmp_path / "cut.pt.state" / "round-1.npz").is_file()
    monkeypatch.setattr(resume.TrainingState, "save", save)

    def no_driving(*a, **k):
        raise AssertionError("a resumed run drove a round it had already driven")

    monkeypatch.setattr(rounds, "rollout", no_driving)
    train(TrainArgs(**{**args.__dict__, "resume": True}))
    _, _, record = load_checkpoint(args.out)
    assert [r["round"] for r in record["rounds"]] == [1]
    assert len(record["curves"]["train"]) == 1 + 2  # behaviour cloning's epoch, the round's two
    round_samples = resume.TrainingState(args.out, {}).load_round(1)  # the labeller's profiles, kept
    assert round_samples.speed_profile.shape == (len(round_samples), 4) and round_samples.speed_profile.max() > 0
    assert round_samples.stop_m.shape == (len(round_samples),) and not np.isnan(round_samples.stop_m).all()


def test_bad_checkpoints_get_clear_errors(tmp_path):
    from priboot.expert.checkpoint import load_checkpoint, save_checkpoint

    with pytest.raises(PribootError, match="does not exist"):
        load_checkpoint(tmp_path / "none.pt")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"\x00garbage" * 10)
    with pytest.raises(PribootError, match="corrupt.pt"):
        load_checkpoint(corrupt)
    model = ExpertNet(ModelConfig(len(BEV.channels), *BEV.size_px, MEASUREMENT_SIZE, 4))
    mismatched = tmp_path / "roach.pt"
    save_checkpoint(mismatched, model, preset("roach"), {})
    with pytest.raises(PribootError, match="does not match its model's input"):
        load_checkpoint(mismatched)
    future = tmp_path / "future.pt"
    save_checkpoint(future, model, BEV, {"format_version": 99})
    with pytest.raises(PribootError, match="format version 99"):
        load_checkpoint(future)
    with pytest.raises(PribootError, match=r"BEV batch must be \(B, 16, 144, 144\)"):
        model(torch.zeros(1, 3, 144, 144, dtype=torch.uint8), torch.zeros(1, MEASUREMENT_SIZE))


def test_the_speed_profile_head_learns_in_training_and_leaves_what_drives_unchanged(tmp_path):
    from priboot.expert.checkpoint import load_checkpoint, save_checkpoint
    from priboot.expert.fit import TrainingBatch, loss_terms
    from priboot.expert.model import for_inference
    from priboot.expert.samples import SPEED_PROFILE_TIMES_S, TARGET_SPEED_INDEX

    torch.manual_seed(0)
    plain_config = ModelConfig(len(BEV.channels), *BEV.size_px, MEASUREMENT_SIZE, PATH_POINTS)
    config = ModelConfig(**{**plain_config.__dict__, "speed_profile_points": len(SPEED_PROFILE_TIMES_S)})
    model = ExpertNet(config)
    bev = torch.randint(0, 255, (3, len(BEV.channels), *BEV.size_px), dtype=torch.uint8)
    meas = torch.rand(3, MEASUREMENT_SIZE)
    profile = torch.tensor([[4.0, 3.0, 2.0, 1.0]] * 3)
    batch = TrainingBatch(bev, meas, torch.zeros(3, PATH_POINTS), profile, torch.ones(3), torch.full((3,), torch.nan))
    total, path_l1, speed_l1 = loss_terms(model, batch, 1.0)
    offsets, speed, predicted_profile, classes, stop = model.forward_training(bev, meas)
    assert classes is None and stop is None
    aux = (predicted_profile - profile).abs().mean()
    assert float(speed_l1) == pytest.approx(float((speed - profile[:, TARGET_SPEED_INDEX]).abs().mean()), rel=1e-5)
    assert float(total) == pytest.approx(float(path_l1 + speed_l1 + aux), rel=1e-5)  # the profile is in the loss
    total.backward()
    assert model.speed_profile_head.weight.grad.abs().sum() > 0
    model.eval()
    with torch.no_grad():  # what drives (forward, and so every runtime's export) is the same two heads
        assert torch.equal(model(bev, meas)[1], model.forward_training(bev, meas)[1])
        assert for_inference(model)(bev, meas)[1].shape == (3,)
    saved = tmp_path / "profile.pt"
    save_checkpoint(saved, model, BEV, {})
    again, _, _ = load_checkpoint(saved)
    assert again.config.speed_profile_points == len(SPEED_PROFILE_TIMES_S)
    # a checkpoint from before the head (no such field in its model config) loads without it
    older = {k: v for k, v in config.to_dict().items() if k != "speed_profile_points"}
    assert not hasattr(ExpertNet(ModelConfig.from_dict(older)), "speed_profile_head")
    with pytest.raises(PribootError, match="speed_profile_points"):
        ModelConfig(**{**plain_config.__dict__, "speed_profile_points": -1})


def test_the_expert_names_the_route_centre_line_among_its_sensors():
    from priboot.expert.policy import ExpertAgent

    # the measurements carry the route's centre line ahead: results files must say so
    assert ExpertAgent().sensors == ("priboot.bev.default", "priboot.measurements", "priboot.route_centre_line")


def test_the_shipped_checkpoint_completes_a_short_route_at_empty_density_obeying_lights_and_stops(grid_town):
    from metrics.events import InfractionKind
    from priboot.sim.agents import make_agent
    from priboot.sim.routes import sample_routes
    from priboot.sim.runner import drive_route

    route = sample_routes(grid_town, 1, min_length_m=300.0, seed=11, density="empty")[0]
    result = drive_route(grid_town, route, make_agent("expert"))
    assert result.finished, result.end_reason
    # The path is the route's centre line plus the network's offsets: no layout contact either
    # (the time-indexed waypoints before it cut tight right turns, about 3 per km).
    tolerated = {InfractionKind.MIN_SPEED}
    assert [e.description for e in result.outcome.events if e.kind not in tolerated] == []
    assert result.outcome.completed and result.outcome.completion_pct == 100.0


def test_the_measurement_layout_decodes_what_it_encodes(grid_town, grid_routes):
    from priboot.expert.features import LAYOUT, MEASUREMENT_SIZE, measurements
    from priboot.map.route_path import build_route_path

    route = grid_routes[0]
    path = build_route_path(grid_town, route.edges, route.start_offset_m)
    ego = EgoState(0.0, 0.0, 0.0, 7.25, 1.2, 0.0, 0.1, 4.6, 1.9)
    frame = Frame(0, 0.0, ego, Actors.empty(), SignalLinks.empty(), RouteProgress(3.0, path.length_m, 0.0))
    m = measurements(frame, path)
    assert m.shape == (MEASUREMENT_SIZE,) == (LAYOUT.size,)
    assert LAYOUT.speed_mps(m) == pytest.approx(7.25, rel=1e-6)
    assert m[1] * LAYOUT.steer_scale_rad == pytest.approx(0.1) and m[2] * LAYOUT.accel_scale_mps2 == pytest.approx(1.2)
    assert m[LAYOUT.command_start :].sum() == 1.0  # one navigation command
    expected = to_ego_frame(path.point_along(3.0, np.array([0.0, *PATH_DISTANCES_M])), 0.0, 0.0, 0.0)
    np.testing.assert_allclose(LAYOUT.route_points(m), expected, atol=1e-4)  # what the path is composed on


def test_route_progress_and_polyline_arc_meet_at_the_start_offset(grid_town, grid_routes):
    from priboot.map.route_path import build_route_path

    route = next(r for r in grid_routes if r.start_offset_m > 0)
    path = build_route_path(grid_town, route.edges, route.start_offset_m)
    assert path.start_m > 0
    np.testing.assert_array_equal(path.point_along(0.0), path.point_at(path.start_m))
    ahead = np.array([3.0, 8.0])
    np.testing.assert_array_equal(path.point_along(12.0, ahead), path.point_at(path.start_m + 12.0 + ahead))
    projected, _ = path.project(path.point_along(20.0), None)
    assert projected == pytest.approx(20.0, abs=0.05)  # project reports progress, not polyline arc


def test_a_resumed_run_may_add_rounds_and_scenario_kinds_but_not_change_what_it_learns_from(tmp_path):
    from priboot.expert.resume import fingerprint
    from priboot.expert.train import TrainArgs

    args = TrainArgs(logs=tmp_path, out=tmp_path / "e.pt")
    same = fingerprint(args, ["abc"])
    assert fingerprint(replace(args, rounds=9, round_scenarios="Accident,StaticCutIn"), ["abc"]) == same
    assert fingerprint(replace(args, lr=args.lr * 2), ["abc"]) != same
    assert fingerprint(args, ["abd"]) != same


def test_a_speed_classes_head_brakes_by_class_and_drives_through_every_runtime(tmp_path):
    from priboot.expert.checkpoint import load_checkpoint, save_checkpoint
    from priboot.expert.fit import TrainingBatch, loss_terms
    from priboot.expert.model import SPEED_CLASSES_MPS, decode_speed_classes, speed_class_targets
    from priboot.expert.runtime import make_runtime

    centres = torch.tensor(SPEED_CLASSES_MPS)
    assert speed_class_targets(torch.tensor([0.0, 0.9, 1.1, 3.4, 3.6, 30.0]), centres).tolist() == [0, 0, 1, 1, 2, 6]
    k = len(SPEED_CLASSES_MPS)
    logits = torch.full((3, k), -9.0)
    logits[0, 0] = 5.0  # brake: stop, whatever the residuals say
    logits[1, 0], logits[1, 3] = 0.0, 0.1  # brake a little less likely than 8 m/s: 8 m/s and its residual
    logits[2, 2] = logits[2, 3] = 3.0  # 5 and 8 m/s equally likely: their blend
    residuals = torch.zeros(3, k)
    residuals[1, 3] = 0.5
    decoded = decode_speed_classes(logits, residuals, centres)
    assert decoded[0] == 0.0 and decoded[1] == pytest.approx(8.5, abs=1e-3)
    assert decoded[2] == pytest.approx(6.5, abs=1e-3)
    torch.manual_seed(0)
    config = ModelConfig(len(BEV.channels), *BEV.size_px, MEASUREMENT_SIZE, PATH_POINTS, speed_classes=True)
    model = ExpertNet(config)
    bev = torch.randint(0, 255, (4, len(BEV.channels), *BEV.size_px), dtype=torch.uint8)
    meas = torch.rand(4, MEASUREMENT_SIZE)
    profile = torch.tensor([[0.0, 0.0, 0.0, 0.0], [6.0, 6.0, 6.0, 6.0], [9.0] * 4, [12.0] * 4])
    batch = TrainingBatch(bev, meas, torch.zeros(4, PATH_POINTS), profile, torch.ones(4), torch.full((4,), torch.nan))
    total, _, speed_l1 = loss_terms(model, batch, 1.0)
    total.backward()
    assert model.speed_head.weight.grad.abs().sum() > 0 and float(speed_l1) > 0
    saved = tmp_path / "classes.pt"
    save_checkpoint(saved, model, BEV, {})
    again, _, _ = load_checkpoint(saved)
    assert again.config.speed_classes
    again.eval()
    with torch.no_grad():
        reference = again(bev, meas)[1].numpy()
    from priboot.expert.model import for_inference

    for name in ("torch", "onnxruntime"):
        runtime = make_runtime(for_inference(again), name)
        np.testing.assert_allclose(runtime(bev.numpy(), meas.numpy())[1], reference, atol=1e-3)
