"""ROS messages built from Frames, for ROS 2 (Humble) or ROS 1 (Noetic) type stores.

Frames (REP-105 names): `map` is the world frame (SUMO network coordinates, x east, y north,
metres); `base_link` is the ego's centre (priboot poses are of vehicle centres, not rear
axles), x forward, y left (REP-103). Stamps are simulation time.
"""

from __future__ import annotations

import math

import numpy as np
from rosbags.typesys.store import Typestore

from logs.frame import ACTOR_CLASS_NAMES, ACTOR_HEIGHT_M, EGO_HEIGHT_M, ActorClass, Frame, SignalState

MAP_FRAME = "map"
EGO_FRAME = "base_link"

# RGBA colours of actor markers, by class (their heights: logs.frame.ACTOR_HEIGHT_M)
ACTOR_RGBA = {
    ActorClass.CAR: (0.24, 0.67, 0.9, 1.0), ActorClass.TRUCK: (0.16, 0.45, 0.75, 1.0),
    ActorClass.BUS: (0.1, 0.35, 0.65, 1.0), ActorClass.BICYCLE: (1.0, 0.6, 0.0, 1.0),
    ActorClass.MOTORCYCLE: (0.95, 0.45, 0.1, 1.0), ActorClass.EMERGENCY: (0.65, 0.0, 1.0, 1.0),
    ActorClass.PEDESTRIAN: (0.25, 0.9, 0.25, 1.0), ActorClass.STATIC: (1.0, 0.45, 0.0, 1.0),
}  # fmt: skip
EGO_RGBA = (0.95, 0.15, 0.15, 1.0)
MARKER_LIFETIME_S = 0.5  # markers of an actor that leaves the Frame fade out on their own


