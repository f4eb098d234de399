"""`priboot/UrbanDrive-v0`: a Gymnasium environment over the live SUMO world, with the expert's
action for every state in `info` (the online demonstrator of RLfOLD-style trainers).

    import gymnasium as gym
    import priboot.env  # registers the environment (so does `import priboot` after gymnasium)

    env = gym.make("priboot/UrbanDrive-v0", town="grid", density="regular", expert="local")

Observation: Dict(bev=(C, H, W) uint8 in the `preset`'s layout, measurements=(11,) float32 as
priboot.expert.features documents); `observations=` picks among those and the non-privileged
sensors of priboot.camera: camera=(H, W) uint8 semantic labels, depth=(H, W) float32 metres,
lidar=(beams,) float32 metres (`camera=CameraConfig(...)` sets their sizes). Actions (`action_type`):
  "speed_steer" (default): [target speed m/s in 0..max_speed_mps, steer in -1..1], the
      expert's own command; the car's speed loop tracks the target. max_speed_mps defaults
      to the car's top speed (25 m/s); the expert's command in `info` is always within it.
  "continuous": [steer in -1..1, throttle/brake in -1..1] (> 0 throttle, < 0 brake).

Episodes: reset samples a route (>= route_length_m, with turns) and traffic from the env's
RNG (Gymnasium seeding: reset(seed=...) fixes both). The route monitor scores the drive as it
goes: the episode *terminates* on reaching the goal, on any infraction in `terminate_on`
(default: collisions, red lights) and on route deviation or blocking; it is *truncated* at the
route's timeout (0.5 s a metre + 60 s, the leaderboard's budget).

Reward per step (RewardConfig; the shape of Roach's and RLfOLD's rewards):
  progress_per_m x metres gained along the route
  + speed x (1 - |v - v_ref| / v_max), v_ref the lane's speed limit, or with
    speed_reference="expert" the expert's target speed (which also knows to stop)
  - lane_centre x |lateral offset| / 2 m
  - steer_change x |steer - previous steer|
  - the penalty of each new infraction (collision, red light, stop sign, outside lanes, ...),
    and terminal_penalty when an episode terminates short of the goal.

`info`: route id, the infraction kinds so far, the simulation time (s), and, with an expert, "expert" = {"command":
[target speed, steer], "waypoints_m": (K, 2), "target_speed_mps"} for the observation just
returned (and "spread": [target speed m/s, path m], the expert's uncertainty, where its
checkpoint has spread heads: `priboot spread-heads`); on the last step "driving_score",
"route_completion", "infraction_rate_score".
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

import priboot
from logs.errors import PribootError
from logs.frame import Frame
from metrics.context import scenario_spans
from metrics.events import ROUTE_ENDING, InfractionKind
from metrics.monitor import RouteMonitor
from metrics.results import score_outcome
from metrics.rules import rule_set
from metrics.scores import DEFAULT_IRS_LAMBDA
from priboot.bev.config import preset as bev_preset
from priboot.bev.render import BevDrive, BevRenderer
from priboot.camera.config import CameraConfig, Semantic
from priboot.camera.lidar import RangeScanner
from priboot.camera.render import SemanticCamera
from priboot.expert.features import MEASUREMENT_SIZE, measurements
from priboot.map.town import Town
from priboot.route_defaults import DEFAULT_MIN_ROUTE_LENGTH_M
from priboot.scenarios.base import active_kind
from priboot.scenarios.placement import parse_kinds, place_scenarios
from priboot.sim.routes import route_to_dict, sample_routes
from priboot.sim.vehicle import Command, Control, SpeedSteer, VehicleParams
from priboot.sim.world import EgoDriver, World
from priboot.sim.world_process import WorldProcess, open_world

ACTION_TYPES = ("speed_steer", "continuous")
# what an observation may hold: the privileged BEV and the measurements (the expert's inputs), or
# a student's non-privileged sensors (priboot.camera): semantic labels, depth, the range scan
OBSERVATIONS = ("bev", "measurements", "camera", "depth", "lidar")
DEFAULT_OBSERVATIONS = ("bev", "measurements")
K = InfractionKind
MEASUREMENT_BOUND = 100.0  # the features are scaled to within a few units; finite bounds for RL libraries
DEFAULT_TERMINATE_ON = (K.COLLISION_VEHICLE, K.COLLISION_PEDESTRIAN, K.COLLISION_LAYOUT, K.RED_LIGHT)


@dataclass(frozen=True)
class RewardConfig:
    progress_per_m: float = 0.1
    speed: float = 0.05
    lane_centre: float = 0.05
    steer_change: float = 0.02
    terminal_penalty: float = 10.0
    infraction_penalties: dict[str, float] = field(
        default_factory=lambda: {
            K.COLLISION_PEDESTRIAN.value: 10.0, K.COLLISION_VEHICLE.value: 8.0, K.COLLISION_LAYOUT.value: 5.0,
            K.RED_LIGHT.value: 5.0, K.STOP_SIGN.value: 3.0, K.OUTSIDE_ROUTE_LANES.value: 1.0,
            K.MIN_SPEED.value: 0.5, K.YIELD_EMERGENCY_VEHICLE.value: 2.0,
        }
    )  # fmt: skip

    def __post_init__(self) -> None:
        weights = {k: v for k, v in vars(self).items() if k != "infraction_penalties"}
        for name, value in {**weights, **self.infraction_penalties}.items():
            if not (isinstance(value, int | float) and value >= 0 and np.isfinite(value)):
                raise PribootError(f"reward {name} must be a finite number >= 0 (a weight), got {value!r}")
        known = {k.value for k in InfractionKind}
        unknown = set(self.infraction_penalties) - known
        if unknown:
            raise PribootError(f"reward infraction_penalties: unknown kinds {sorted(unknown)}; known: {sorted(known)}")


class UrbanDriveEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        town: str = "grid",
        density: str = "regular",
        preset: str = "default",
        action_type: str = "speed_steer",
        route_length_m: float = DEFAULT_MIN_ROUTE_LENGTH_M,
        expert: Any = None,
        reward: RewardConfig | None = None,
        terminate_on: tuple[InfractionKind | str, ...] = DEFAULT_TERMINATE_ON,
        speed_reference: str = "limit",
        max_speed_mps: float = VehicleParams().max_speed_mps,
        render_mode: str | None = None,
        scenarios: str = "",
        observations: tuple[str, ...] = DEFAULT_OBSERVATIONS,
        camera: CameraConfig | None = None,
    ) -> None:
        if action_type not in ACTION_TYPES:
            raise PribootError(f"unknown action_type {action_type!r}; known: {', '.join(ACTION_TYPES)}")
        if speed_reference not in ("limit", "expert"):
            raise PribootError(f"speed_reference must be 'limit' or 'expert', got {speed_reference!r}")
        if speed_reference == "expert" and expert is None:
            raise PribootError("speed_reference='expert' needs an expert")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise PribootError(f"unknown render_mode {render_mode!r}; known: rgb_array")
        unknown = [o for o in observations if o not in OBSERVATIONS]
        if unknown or not observations or isinstance(observations, str):
            raise PribootError(f"observations must name some of {', '.join(OBSERVATIONS)}, got {observations!r}")
        self.observations = tuple(dict.fromkeys(observations))
        self.scenario_kinds = parse_kinds(scenarios) if scenarios else []  # a one-line error naming a bad kind
        self.town = Town.load(town)
        self.density, self.route_length_m, self.action_type = density, route_length_m, action_type
        self.reward_config = reward or RewardConfig()
        self.terminate_on = frozenset(InfractionKind(k) for k in terminate_on)
        self.speed_reference, self.max_speed_mps, self.render_mode = speed_reference, max_speed_mps, render_mode
        self.bev_config = bev_preset(preset)
        self.renderer = BevRenderer(self.town, self.bev_config)
        self.expert = make_expert(expert)
        self._expert_renderer: BevRenderer | None = None
        if self.expert is not None and self.expert.bev_config.name != self.bev_config.name:
            self._expert_renderer = BevRenderer(self.town, self.expert.bev_config)
        self._drive: BevDrive | None = None  # the episode's, as each renderer draws it
        self._expert_drive: BevDrive | None = None
        c = len(self.bev_config.channels)
        h, w = self.bev_config.size_px
        self.camera_config = camera or CameraConfig()
        cam = self.camera_config
        self.camera = SemanticCamera(self.town, cam) if {"camera", "depth"} & set(self.observations) else None
        self.scanner = RangeScanner(self.town, cam) if "lidar" in self.observations else None
        every_space = {
            "bev": spaces.Box(0, 255, (c, h, w), np.uint8),
            "measurements": spaces.Box(-MEASUREMENT_BOUND, MEASUREMENT_BOUND, (MEASUREMENT_SIZE,), np.float32),
            "camera": spaces.Box(0, max(Semantic), (cam.height_px, cam.width_px), np.uint8),
            "depth": spaces.Box(0.0, cam.max_range_m, (cam.height_px, cam.width_px), np.float32),
            "lidar": spaces.Box(0.0, cam.lidar_range_m, (cam.lidar_beams,), np.float32),
        }
        self.observation_space = spaces.Dict({k: every_space[k] for k in self.observations})
        # the expert's command is a speed-steer action within these bounds, whatever action_type
        self.speed_steer_space = spaces.Box(
            np.array([0.0, -1.0], np.float32), np.array([max_speed_mps, 1.0], np.float32)
        )
        if action_type == "speed_steer":
            self.action_space = self.speed_steer_space
        else:
            self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.world: World | WorldProcess | None = None
        self.monitor: RouteMonitor | None = None
        self._frame: Frame | None = None
        self._obs: dict[str, np.ndarray] | None = None
        self._expert_info: dict[str, Any] | None = None
        self._previous_steer = 0.0
        self._best_progress_m = 0.0

    # ---- episodes ------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        self._close_world()
        route_seed = int(self.np_random.integers(0, 2**31 - 1))
        (route,) = sample_routes(self.town, 1, self.route_length_m, route_seed, self.density)
        if self.scenario_kinds:  # each kind once where the route has room for it
            (route,) = place_scenarios(self.town, [route], self.scenario_kinds, route_seed, require_every_kind=False)
        self.world = open_world(self.town, route, EgoDriver.EXTERNAL)  # in a child if this process runs one
        path = self.world.path
        spans = scenario_spans(route_to_dict(route))
        self.monitor = RouteMonitor(self.town, path, route.id, route.edges, scenarios=spans)
        self._drive = self.renderer.start_drive(path)
        self._expert_drive = None if self._expert_renderer is None else self._expert_renderer.start_drive(path)
        self._previous_steer, self._best_progress_m = 0.0, 0.0
        self._frame = self.world.frame()
        self.monitor.update(self._frame)
        self._observe()
        return self._obs, self._info(final=False)

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        if self.world is None or self.monitor is None or self._frame is None:
            raise PribootError("call reset() before step()")
        if self.monitor.ended:
            raise PribootError("the episode has ended; call reset()")
        action = np.asarray(action, np.float32)
        if action.shape != (2,) or not np.all(np.isfinite(action)):
            raise PribootError(f"action must be 2 finite numbers, got {action!r}")
        command, steer = self._command(action)
        before_m = self._best_progress_m
        self.world.step(command)
        if self.world.ego_arrived:  # SUMO took the ego off at its route's end: the goal
            self.monitor.arrive()
            return self._obs, 0.0, True, False, self._info(final=True)
        self._frame = self.world.frame()
        new = self.monitor.update(self._frame)  # before the expert's question: a vector env's worlds wait on it
        for index in self.monitor.timed_out_scenarios(new):  # its actors go and the route goes on, as in LB2.0
            self.world.abandon_scenario(index)
        self._observe()
        reward = self._reward(new, steer, before_m)
        kinds = {e.kind for e in new}
        truncated = K.ROUTE_TIMEOUT in kinds and not self.monitor.completed
        failed = bool(kinds & (self.terminate_on | (ROUTE_ENDING - {K.ROUTE_TIMEOUT})))
        terminated = self.monitor.completed or failed
        if failed and not self.monitor.completed:
            reward -= self.reward_config.terminal_penalty
        if terminated or truncated:
            self.monitor.end()
        return self._obs, reward, terminated, truncated, self._info(final=terminated or truncated)

    def _command(self, action: np.ndarray) -> tuple[Command, float]:
        a = np.clip(action, self.action_space.low, self.action_space.high)
        if self.action_type == "speed_steer":
            return SpeedSteer(float(a[0]), float(a[1])), float(a[1])
        steer, pedal = float(a[0]), float(a[1])
        return Control(steer=steer, throttle=max(0.0, pedal), brake=max(0.0, -pedal)), steer

    def _observe(self) -> None:
        """The observation and the expert's answer for the current Frame (the expert last)."""
        assert self.world is not None and self._frame is not None
        frame, path = self._frame, self.world.path
        meas = np.clip(measurements(frame, path), -MEASUREMENT_BOUND, MEASUREMENT_BOUND)
        assert self._drive is not None
        bev = self._drive.push(frame)  # the BEV drive's history goes on whether or not it is observed
        obs: dict[str, np.ndarray] = {"bev": bev, "measurements": meas}
        if self.camera is not None:
            image = self.camera.render(frame)
            obs["camera"], obs["depth"] = image.labels, image.depth_m
        if self.scanner is not None:
            obs["lidar"] = self.scanner.scan(frame)
        self._obs = {k: obs[k] for k in self.observations}
        self._expert_info = None
        if self.expert is not None:
            raster = bev if self._expert_drive is None else self._expert_drive.push(frame)
            command, waypoints, target, spread = self.expert.act(raster, meas)
            # within the speed-steer bounds whatever max_speed_mps says (the network's own target stays as it is)
            command = np.clip(command, self.speed_steer_space.low, self.speed_steer_space.high).astype(np.float32)
            self._expert_info = {"command": command, "waypoints_m": waypoints, "target_speed_mps": target}
            if spread is not None:  # an expert with spread heads: [target speed m/s, path m]
                self._expert_info["spread"] = np.asarray(spread, np.float32)

    def _reward(self, new: list, steer: float, before_m: float) -> float:
        assert self._frame is not None and self.world is not None
        r, frame = self.reward_config, self._frame
        progress = frame.route.distance_along_m
        gained = max(0.0, progress - before_m)
        self._best_progress_m = max(before_m, progress)
        if self.speed_reference == "expert" and self._expert_info is not None:
            v_ref = float(self._expert_info["command"][0])
        else:
            v_ref = self.world.path.speed_limit_at(progress)
        speed_term = 1.0 - min(1.0, abs(frame.ego.speed_mps - v_ref) / self.max_speed_mps)
        reward = r.progress_per_m * gained + r.speed * speed_term
        reward -= r.lane_centre * min(1.0, abs(frame.route.lateral_offset_m) / 2.0)
        reward -= r.steer_change * abs(steer - self._previous_steer)
        self._previous_steer = steer
        reward -= sum(r.infraction_penalties.get(e.kind.value, 0.0) for e in new)
        return float(reward)

    def _info(self, final: bool) -> dict[str, Any]:
        assert self.monitor is not None and self.world is not None
        info: dict[str, Any] = {
            "route": self.world.route.id,
            "infractions": [e.kind.value for e in self.monitor.events],
            "progress_m": self._frame.route.distance_along_m if self._frame is not None else 0.0,
            "time_s": self._frame.time_s if self._frame is not None else 0.0,
        }
        info["scenario"] = active_kind(self.world.route.scenarios, info["progress_m"])  # "" when none
        if self._expert_info is not None:
            info["expert"] = self._expert_info
        if final:
            scored = score_outcome(self.monitor.finish(), rule_set("lb2"), DEFAULT_IRS_LAMBDA)
            info["driving_score"] = scored.score.driving_score
            info["route_completion"] = scored.score.route_completion_pct
            info["infraction_rate_score"] = scored.score.infraction_rate_score
        return info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array" or self._obs is None:
            return None
        from priboot.bev.visual import composite

        return np.ascontiguousarray(composite(self._obs["bev"], self.bev_config)[:, :, ::-1])  # BGR -> RGB

    def _close_world(self) -> None:
        if self.world is not None:
            self.world.close()
            self.world = None

    def close(self) -> None:
        self._close_world()
        if self.expert is not None:
            self.expert.close()


