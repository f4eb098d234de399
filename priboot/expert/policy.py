"""The expert policy: the network's path and target speed turned into commands.

Controllers (no privileged state, no rules about lights or traffic: the network drives):
- Longitudinal: the predicted target speed, floored at 0; below STOP_BELOW_MPS it is 0, so a
  predicted crawl becomes a stop. The car's speed loop (SpeedSteer) closes the gap at 1.5 /s.
- Lateral: the network's lateral offsets composed with the route's centre line (from the
  measurements; priboot.expert.path) into the path, steered along by the rollout controller
  (priboot.expert.tracking: short plans on the car's own bicycle and steering rate, the one that
  stays closest to the path) from 1 m/s; below that, or with STEERING = "pursuit", pure pursuit
  from the rear axle to the point `lookahead` along it (from the ego's centre), lookahead =
  clip(LOOKAHEAD_S x speed, MIN_LOOKAHEAD_M, MAX_LOOKAHEAD_M). The labeller drives through the
  same controller.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from logs.errors import PribootError
from logs.frame import Frame
from priboot.bev.config import BevConfig
from priboot.bev.render import BevDrive, BevRenderer
from priboot.expert.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint
from priboot.expert.device import DEFAULT_DEVICE, torch_device
from priboot.expert.features import LAYOUT, measurements
from priboot.expert.model import ExpertNet, check_inputs, for_inference
from priboot.expert.path import compose_path
from priboot.expert.runtime import calibration_path, default_runtime_name, load_calibration, make_runtime
from priboot.expert.tracking import steer_by_rollout
from priboot.map.route_path import RoutePath
from priboot.map.town import Town
from priboot.sim.sensors import EXPERT_SENSORS
from priboot.sim.vehicle import EgoDriver, SpeedSteer, VehicleParams, pure_pursuit_steer

# A network's target speed below this is a stop. The network creeps over stop and signal lines
# at 0.1-2.5 m/s where its teacher halts (the expert issue); the standard suite with the network
# alone scored DS 73.4 / 63.8 / 66.1 / 76.5 / 65.0 at 0.5 m/s and 78.0 / 65.4 / 69.5 / 77.9 / 63.6
# at 1.0 (regular / dense / random / generated / real; stop signs 0.68 -> 0.39 per km at regular).
STOP_BELOW_MPS = 1.0
# Pure pursuit cuts corners by an amount that grows with the lookahead: the network alone on the
# standard suite's training towns at regular scored DS 46.4 at 0.9 s and 63.6 at 0.45 s (the
# expert issue), and the labeller's centre-line path left the road 1.77 times per km at 0.9 s
# against 0.25 at 0.45 s on 8 grid routes (FIELD-NOTES).
LOOKAHEAD_S = 0.45
MIN_LOOKAHEAD_M = 3.0
MAX_LOOKAHEAD_M = 12.0
MIN_PATH_M = 0.5
# How the expert and the labeller steer along their paths: "rollout" (priboot.expert.tracking, on
# the car's own steering; pure pursuit below its speed) or "pursuit" (pure pursuit alone). On the
# validation suite the rollout took the labeller's layout collisions from 16 to 9 (2 repetitions)
# and gave the shipped expert +1.8 +- 1.0 DS over two repetitions (BENCHMARKS.md, issue 45).
STEERING = "rollout"
CURVATURE_WINDOW_M = 3.0


def point_along(polyline: np.ndarray, distance_m: float) -> tuple[np.ndarray, float]:
    """The point distance_m along a polyline (or its end), and the polyline's length."""
    seg = np.diff(polyline, axis=0)
    lengths = np.hypot(seg[:, 0], seg[:, 1])
    total = float(lengths.sum())
    if total <= distance_m or total == 0.0:
        return polyline[-1], total
    cum = np.cumsum(lengths)
    i = int(np.searchsorted(cum, distance_m))
    before = cum[i] - lengths[i]
    t = (distance_m - before) / max(lengths[i], 1e-9)
    return polyline[i] + t * seg[i], total


def steer_along_path(
    path_m: np.ndarray,
    speed_mps: float,
    vehicle: VehicleParams,
    lookahead_s: float = LOOKAHEAD_S,
    steer_rad: float | None = None,
) -> float:
    """Steer in [-1, 1] for an ego-frame path (K, 2) from the ego's centre: with the front
    wheels' angle `steer_rad`, the rollout controller (priboot.expert.tracking) where it applies;
    otherwise pure pursuit from the rear axle to the point `lookahead` along the path."""
    if steer_rad is not None:
        rollout = steer_by_rollout(path_m, speed_mps, steer_rad, vehicle)
        if rollout is not None:
            return rollout
    polyline = np.vstack([np.zeros((1, 2)), path_m])
    lookahead = min(MAX_LOOKAHEAD_M, max(MIN_LOOKAHEAD_M, lookahead_s * abs(speed_mps)))
    aim, length = point_along(polyline, lookahead)
    if length < MIN_PATH_M:
        return 0.0
    return pure_pursuit_steer(vehicle, float(aim[0]), float(aim[1]))


@dataclass(frozen=True)
class ExpertAction:
    command: SpeedSteer
    waypoints_m: np.ndarray  # (K, 2) the path, ego frame: its points at priboot.expert.path's PATH_DISTANCES_M
    target_speed_mps: float  # the network's, before the stop floor
    spread: np.ndarray | None = None  # (2,) the spread heads' [target speed m/s, path m]; None without them


