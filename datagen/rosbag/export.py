"""Drives as ROS bags: `priboot export rosbag`.

Topics (stamps are simulation time; frames `map` and `base_link`, see messages.py):

| topic | type | per |
|---|---|---|
| /clock | rosgraph_msgs/Clock | Frame |
| /tf | tf2_msgs/TFMessage (map -> base_link) | Frame |
| /ego/odom | nav_msgs/Odometry (twist in base_link) | Frame |
| /actors | visualization_msgs/MarkerArray: a CUBE per actor (ns = class, text = SUMO id) and the ego | Frame |
| /signals | priboot_msgs/TrafficSignalArray (datagen/rosbag/msg) | Frame |
| /route | nav_msgs/Path in map | once, at the first Frame |
| /bev/image | sensor_msgs/Image bgr8, the colour composite of the BEV preset | Frame (unless no BEV) |
| /bev/<channel> | sensor_msgs/Image mono8, one per BEV channel | Frame, with `bev_channels` |
| /expert/waypoints | nav_msgs/Path in base_link | Frame, where the drive has them |
| /expert/cmd | ackermann_msgs/AckermannDriveStamped | Frame, where the drive has them |

Streaming: Frames are read, converted and written one at a time, so memory does not grow
with the drive.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from datagen.rosbag.bag import BagFormat, BagWriter, check_bag_paths
from datagen.rosbag.messages import EGO_FRAME, MAP_FRAME, RosMessages
from datagen.rosbag.wire import SignalsWire, actor_markers_bytes
from logs.errors import PribootError
from logs.frame import Frame
from logs.mcap_log import LogMetadata, LogReader, named_log_files
from priboot.bev.config import BevConfig, preset
from priboot.bev.render import BevRenderer
from priboot.bev.visual import composite
from priboot.map.log_town import route_path_for_log, town_for_log
from priboot.map.town import Town

TOPICS = {
    "/clock": "rosgraph_msgs/msg/Clock",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/ego/odom": "nav_msgs/msg/Odometry",
    "/actors": "visualization_msgs/msg/MarkerArray",
    "/signals": "priboot_msgs/msg/TrafficSignalArray",
    "/route": "nav_msgs/msg/Path",
}
BEV_TOPIC = "/bev/image"
WAYPOINTS_TOPIC, COMMAND_TOPIC = "/expert/waypoints", "/expert/cmd"
IMAGE_TYPE = "sensor_msgs/msg/Image"


@dataclass(frozen=True)
class ExpertStep:
    """What the expert did at one Frame: waypoints_m (K, 2) in the ego frame (x forward, y
    left), and the command it drove with."""

    waypoints_m: np.ndarray
    steer_rad: float
    speed_mps: float
    accel_mps2: float = 0.0


@dataclass(frozen=True)
class ExportOptions:
    fmt: BagFormat = BagFormat.ROSBAG2_MCAP
    bev_preset: str | None = "default"  # None: no BEV images
    bev_channels: bool = False  # also one mono8 image per BEV channel
    overwrite: bool = False

    def __post_init__(self) -> None:
        if self.bev_channels and self.bev_preset is None:
            raise PribootError("BEV channel images need a BEV preset")
        if self.bev_preset is not None:
            preset(self.bev_preset)  # an unknown preset is reported before anything is written

    @property
    def bev_config(self) -> BevConfig | None:
        return None if self.bev_preset is None else preset(self.bev_preset)


@dataclass(frozen=True)
class ExportSummary:
    source: Path
    path: Path
    frames: int
    messages: dict[str, int]


def channel_topic(channel_name: str) -> str:
    """A ROS-legal topic for a BEV channel ('vehicles@-0.5s' -> '/bev/vehicles_m0_5s')."""
    return "/bev/" + re.sub(r"[^A-Za-z0-9_]", "_", channel_name.replace("-", "m"))


def _stop_lines(town: Town) -> dict[tuple[str, int], tuple[str, str, np.ndarray]]:
    lines = town.signal_stop_lines
    return {
        (str(t), int(i)): (str(a), str(b), seg)
        for t, i, a, b, seg in zip(
            lines.tls_ids,
            lines.link_index,
            lines.lane_ids,
            lines.to_lane_ids,
            lines.segment_m.reshape(-1, 2, 2),
            strict=True,
        )  # fmt: skip
    }


def export_drive(
    frames: Iterable[Frame],
    meta: LogMetadata,
    town: Town,
    path: Path,
    options: ExportOptions,
    experts: Iterable[ExpertStep | None] | None = None,
    source: Path | None = None,
) -> ExportSummary:
    """Write one drive's Frames (and, where given, the expert's step at each) as a bag."""
    route = route_path_for_log(town, meta, source or path)
    config = options.bev_config
    drive = None if config is None else BevRenderer(town, config).start_drive(route)
    stop_lines = _stop_lines(town)
    expert_steps: Iterator[ExpertStep | None] = iter(experts) if experts is not None else iter(())
    count = 0
    with BagWriter(path, options.fmt, options.overwrite) as bag:
        ros1 = options.fmt.ros1
        build = RosMessages(bag.store, ros1)
        marker_ids: dict[str, int] = {}
        signals_wire = SignalsWire(stop_lines, ros1)
        conn = {topic: bag.topic(topic, msgtype) for topic, msgtype in TOPICS.items()}
        if drive is not None:
            conn[BEV_TOPIC] = bag.topic(BEV_TOPIC, IMAGE_TYPE)
            channel_conns = (
                [bag.topic(channel_topic(name), IMAGE_TYPE) for name in config.channel_names]  # type: ignore[union-attr]
                if options.bev_channels
                else []
            )
        if experts is not None:
            conn[WAYPOINTS_TOPIC] = bag.topic(WAYPOINTS_TOPIC, "nav_msgs/msg/Path")
            conn[COMMAND_TOPIC] = bag.topic(COMMAND_TOPIC, "ackermann_msgs/msg/AckermannDriveStamped")
        for frame in frames:
            t_ns = int(round(frame.time_s * 1e9))
            if count == 0:
                bag.write(conn["/route"], t_ns, build.path(route.polyline_m, t_ns, MAP_FRAME))
            bag.write(conn["/clock"], t_ns, build.clock(t_ns))
            bag.write(conn["/tf"], t_ns, build.tf(frame, t_ns))
            bag.write(conn["/ego/odom"], t_ns, build.odometry(frame, t_ns))
            bag.write_serialized(conn["/actors"], t_ns, actor_markers_bytes(frame, t_ns, ros1, marker_ids))
            bag.write_serialized(conn["/signals"], t_ns, signals_wire(frame, t_ns))
            if drive is not None:
                raster = drive.push(frame)
                bag.write(conn[BEV_TOPIC], t_ns, build.image(composite(raster, config), t_ns, "bgr8"))  # type: ignore[arg-type]
                for plane, channel_conn in zip(raster, channel_conns, strict=False):
                    bag.write(channel_conn, t_ns, build.image(plane, t_ns, "mono8"))
            step = next(expert_steps, None)
            if step is not None:
                bag.write(conn[WAYPOINTS_TOPIC], t_ns, build.path(step.waypoints_m, t_ns, EGO_FRAME))
                bag.write(
                    conn[COMMAND_TOPIC], t_ns, build.ackermann(t_ns, step.steer_rad, step.speed_mps, step.accel_mps2)
                )
            count += 1
        if count == 0:
            raise PribootError(f"{source or path}: the drive has no frames")
    return ExportSummary(source or path, path, count, dict(bag.counts))


def export_log(log: Path, path: Path, options: ExportOptions, towns: dict[str, Town] | None = None) -> ExportSummary:
    with LogReader(log) as reader:
        town = town_for_log(reader.metadata, log, towns)
        frames = tqdm(
            reader.frames(), total=reader.frame_count, desc=f"exporting {log.name}", unit="frame", leave=False
        )
        return export_drive(frames, reader.metadata, town, path, options, source=log)


def plan_export(inputs: Sequence[Path], out: Path, fmt: BagFormat) -> list[tuple[Path, Path, bool]]:
    """(log, bag path, named by the user) for each log. One log file -> `out` is the bag; several
    logs or a directory -> `out` is a directory with one bag per log."""
    logs = named_log_files(inputs)
    if len(logs) == 1 and logs[0][1]:
        # ROS 1 tools know bags by their suffix (`rosbag record -O name` appends it too)
        bag = out if not fmt.ros1 or out.suffix == ".bag" else out.with_name(out.name + ".bag")
        return [(logs[0][0], bag, True)]
    names = [fmt.bag_name(log.stem) for log, _ in logs]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise PribootError(f"two logs would both be exported to {out / dup}; export them separately")
    return [(log, out / name, named) for (log, named), name in zip(logs, names, strict=True)]


def export_logs(inputs: Sequence[Path], out: Path, options: ExportOptions) -> list[ExportSummary]:
    """Export every log; a bad log inside a directory is reported and skipped."""
    plan = plan_export(inputs, out, options.fmt)
    check_bag_paths([bag_path for _, bag_path, _ in plan], options.overwrite, inputs=[log for log, _, _ in plan])
    towns: dict[str, Town] = {}
    done = []
    for log, bag_path, named in tqdm(plan, desc="exporting", unit="log", disable=len(plan) < 2):
        try:
            done.append(export_log(log, bag_path, options, towns))
        except PribootError as exc:
            if named:
                raise
            print(f"priboot: warning: skipped {exc}", file=sys.stderr)
    return done