def quaternion_from_yaw(yaw_rad: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation about +z."""
    return 0.0, 0.0, math.sin(0.5 * yaw_rad), math.cos(0.5 * yaw_rad)


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class RosMessages:
    """Builds the messages of one bag. Marker ids are stable per actor over the bag."""

    def __init__(self, store: Typestore, ros1: bool) -> None:
        self.ros1 = ros1
        t = store.types
        self.Time = t["builtin_interfaces/msg/Time"]
        self.Duration = t["builtin_interfaces/msg/Duration"]
        self.Header = t["std_msgs/msg/Header"]
        self.Clock = t["rosgraph_msgs/msg/Clock"]
        self.Point = t["geometry_msgs/msg/Point"]
        self.Vector3 = t["geometry_msgs/msg/Vector3"]
        self.Quaternion = t["geometry_msgs/msg/Quaternion"]
        self.Pose = t["geometry_msgs/msg/Pose"]
        self.PoseStamped = t["geometry_msgs/msg/PoseStamped"]
        self.ColorRGBA = t["std_msgs/msg/ColorRGBA"]
        self.Marker = t["visualization_msgs/msg/Marker"]
        self.MarkerArray = t["visualization_msgs/msg/MarkerArray"]
        self.Transform = t["geometry_msgs/msg/Transform"]
        self.TransformStamped = t["geometry_msgs/msg/TransformStamped"]
        self.TFMessage = t["tf2_msgs/msg/TFMessage"]
        self.Odometry = t["nav_msgs/msg/Odometry"]
        self.PoseWithCovariance = t["geometry_msgs/msg/PoseWithCovariance"]
        self.TwistWithCovariance = t["geometry_msgs/msg/TwistWithCovariance"]
        self.Twist = t["geometry_msgs/msg/Twist"]
        self.Path = t["nav_msgs/msg/Path"]
        self.Image = t["sensor_msgs/msg/Image"]
        self.AckermannDrive = t["ackermann_msgs/msg/AckermannDrive"]
        self.AckermannDriveStamped = t["ackermann_msgs/msg/AckermannDriveStamped"]
        self.TrafficSignal = t["priboot_msgs/msg/TrafficSignal"]
        self.TrafficSignalArray = t["priboot_msgs/msg/TrafficSignalArray"]
        self._marker_extra = {}
        if not ros1:  # ROS 2 markers carry texture and mesh fields
            empty = np.zeros(0, np.uint8)
            texture = t["sensor_msgs/msg/CompressedImage"](self.header(0, ""), "", empty)
            self._marker_extra = {
                "texture_resource": "",
                "texture": texture,
                "uv_coordinates": [],
                "mesh_file": t["visualization_msgs/msg/MeshFile"]("", empty),
            }
        self._lifetime = self.Duration(0, int(MARKER_LIFETIME_S * 1e9))
        self._marker_ids: dict[str, int] = {}
        self._zero_cov = np.zeros(36, np.float64)
        self._colours = {c: self.ColorRGBA(*rgba) for c, rgba in ACTOR_RGBA.items()}
        self._ego_colour = self.ColorRGBA(*EGO_RGBA)

    # ---- basics ---------------------------------------------------------------------
    def stamp(self, t_ns: int):
        return self.Time(t_ns // 1_000_000_000, t_ns % 1_000_000_000)

    def header(self, t_ns: int, frame_id: str):
        if self.ros1:
            return self.Header(0, self.stamp(t_ns), frame_id)
        return self.Header(self.stamp(t_ns), frame_id)

    def pose(self, x_m: float, y_m: float, yaw_rad: float, z_m: float = 0.0):
        return self.Pose(self.Point(x_m, y_m, z_m), self.Quaternion(*quaternion_from_yaw(yaw_rad)))

    # ---- per-frame messages -----------------------------------------------------------
    def clock(self, t_ns: int):
        return self.Clock(self.stamp(t_ns))

    def tf(self, frame: Frame, t_ns: int):
        ego = frame.ego
        transform = self.Transform(
            self.Vector3(ego.x_m, ego.y_m, 0.0), self.Quaternion(*quaternion_from_yaw(ego.yaw_rad))
        )
        return self.TFMessage([self.TransformStamped(self.header(t_ns, MAP_FRAME), EGO_FRAME, transform)])

    def odometry(self, frame: Frame, t_ns: int):
        ego = frame.ego
        pose = self.PoseWithCovariance(self.pose(ego.x_m, ego.y_m, ego.yaw_rad), self._zero_cov)
        twist = self.Twist(self.Vector3(ego.speed_mps, 0.0, 0.0), self.Vector3(0.0, 0.0, ego.yaw_rate_radps))
        return self.Odometry(
            self.header(t_ns, MAP_FRAME), EGO_FRAME, pose, self.TwistWithCovariance(twist, self._zero_cov)
        )

    def _box(self, header, ns: str, marker_id: int, x, y, yaw, length, width, height, colour, label: str):
        return self.Marker(
            header=header, ns=ns, id=marker_id, type=self.Marker.CUBE, action=self.Marker.ADD,
            pose=self.pose(float(x), float(y), float(yaw), 0.5 * height),
            scale=self.Vector3(float(length), float(width), height), color=colour, lifetime=self._lifetime,
            frame_locked=False, points=[], colors=[], text=label, mesh_resource="", mesh_use_embedded_materials=False,
            **self._marker_extra,
        )  # fmt: skip

    def actor_markers(self, frame: Frame, t_ns: int):
        """One CUBE per actor (ns = class name, text = the SUMO id), and the ego (ns 'ego')."""
        header = self.header(t_ns, MAP_FRAME)
        ego = frame.ego
        markers = [self._box(header, "ego", 0, ego.x_m, ego.y_m, ego.yaw_rad, ego.length_m, ego.width_m,
                             EGO_HEIGHT_M, self._ego_colour, "ego")]  # fmt: skip
        a = frame.actors
        for actor_id, cls, pose, extent in zip(a.ids.tolist(), a.actor_class.tolist(), a.pose, a.extent_m, strict=True):
            marker_id = self._marker_ids.setdefault(actor_id, len(self._marker_ids) + 1)
            kind = ActorClass(cls)
            markers.append(self._box(header, ACTOR_CLASS_NAMES[cls], marker_id, pose[0], pose[1], pose[2], extent[0],
                                     extent[1], ACTOR_HEIGHT_M[kind], self._colours[kind], actor_id))  # fmt: skip
        return self.MarkerArray(markers)

    def signals(self, frame: Frame, t_ns: int, stop_lines: dict[tuple[str, int], tuple[str, str, np.ndarray]]):
        """stop_lines: (tls id, link index) -> (from lane, to lane, (2, 2) stop-line segment)."""
        s = frame.signals
        items = []
        for tls_id, link, state in zip(s.tls_ids.tolist(), s.link_index.tolist(), s.state.tolist(), strict=True):
            from_lane, to_lane, seg = stop_lines.get((tls_id, link), ("", "", np.zeros((2, 2))))
            items.append(
                self.TrafficSignal(
                    tls_id,
                    int(link),
                    int(SignalState(state)),
                    from_lane,
                    to_lane,
                    self.Point(float(seg[0, 0]), float(seg[0, 1]), 0.0),
                    self.Point(float(seg[1, 0]), float(seg[1, 1]), 0.0),
                )  # fmt: skip
            )
        return self.TrafficSignalArray(self.header(t_ns, MAP_FRAME), items)

    def path(self, points_m: np.ndarray, t_ns: int, frame_id: str):
        """A Path through (K, 2) points, each pose facing the next point."""
        points = np.asarray(points_m, float).reshape(-1, 2)
        header = self.header(t_ns, frame_id)
        if len(points) == 0:
            return self.Path(header, [])
        delta = np.diff(points, axis=0, append=points[-1:] + (points[-1:] - points[-2:-1] if len(points) > 1 else 1.0))
        yaws = np.arctan2(delta[:, 1], delta[:, 0])
        poses = [
            self.PoseStamped(header, self.pose(float(x), float(y), float(yaw)))
            for (x, y), yaw in zip(points, yaws, strict=True)
        ]
        return self.Path(header, poses)

    def image(self, pixels: np.ndarray, t_ns: int, encoding: str):
        """pixels: (H, W, 3) for bgr8 or (H, W) for mono8, uint8."""
        pixels = np.ascontiguousarray(pixels, np.uint8)
        height, width = pixels.shape[:2]
        step = width * (pixels.shape[2] if pixels.ndim == 3 else 1)
        return self.Image(self.header(t_ns, EGO_FRAME), height, width, encoding, 0, step, pixels.reshape(-1))

    def ackermann(self, t_ns: int, steer_rad: float, speed_mps: float, accel_mps2: float):
        drive = self.AckermannDrive(float(steer_rad), 0.0, float(speed_mps), float(accel_mps2), 0.0)
        return self.AckermannDriveStamped(self.header(t_ns, EGO_FRAME), drive)
