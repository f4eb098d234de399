"""The stop-point head (the expert issue's lever (b)): its labels from logs and from the
labeller, the braking it caps the target speed with, its loss, and its way through checkpoints,
rounds' files and runtimes."""

from __future__ import annotations

import io
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from priboot.bev.config import preset
from priboot.expert.features import MEASUREMENT_SIZE, straight_road_measurement
from priboot.expert.labels import stop_point_m
from priboot.expert.model import ExpertNet, ModelConfig, cap_at_stop_point
from priboot.expert.path import PATH_POINTS
from priboot.expert.samples import NO_STOP_M, STOP_RANGE_M, hindsight_stop_m

BEV = preset("default")


def _drive(speeds_mps: list[float], dt_s: float = 0.5) -> list[SimpleNamespace]:
    """Frames of a log (what hindsight_stop_m reads) of a car driving these speeds."""
    frames, s = [], 0.0
    for v in speeds_mps:
        frames.append(SimpleNamespace(ego=SimpleNamespace(speed_mps=v), route=SimpleNamespace(distance_along_m=s)))
        s += v * dt_s
    return frames


def test_a_logs_stop_point_is_where_its_driver_next_stood():
    braking = _drive([8.0, 6.0, 4.0, 2.0, 0.0, 0.0, 3.0, 6.0])  # 4 + 3 + 2 + 1 m, then stands
    assert hindsight_stop_m(braking, 0) == pytest.approx(10.0)
    assert hindsight_stop_m(braking, 2) == pytest.approx(3.0)
    assert math.isnan(hindsight_stop_m(braking, 4))  # standing: when to go is the speed's business
    assert math.isnan(hindsight_stop_m(braking, 6))  # the log ends before it stood or drove on
    cruising = _drive([10.0] * 20)
    assert hindsight_stop_m(cruising, 0) == NO_STOP_M  # drove past the range without standing
    assert STOP_RANGE_M < 10.0 * 0.5 * 19


def test_the_labellers_stop_point_is_the_nearest_place_it_means_to_stand():
    assert stop_point_m(12.0, [(20.0, 0.0)], 8.0) == 12.0  # the stop line before the standing leader
    assert stop_point_m(None, [(20.0, 0.0), (5.0, 6.0)], 8.0) == 20.0  # a moving one is followed, not stood at
    assert stop_point_m(-0.4, [], 3.0) == 0.0
    assert stop_point_m(STOP_RANGE_M + 5.0, [], 8.0) == NO_STOP_M
    assert stop_point_m(None, [], 8.0) == NO_STOP_M
    assert math.isnan(stop_point_m(3.0, [], 0.05))


def test_a_stop_point_caps_the_target_speed_by_the_braking_that_stands_there():
    target = torch.tensor([12.0, 12.0, 12.0, 12.0, 3.0])
    logit = torch.tensor([4.0, 4.0, -4.0, 4.0, 4.0])
    stop_m = torch.tensor([20.3, 0.1, 5.0, 2.3, 20.0])
    speed = torch.tensor([10.0, 10.0, 10.0, 0.05, 4.0])
    capped = cap_at_stop_point(target, logit, stop_m, speed).tolist()
    assert capped[0] == pytest.approx(10.0 - 100.0 / 40.0)  # a second into a steady 2.5 m/s^2 braking
    assert capped[1] == 0.0  # at the stop point: stand
    assert capped[2] == 12.0  # the head says no stop
    assert capped[3] == 12.0  # standing already: the head's place is not learned there
    assert capped[4] == 3.0  # the target speed is lower already