# ---- the expert in info ---------------------------------------------------------------------
# command [target speed, steer], waypoints (K, 2), the network's target speed, its spread (2,) or None
ExpertAnswer = tuple[np.ndarray, np.ndarray, float, np.ndarray | None]


class LocalExpert:
    """The expert network in this process."""

    def __init__(self, checkpoint: str | None = None) -> None:
        from priboot.expert.policy import ExpertPolicy

        self.policy = ExpertPolicy.load(checkpoint)
        self.bev_config = self.policy.bev_config

    def act(self, bev_u8: np.ndarray, measurement: np.ndarray) -> ExpertAnswer:
        return self.act_batch(bev_u8[None], measurement[None])[0]

    def act_batch(self, bev_u8: np.ndarray, measurement: np.ndarray) -> list[ExpertAnswer]:
        """(B, C, H, W) rasters and (B, M) measurements in one network call."""
        return [(np.array([a.command.target_speed_mps, a.command.steer], np.float32),
                 np.asarray(a.waypoints_m, np.float32), float(a.target_speed_mps), a.spread)
                for a in self.policy.act(bev_u8, measurement)]  # fmt: skip

    def close(self) -> None:
        pass


class RemoteExpert:
    """The expert behind `priboot serve`, asked over the network."""

    def __init__(self, address: str) -> None:
        from priboot.serve.client import ExpertClient

        self.client = ExpertClient(address)
        self.bev_config = bev_preset(self.client.info()["bev_config"]["name"])

    def act(self, bev_u8: np.ndarray, measurement: np.ndarray) -> ExpertAnswer:
        reply = self.client.act(bev_u8, measurement)
        command = np.array([reply.target_speed_mps, reply.steer], np.float32)
        return command, reply.waypoints_m, reply.network_target_speed_mps, reply.spread

    def act_batch(self, bev_u8: np.ndarray, measurement: np.ndarray) -> list[ExpertAnswer]:
        """One request an observation: the server batches them with its other clients'."""
        return [self.act(b, m) for b, m in zip(bev_u8, measurement, strict=True)]

    def close(self) -> None:
        self.client.close()


def make_expert(expert: Any) -> Any:
    """None: no expert; "local": the shipped checkpoint; a .pt path; "tcp://host:port": a server;
    or an object with the experts' `bev_config`, `act` and `close` (priboot.vector_env's relay)."""
    if expert is None or expert is False:
        return None
    if all(hasattr(expert, a) for a in ("bev_config", "act", "close")):
        return expert
    if isinstance(expert, str) and expert.startswith("tcp://"):
        return RemoteExpert(expert)
    if expert in ("local", True):
        return LocalExpert()
    if isinstance(expert, str):
        return LocalExpert(expert)
    raise PribootError(f"expert must be None, 'local', a checkpoint path or 'tcp://host:port', got {expert!r}")


ENV_ID = priboot.ENV_ID
register = priboot.register_env  # gymnasium is imported by now

register()
