"""Human-style driver profiles: SUMO driver parameters drawn per log, so no two drivers alike.

| parameter | distribution | SUMO meaning |
|---|---|---|
| reaction (action step) | uniform over 0.1, 0.2, ..., 0.5 s | how often the driver decides (`actionStepLength`) |
| imperfection `sigma` | uniform [0.1, 0.6] | Krauss random deceleration (dawdling) |
| desired-speed factor | normal(1.0, 0.07), clipped to [0.85, 1.2] | desired speed / speed limit |
| time headway `tau` | uniform [0.9, 1.8] s | desired gap in time to the leader |
| acceleration | uniform [1.8, 3.2] m/s^2 | comfortable acceleration |
| deceleration | uniform [3.5, 5.5] m/s^2 | comfortable braking |
| lane-change assertiveness | uniform [0.7, 1.5] | `lcAssertive`: accepts smaller gaps when > 1 |
| lane-change eagerness | uniform [0.5, 2.0] | `lcSpeedGain`: changes lane for speed |
| lateral wander | std uniform [0.05, 0.25] m, time constant uniform [2, 6] s at 10 m/s | a smooth offset in the lane |

SUMO's models keep a car on its lane centre; the wander (an Ornstein-Uhlenbeck offset that
evolves per metre driven, so a standing car does not slide,
clipped so the car stays inside its lane) is added to the recorded ego pose across the
heading. It is below what changes SUMO traffic's reactions, so it is applied to the record,
not fed back to SUMO.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DriverProfile:
    """Parameters of a sumo-driven ego. Defaults: SUMO's careful, perfect driver."""

    action_step_s: float = 0.1
    sigma: float = 0.0
    speed_factor: float = 1.0
    tau_s: float = 1.0
    accel_mps2: float = 2.6
    decel_mps2: float = 4.5
    lc_assertive: float = 1.0
    lc_speed_gain: float = 1.0
    lateral_wander_m: float = 0.0
    wander_time_s: float = 4.0


PROFILE_RANGES: dict[str, tuple[float, float]] = {
    "action_step_s": (0.1, 0.5),
    "sigma": (0.1, 0.6),
    "speed_factor": (0.85, 1.2),
    "tau_s": (0.9, 1.8),
    "accel_mps2": (1.8, 3.2),
    "decel_mps2": (3.5, 5.5),
    "lc_assertive": (0.7, 1.5),
    "lc_speed_gain": (0.5, 2.0),
    "lateral_wander_m": (0.05, 0.25),
    "wander_time_s": (2.0, 6.0),
}


def sample_profile(rng: np.random.Generator, step_length_s: float = 0.1) -> DriverProfile:
    def uniform(name: str) -> float:
        low, high = PROFILE_RANGES[name]
        return float(rng.uniform(low, high))

    steps = int(rng.integers(1, 6))
    low, high = PROFILE_RANGES["speed_factor"]
    return DriverProfile(
        action_step_s=round(steps * step_length_s, 6),
        sigma=uniform("sigma"),
        speed_factor=float(np.clip(rng.normal(1.0, 0.07), low, high)),
        tau_s=uniform("tau_s"),
        accel_mps2=uniform("accel_mps2"),
        decel_mps2=uniform("decel_mps2"),
        lc_assertive=uniform("lc_assertive"),
        lc_speed_gain=uniform("lc_speed_gain"),
        lateral_wander_m=uniform("lateral_wander_m"),
        wander_time_s=uniform("wander_time_s"),
    )


WANDER_SPEED_MPS = 10.0  # the wander's time constant holds at this speed; it evolves per metre driven


class LateralWander:
    """An Ornstein-Uhlenbeck lateral offset with the profile's stationary std, evolving with the
    distance driven (its time constant holds at WANDER_SPEED_MPS): a standing car keeps its
    offset instead of sliding sideways."""

    def __init__(self, profile: DriverProfile, rng: np.random.Generator, step_length_s: float, limit_m: float = 0.5):
        self.std_m = profile.lateral_wander_m
        self.length_m = profile.wander_time_s * WANDER_SPEED_MPS
        self.step_length_s = step_length_s
        self.limit_m = limit_m
        self.rng = rng
        self.offset_m = 0.0

    def step(self, speed_mps: float) -> float:
        """The offset after one step at speed_mps."""
        distance_m = abs(speed_mps) * self.step_length_s
        if self.std_m > 0 and distance_m > 0:
            decay = math.exp(-distance_m / self.length_m)
            noise = self.std_m * math.sqrt(1.0 - decay**2) * float(self.rng.standard_normal())
            self.offset_m = max(-self.limit_m, min(self.limit_m, decay * self.offset_m + noise))
        return self.offset_m
