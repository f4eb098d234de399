"""A minimal agent of your own, for `--agent examples/my_agent.py:CarefulFollower`.

It follows the route's centre line (pure pursuit) at a share of the speed limit and brakes for
any vehicle or pedestrian in a corridor ahead of it. It is what the Agent protocol asks for and
no more: `reset` at each route's start, `act` on every Frame (10 Hz), `setup` with
`--agent-config` (a JSON file here). It sees every actor (the Frame is privileged state), and
ignores traffic lights and stop signs: a starting point, not a good driver.

    priboot drive --agent examples/my_agent.py:CarefulFollower --agent-config examples/my_agent.json
    priboot benchmark --agent examples/my_agent.py:CarefulFollower,expert --suite small --out bench
"""

from __future__ import annotations

import json
import math

import numpy as np

from priboot.sim.vehicle import EgoDriver, SpeedSteer, VehicleParams, pure_pursuit_steer


class CarefulFollower:
    driver = EgoDriver.EXTERNAL  # optional (the default): act's command drives the ego
    sensors = ("user.frame",)  # optional: what the results files say it observes

    def __init__(self) -> None:
        self.vehicle = VehicleParams()
        self.speed_share, self.corridor_m, self.look_ahead_m = 0.8, 1.5, 25.0
        self.path = None

    def setup(self, config_path: str | None) -> None:
        """--agent-config (None without it): a JSON object of the numbers above."""
        if config_path is not None:
            with open(config_path) as f:
                config = json.load(f)
            self.speed_share = float(config.get("speed_share", self.speed_share))
            self.look_ahead_m = float(config.get("look_ahead_m", self.look_ahead_m))

    def reset(self, town, path) -> None:
        self.path = path

    def act(self, frame):
        ego, progress = frame.ego, frame.route.distance_along_m
        c, s = math.cos(ego.yaw_rad), math.sin(ego.yaw_rad)
        lookahead = min(12.0, max(4.0, 0.8 * ego.speed_mps))
        tx, ty = self.path.point_along(progress, lookahead)
        dx, dy = float(tx) - ego.x_m, float(ty) - ego.y_m
        steer = pure_pursuit_steer(self.vehicle, c * dx + s * dy, -s * dx + c * dy)
        speed = self.speed_share * self.path.speed_limit_at(progress)
        if len(frame.actors):  # the nearest actor in a corridor straight ahead: stop 4 m short of it
            rel = frame.actors.pose[:, :2] - [ego.x_m, ego.y_m]
            ahead, left = rel @ [c, s], rel @ [-s, c]
            near = (ahead > 0.0) & (ahead < self.look_ahead_m) & (np.abs(left) < self.corridor_m)
            if near.any():
                gap_m = float(ahead[near].min()) - ego.length_m - 4.0
                speed = min(speed, math.sqrt(2.0 * 3.0 * max(gap_m, 0.0)))  # braking at 3 m/s^2
        return SpeedSteer(target_speed_mps=speed, steer=steer)