class ExpertPolicy:
    """A checkpoint's network with its controllers. `act` takes a batch of observations."""

    def __init__(
        self, model: ExpertNet, bev_config: BevConfig, record: dict | None = None,
        vehicle: VehicleParams | None = None, runtime: str | None = None,
        calibration: tuple[np.ndarray, np.ndarray] | None = None, device: str = DEFAULT_DEVICE,
    ) -> None:  # fmt: skip
        self.model, self.bev_config, self.record = for_inference(model), bev_config, record or {}
        self.runtime = make_runtime(self.model, runtime, calibration, device)
        self.vehicle = vehicle or VehicleParams()
        self.stop_below_mps = STOP_BELOW_MPS
        self.lookahead_s = LOOKAHEAD_S
        self.steering = STEERING

    @classmethod
    def load(
        cls, checkpoint: Path | str | None = None, vehicle: VehicleParams | None = None, runtime: str | None = None,
        calibration: Path | str | None = None, device: str = DEFAULT_DEVICE,
    ) -> ExpertPolicy:  # fmt: skip
        """The policy of a checkpoint (None: the shipped one) on a runtime (None: the default)
        and a device (cpu, or cuda[:N]: make_runtime). int8 calibrates on `calibration` (an .npz
        of `bev_u8` and `measurements`), by default the observations `priboot train` wrote beside
        the checkpoint (`NAME.calibration.npz`)."""
        torch_device(device)  # refused before the checkpoint loads
        model, bev, record = load_checkpoint(checkpoint)
        observations = None
        beside = calibration_path(Path(checkpoint) if checkpoint is not None else DEFAULT_CHECKPOINT)
        if calibration is None and (runtime or default_runtime_name()) == "openvino-int8" and beside.is_file():
            calibration = beside
        if calibration is not None:
            observations = load_calibration(calibration, model.config)
        return cls(model, bev, record, vehicle, runtime, observations, device)

    def predict(self, bev_u8: np.ndarray, measurement: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Batched: the path (B, K, 2) m in the ego frame (the network's offsets on the route's
        centre line the measurements carry) and the target speed (B,) m/s."""
        return self.predict_with_spread(bev_u8, measurement)[:2]

    def predict_with_spread(
        self, bev_u8: np.ndarray, measurement: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """`predict`'s path and target speed, and the spread heads' spread (B, 2): [target speed
        m/s, path m] (None for a network without spread heads)."""
        bev_u8 = np.ascontiguousarray(bev_u8, np.uint8)
        measurement = np.ascontiguousarray(measurement, np.float32)
        check_inputs(self.model.config, bev_u8.shape, measurement.shape)
        offsets, speed, *spread = self.runtime(bev_u8, measurement)
        return compose_path(LAYOUT.route_points(measurement), offsets), speed, spread[0] if spread else None

    @property
    def has_spread(self) -> bool:
        return self.model.config.spread_heads > 0

    def act(self, bev_u8: np.ndarray, measurement: np.ndarray) -> list[ExpertAction]:
        """bev_u8: (B, C, H, W) uint8 rasters of the checkpoint's BEV config; measurement: (B, M)."""
        bev_u8, measurement = np.asarray(bev_u8), np.asarray(measurement, np.float32)
        if bev_u8.ndim == 3:
            bev_u8, measurement = bev_u8[None], measurement.reshape(1, -1)
        waypoints, speeds, spreads = self.predict_with_spread(bev_u8, measurement)
        actions = []
        for k, (wp, target, m) in enumerate(zip(waypoints, speeds, measurement, strict=True)):
            speed_now = LAYOUT.speed_mps(m)
            target_speed = min(max(0.0, float(target)), self.vehicle.max_speed_mps)  # the car cannot go faster
            if target_speed < self.stop_below_mps:
                target_speed = 0.0
            wheels = LAYOUT.steer_rad(m) if self.steering == "rollout" else None
            steer = steer_along_path(wp, speed_now, self.vehicle, self.lookahead_s, steer_rad=wheels)
            command = SpeedSteer(target_speed, steer)
            spread = None if spreads is None else spreads[k].astype(np.float32)
            actions.append(ExpertAction(command, wp, float(target), spread))
        return actions


class ExpertAgent:
    """The expert as a `priboot drive` agent: renders its BEV from each Frame and acts."""

    name: ClassVar[str] = "expert"
    driver: ClassVar[EgoDriver] = EgoDriver.EXTERNAL

    def __init__(self, checkpoint: Path | str | None = None, policy: ExpertPolicy | None = None) -> None:
        self.policy = policy or ExpertPolicy.load(checkpoint)
        self.sensors = (f"priboot.bev.{self.policy.bev_config.name}", *EXPERT_SENSORS[1:])
        self._renderers: dict[str, BevRenderer] = {}
        self.drive: BevDrive | None = None
        self.path: RoutePath | None = None
        self.last: tuple[np.ndarray, np.ndarray, ExpertAction] | None = None  # what it saw and did

    def reset(self, town: Town, path: RoutePath) -> None:
        renderer = self._renderers.get(town.network_hash)
        if renderer is None:
            renderer = self._renderers[town.network_hash] = BevRenderer(town, self.policy.bev_config)
        self.drive, self.path = renderer.start_drive(path), path

    def act(self, frame: Frame) -> SpeedSteer:
        if self.drive is None or self.path is None:
            raise PribootError("the expert agent was not reset onto a route")
        raster = self.drive.push(frame)
        meas = measurements(frame, self.path)
        action = self.policy.act(raster[None], meas[None])[0]
        self.last = (raster, meas, action)
        return action.command
