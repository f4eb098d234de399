"""An independent referee for lb2's minimum-speed rule, never used for scoring: the rule written
again from CARLA Leaderboard 2.0's `MinimumSpeedRouteTest` (scenario_runner), in its own
bookkeeping (route waypoints, the furthest one passed, per-tick sums), so that
metrics.traffic_speed can be checked against it on constructed and recorded drives
(tests/test_metrics.py, benchmarks/min_speed_check.py).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

LB2_CHECKPOINTS = 4  # the leaderboard's route scenario builds the test with 4 checkpoints


def leaderboard_min_speed_pcts(
    route_xy: np.ndarray,
    ego_xy: Sequence[np.ndarray],
    ego_speed: Sequence[float],
    traffic_speeds: Sequence[np.ndarray],
    checkpoints: int = LB2_CHECKPOINTS,
) -> list[float]:
    """The leaderboard's minimum-speed checkpoints, written from LB2.0's MinimumSpeedRouteTest as
    an independent referee: the route as 1 m waypoints, progress as the furthest waypoint passed
    (a dot product with its forward vector, looking 2 waypoints ahead), per tick the mean of every
    background vehicle's speed; a checkpoint whose traffic never moved scores 100."""
    forward = np.diff(route_xy, axis=0)
    forward = np.vstack([forward, forward[-1:]])
    accum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(route_xy, axis=0), axis=1))])
    step_m = accum[-1] / checkpoints
    index, start_m, sums, pcts = 0, 0.0, [0.0, 0.0, 0], []

    def close() -> None:
        mean = sums[0] / sums[2] if sums[2] else 0.0
        pcts.append(round(sums[1] / sums[2] / mean * 100, 2) if sums[2] and mean else 100.0)

    for xy, speed, others in zip(ego_xy, ego_speed, traffic_speeds, strict=True):
        for i in range(index, min(index + 3, len(route_xy))):
            if np.dot(xy - route_xy[i], forward[i]) > 0:
                index = i
        if accum[index] - start_m > step_m:
            close()
            start_m, sums = accum[index], [0.0, 0.0, 0]
        if len(others):
            sums[0] += float(np.mean(others))
            sums[1] += speed
            sums[2] += 1
    if accum[index] / accum[-1] > 0.95:
        close()
    return pcts