def test_a_stop_point_head_learns_from_labelled_samples_only_and_drives_through_every_runtime(tmp_path):
    from priboot.expert.checkpoint import load_checkpoint, save_checkpoint
    from priboot.expert.fit import TrainingBatch, loss_terms
    from priboot.expert.model import for_inference
    from priboot.expert.runtime import make_runtime

    torch.manual_seed(0)
    config = ModelConfig(len(BEV.channels), *BEV.size_px, MEASUREMENT_SIZE, PATH_POINTS, stop_point=True)
    model = ExpertNet(config)
    bev = torch.randint(0, 255, (3, len(BEV.channels), *BEV.size_px), dtype=torch.uint8)
    meas = torch.from_numpy(np.stack([straight_road_measurement(v) for v in (8.0, 8.0, 0.05)]))
    profile = torch.tensor([[6.0] * 4, [9.0] * 4, [0.0] * 4])
    unlabelled = TrainingBatch(bev, meas, torch.zeros(3, PATH_POINTS), profile, torch.ones(3),
                               torch.full((3,), torch.nan))  # fmt: skip
    with torch.no_grad():
        total, path_l1, speed_l1 = loss_terms(model, unlabelled, 1.0)
    assert float(total) == pytest.approx(float(path_l1 + speed_l1), rel=1e-5)  # no label, no stop-point loss
    labelled = unlabelled._replace(stop_m=torch.tensor([12.0, NO_STOP_M, torch.nan]))
    total, path_l1, speed_l1 = loss_terms(model, labelled, 1.0)
    assert float(total.detach()) > float(path_l1.detach() + speed_l1.detach())
    total.backward()
    assert model.stop_head.weight.grad.abs().sum() > 0
    saved = tmp_path / "stop.pt"
    save_checkpoint(saved, model, BEV, {})
    again, _, _ = load_checkpoint(saved)
    assert again.config.stop_point
    again.eval()
    with torch.no_grad():
        again.stop_head.bias.copy_(torch.tensor([9.0, 0.5]))  # must stand, 5 m ahead: whatever it sees
        again.stop_head.weight.zero_()
        offsets, speed = again(bev, meas)
        uncapped = again.forward_training(bev, meas)[1]
    assert speed[0] <= max(0.0, 8.0 - 64.0 / (2 * 4.7)) + 1e-4 and speed[0] <= uncapped[0]
    assert speed[2] == uncapped[2]  # standing: the target speed's own
    for name in ("torch", "onnxruntime"):
        runtime = make_runtime(for_inference(again), name)
        np.testing.assert_allclose(runtime(bev.numpy(), meas.numpy())[1], speed.numpy(), atol=1e-3)


def test_a_rounds_file_from_before_the_stop_point_loads_without_its_labels(tmp_path):
    from logs.atomic import write_atomically
    from priboot.expert.resume import ROUND_ARRAYS, TrainingState
    from priboot.expert.samples import Samples

    n = 3
    stops = np.array([4.0, NO_STOP_M, np.nan], np.float32)
    samples = Samples([b"ab", b"c", b"def"], np.zeros((n, MEASUREMENT_SIZE), np.float32),
                      np.zeros((n, PATH_POINTS), np.float32), np.ones((n, 4), np.float32), np.ones(n, np.float32),
                      np.zeros(n, bool), np.zeros((n, 2), np.float32), stops)  # fmt: skip
    state = TrainingState(tmp_path / "run.pt", {})
    state.save_round(1, samples)
    again = state.load_round(1)
    np.testing.assert_array_equal(again.stop_m, samples.stop_m)
    with np.load(state.round_path(1)) as data:  # the same file as an earlier version wrote it
        old = {k: data[k] for k in ROUND_ARRAYS}
    buffer = io.BytesIO()
    np.savez(buffer, **old)
    write_atomically(state.round_path(1), buffer.getvalue())
    older = state.load_round(1)
    assert older.rasters == samples.rasters and np.isnan(older.stop_m).all() and older.stop_m.shape == (n,)


def test_a_lower_call_probability_stands_for_a_stop_the_head_is_unsure_of_and_round_trips(tmp_path):
    from dataclasses import replace

    from logs.errors import PribootError
    from priboot.expert.checkpoint import load_checkpoint, save_checkpoint

    config = ModelConfig(len(BEV.channels), *BEV.size_px, MEASUREMENT_SIZE, PATH_POINTS, stop_point=True)
    model = ExpertNet(config).eval()
    with torch.no_grad():
        model.stop_head.weight.zero_()
        model.stop_head.bias.copy_(torch.tensor([-0.5, 1.0]))  # p = 0.38 that it must stand 10 m ahead
    bev = torch.zeros(1, len(BEV.channels), *BEV.size_px, dtype=torch.uint8)
    meas = torch.from_numpy(straight_road_measurement(8.0)[None])
    with torch.no_grad():
        uncapped = model.forward_training(bev, meas)[1]
        at_half = model(bev, meas)[1]
    eager = ExpertNet(replace(config, stop_call_probability=0.3)).eval()
    eager.load_state_dict(model.state_dict())
    save_checkpoint(tmp_path / "eager.pt", eager, BEV, {})
    again, _, _ = load_checkpoint(tmp_path / "eager.pt")
    assert again.config.stop_call_probability == 0.3
    with torch.no_grad():
        earlier = again(bev, meas)[1]
    assert at_half == uncapped  # not sure enough at one half
    assert earlier <= max(0.0, 8.0 - 64.0 / (2 * 9.7)) + 1e-4  # the same weights brake to stand at 10 m
    from priboot.expert.model import for_inference
    from priboot.expert.runtime import make_runtime

    graph = make_runtime(for_inference(again), "onnxruntime")  # the exported graph calls as early
    np.testing.assert_allclose(graph(bev.numpy(), meas.numpy())[1], earlier.numpy(), atol=1e-3)
    with pytest.raises(PribootError, match="stop_call_probability"):
        replace(config, stop_call_probability=1.0)
