"""How well each steering controller tracks a bend, on the bicycle model the world drives the ego with.

    python benchmarks/tracking.py [--lateral 4,5,6] [--radii 5,8,12,20,40]

Each course is a straight, a 90 degree arc of radius R and a straight (a junction turn or a
bend); an S of two opposite 60 degree arcs; the 90 degree arc drawn as 3 straight chords (a
junction lane of few shape points); and, at the smallest radius, a 90 degree corner (one vertex,
as some SUMO junction lanes are) at the labeller's fillet speed for it. The car starts on the line at the bend's speed
sqrt(a_lat x R) (at most 14 m/s) and holds it. Every 0.1 s the controller gets what the labeller
gives it: the path's points 1.5 ... 15 m ahead of the car's projection onto the line, in the car's
frame, and its speed and front-wheel angle. Prints, per controller, course and lateral
acceleration, the centre's largest distance from the line and the footprint's largest reach
beyond the line (the worst corner's lateral offset less half the car's width: how far into the
next lane or the kerb it swings; "on line" is that reach for a car exactly on an arc of that radius,
what any tracking swings out), and the RMS of the centre's distance.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from priboot.expert.path import PATH_DISTANCES_M
from priboot.expert.policy import steer_along_path
from priboot.map.geometry import to_ego_frame
from priboot.report.table import format_table
from priboot.sim.vehicle import SpeedSteer, VehicleParams, centre_pose, state_from_centre, step_bicycle

DT_S = 0.1
RESOLUTION_M = 0.1
MAX_SPEED_MPS = 14.0


def arc_course(
    turns: list[tuple[float, float]], lead_m: float = 40.0, tail_m: float = 40.0, chords: int = 0
) -> np.ndarray:
    """A polyline: a straight, arcs (radius m, signed turn rad), a straight, every RESOLUTION_M.
    chords > 0: each arc drawn as that many straight chords instead (a junction lane of a few
    shape points, as SUMO's networks have them), resampled every RESOLUTION_M."""
    points, x, y, yaw = [(0.0, 0.0)], 0.0, 0.0, 0.0

    def straight(length: float) -> None:
        nonlocal x, y
        for _ in range(int(length / RESOLUTION_M)):
            x, y = x + RESOLUTION_M * math.cos(yaw), y + RESOLUTION_M * math.sin(yaw)
            points.append((x, y))

    straight(lead_m)
    for radius, turn in turns:
        if chords:
            chord_m = 2 * radius * math.sin(abs(turn) / (2 * chords))
            yaw += 0.5 * turn / chords
            for k in range(chords):
                straight(chord_m)
                yaw += (0.5 if k == chords - 1 else 1.0) * turn / chords
            continue
        steps = int(abs(turn) * radius / RESOLUTION_M)
        for _ in range(steps):
            yaw += math.copysign(RESOLUTION_M / radius, turn)
            x, y = x + RESOLUTION_M * math.cos(yaw), y + RESOLUTION_M * math.sin(yaw)
            points.append((x, y))
    straight(tail_m)
    return np.asarray(points)


def lateral_offsets(course: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance (+ = left) of each point from the course, and each one's nearest index."""
    d = points[:, None, :] - course[None, :, :]
    i = np.argmin((d**2).sum(-1), axis=1)
    tangent = course[np.minimum(i + 1, len(course) - 1)] - course[np.maximum(i - 1, 0)]
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    rel = points - course[i]
    return tangent[:, 0] * rel[:, 1] - tangent[:, 1] * rel[:, 0], i


def drive(course: np.ndarray, speed_mps: float, controller: str, vehicle: VehicleParams) -> tuple[float, float, float]:
    yaw0 = math.atan2(course[1, 1] - course[0, 1], course[1, 0] - course[0, 0])
    state = state_from_centre(vehicle, float(course[100, 0]), float(course[100, 1]), yaw0, speed_mps)
    centre_err, reach = [], []
    half_l, half_w = 0.5 * vehicle.length_m, 0.5 * vehicle.width_m
    corners = np.array([[half_l, half_w], [half_l, -half_w], [-half_l, half_w], [-half_l, -half_w]])
    end = len(course) - int(20.0 / RESOLUTION_M)
    while True:
        cx, cy, yaw = centre_pose(vehicle, state)
        (offset,), (i,) = lateral_offsets(course, np.array([[cx, cy]]))
        if i >= end:
            break
        c, s = math.cos(yaw), math.sin(yaw)
        world = np.array([cx, cy]) + corners @ np.array([[c, s], [-s, c]])
        corner_offsets, _ = lateral_offsets(course, world)
        centre_err.append(abs(offset))
        reach.append(float(np.abs(corner_offsets).max()) - half_w)
        ahead = np.minimum(i + (np.asarray(PATH_DISTANCES_M) / RESOLUTION_M).astype(int), len(course) - 1)
        path = to_ego_frame(course[ahead], cx, cy, yaw)
        if controller == "pursuit":
            steer = steer_along_path(path, state.speed_mps, vehicle)
        else:
            steer = steer_along_path(path, state.speed_mps, vehicle, steer_rad=state.steer_rad)
        state = step_bicycle(vehicle, state, SpeedSteer(speed_mps, steer), DT_S)
    err = np.asarray(centre_err)
    return float(err.max()), float(max(reach)), float(np.sqrt((err**2).mean()))


def geometric_reach_m(radius_m: float, vehicle: VehicleParams) -> float:
    """How far a car's outer front corner lies beyond the line with its centre on an arc of
    radius_m and its heading along it: what even perfect tracking swings out."""
    outer = radius_m + 0.5 * vehicle.width_m
    return math.hypot(outer, 0.5 * vehicle.length_m) - outer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--lateral", default="4,5,6", help="lateral accelerations, m/s^2 (comma-separated)")
    parser.add_argument("--radii", default="5,8,12,20,40", help="bend radii, m (comma-separated)")
    args = parser.parse_args()
    vehicle = VehicleParams()
    rows = []
    for lateral in [float(v) for v in args.lateral.split(",")]:
        for radius in [float(v) for v in args.radii.split(",")]:
            speed = min(MAX_SPEED_MPS, math.sqrt(lateral * radius))
            courses = {
                f"90 deg R{radius:g}": arc_course([(radius, math.pi / 2)]),
                f"S R{radius:g}": arc_course([(radius, math.pi / 3), (radius, -math.pi / 3)]),
                f"90 deg R{radius:g} 3 chords": arc_course([(radius, math.pi / 2)], chords=3),
            }
            if radius == min(float(v) for v in args.radii.split(",")):
                # a junction lane drawn as one corner (SUMO networks have them): the labeller
                # takes it at its fillet speed of a 1 m arc, 2 m/s at 4 m/s^2
                courses[f"90 deg corner at {math.sqrt(lateral):.1f} m/s"] = arc_course([(1.0, math.pi / 2)], chords=1)
            for name, course in courses.items():
                bend_speed = math.sqrt(lateral) if "corner" in name else speed
                row = [name, f"{lateral:g}", f"{bend_speed:.1f}", f"{geometric_reach_m(radius, vehicle):.2f}"]
                for controller in ("pursuit", "rollout"):
                    worst, reach, rms = drive(course, bend_speed, controller, vehicle)
                    row += [f"{worst:.2f}", f"{reach:.2f}", f"{rms:.2f}"]
                rows.append(row)
    header = ["course", "a_lat", "m/s", "on line", "PP max", "PP reach", "PP rms", "roll max", "roll reach", "roll rms"]
    print(format_table(header, rows))


if __name__ == "__main__":
    main()
