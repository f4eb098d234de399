"""Hand-written serialisers for the two per-frame messages that dominate export time.

rosbags serialises a message in two generated passes over message objects; for /actors (a
MarkerArray) and /signals (a TrafficSignalArray) that costs ~300 us and ~200 us per Frame.
These functions write the same bytes straight from the Frame: CDR for ROS 2 (little-endian,
after the 4-byte encapsulation header, each primitive aligned to its size from the payload
start) and packed little-endian for ROS 1. Runs of fixed fields are packed by one `struct`
whose padding is worked out once per alignment phase. Tests check the output byte for byte
against rosbags' serialisers of the messages `RosMessages` builds.
"""

from __future__ import annotations

import struct
from functools import cache

import numpy as np

from datagen.rosbag.messages import (
    ACTOR_HEIGHT_M,
    ACTOR_RGBA,
    EGO_HEIGHT_M,
    EGO_RGBA,
    MAP_FRAME,
    MARKER_LIFETIME_S,
    quaternion_from_yaw,
)
from logs.frame import ACTOR_CLASS_NAMES, ActorClass, Frame

Fields = tuple[tuple[int, str], ...]  # (alignment in bytes, struct code) per primitive

_CUBE, _ADD = 1, 0
_LIFETIME_NS = int(MARKER_LIFETIME_S * 1e9)
_EMPTY_STRING: Fields = ((4, "I"), (1, "B"))  # length 1, then the NUL (CDR)
_U32: Fields = ((4, "I"),)
# Marker from `id` to just before `text`: ids, pose, scale, colour, lifetime, frame_locked,
# empty points and colours; for ROS 2 also the empty texture fields.
_MARKER_BODY: Fields = ((4, "i"),) * 3 + ((8, "d"),) * 10 + ((4, "f"),) * 4 + ((4, "i"), (4, "I"), (1, "?")) + _U32 * 2
_MARKER_BODY_ROS2: Fields = _MARKER_BODY + _EMPTY_STRING + ((4, "i"), (4, "I")) + _EMPTY_STRING * 2 + _U32 * 2
_MARKER_TAIL_ROS1: Fields = ((4, "I"), (1, "?"))  # empty mesh_resource, mesh_use_embedded_materials
_MARKER_TAIL_ROS2: Fields = _EMPTY_STRING * 2 + _U32 + ((1, "?"),)  # + empty mesh_file
_MARKER_BODY_CONST_ROS2 = (1, 0, 0, 0, 1, 0, 1, 0, 0, 0)  # texture: "", header (0 s, ""), "", no data, no uv
_MARKER_TAIL_CONST = {True: (0, False), False: (1, 0, 1, 0, 0, False)}
_SIGNAL_BODY: Fields = ((4, "i"), (1, "B"))
_POINTS2: Fields = ((8, "d"),) * 6


@cache
def _struct(phase: int, fields: Fields, ros1: bool) -> struct.Struct:
    """A struct for `fields` starting `phase` bytes past an 8-byte boundary, with CDR padding."""
    fmt, pos = "<", phase
    for align, code in fields:
        if not ros1:
            pad = -pos % align
            fmt += "x" * pad
            pos += pad
        fmt += code
        pos += struct.calcsize("<" + code)
    return struct.Struct(fmt)


class Writer:
    """Appends fields in one wire dialect: ROS 2 CDR (aligned) or ROS 1 (packed)."""

    def __init__(self, ros1: bool) -> None:
        self.ros1 = ros1
        self.buf = bytearray() if ros1 else bytearray(b"\x00\x01\x00\x00")  # CDR, little-endian
        self._origin = 0 if ros1 else 4

    def fields(self, fields: Fields, *values: object) -> None:
        phase = 0 if self.ros1 else (len(self.buf) - self._origin) % 8
        self.buf += _struct(phase, fields, self.ros1).pack(*values)

    def string(self, text: str) -> None:
        data = text.encode()
        if self.ros1:
            self.buf += struct.pack("<I", len(data)) + data
        else:
            self.fields(_U32, len(data) + 1)
            self.buf += data + b"\x00"

    def raw(self, data: bytes) -> None:
        """Pre-serialised bytes that need at most 4-byte alignment and were made 4-aligned."""
        if not self.ros1:
            self.buf += bytes(-(len(self.buf) - self._origin) % 4)
        self.buf += data

    def header_bytes(self, t_ns: int, frame_id: str) -> bytes:
        """A std_msgs/Header as bytes to `raw`-append (it needs only 4-byte alignment)."""
        sec, nsec = divmod(t_ns, 1_000_000_000)
        head = Writer(self.ros1)
        if self.ros1:
            head.fields(_U32, 0)  # seq
        head.fields(((4, "i"), (4, "I")), sec, nsec)
        head.string(frame_id)
        return bytes(head.buf[head._origin :])


def _box(w: Writer, header: bytes, ns: str, marker_id: int, pose: tuple[float, ...], scale: tuple[float, ...],
         rgba: tuple[float, ...], label: str) -> None:  # fmt: skip
    w.raw(header)
    w.string(ns)
    if w.ros1:
        w.fields(_MARKER_BODY, marker_id, _CUBE, _ADD, *pose, *scale, *rgba, 0, _LIFETIME_NS, False, 0, 0)
    else:
        w.fields(_MARKER_BODY_ROS2, marker_id, _CUBE, _ADD, *pose, *scale, *rgba, 0, _LIFETIME_NS, False, 0, 0,
                 *_MARKER_BODY_CONST_ROS2)  # fmt: skip
    w.string(label)
    w.fields(_MARKER_TAIL_ROS1 if w.ros1 else _MARKER_TAIL_ROS2, *_MARKER_TAIL_CONST[w.ros1])


def actor_markers_bytes(frame: Frame, t_ns: int, ros1: bool, marker_ids: dict[str, int]) -> bytes:
    """The bytes of RosMessages.actor_markers(frame); marker_ids is updated the same way."""
    w = Writer(ros1)
    header = w.header_bytes(t_ns, MAP_FRAME)
    actors, ego = frame.actors, frame.ego
    w.fields(_U32, len(actors) + 1)
    _box(w, header, "ego", 0, (ego.x_m, ego.y_m, 0.5 * EGO_HEIGHT_M, *quaternion_from_yaw(ego.yaw_rad)),
         (ego.length_m, ego.width_m, EGO_HEIGHT_M), EGO_RGBA, "ego")  # fmt: skip
    for actor_id, cls, pose, extent in zip(
        actors.ids.tolist(), actors.actor_class.tolist(), actors.pose.tolist(), actors.extent_m.tolist(), strict=True
    ):
        marker_id = marker_ids.setdefault(actor_id, len(marker_ids) + 1)
        kind = ActorClass(cls)
        height = ACTOR_HEIGHT_M[kind]
        centre = (pose[0], pose[1], 0.5 * height, *quaternion_from_yaw(pose[2]))
        _box(w, header, ACTOR_CLASS_NAMES[cls], marker_id, centre, (extent[0], extent[1], height), ACTOR_RGBA[kind],
             actor_id)  # fmt: skip
    return bytes(w.buf)


class SignalsWire:
    """The bytes of RosMessages.signals(frame, t_ns, stop_lines), for one bag. A link's element
    (its ids, lanes, stop line and state) is the same every Frame but for the state, so each is
    serialised once per state and alignment phase and then copied."""

    def __init__(self, stop_lines: dict[tuple[str, int], tuple[str, str, np.ndarray]], ros1: bool) -> None:
        self.stop_lines, self.ros1 = stop_lines, ros1
        self._elements: dict[tuple[str, int, int, int], bytes] = {}

    def _element(self, tls_id: str, link: int, state: int, phase: int) -> bytes:
        w = Writer(self.ros1)
        w.buf += bytes(phase)  # start at the same alignment phase as in the message
        from_lane, to_lane, seg = self.stop_lines.get((tls_id, link), ("", "", np.zeros((2, 2))))
        w.string(tls_id)
        w.fields(_SIGNAL_BODY, link, state)
        w.string(from_lane)
        w.string(to_lane)
        w.fields(_POINTS2, float(seg[0, 0]), float(seg[0, 1]), 0.0, float(seg[1, 0]), float(seg[1, 1]), 0.0)
        return bytes(w.buf[w._origin + phase :])

    def __call__(self, frame: Frame, t_ns: int) -> bytes:
        w = Writer(self.ros1)
        w.raw(w.header_bytes(t_ns, MAP_FRAME))
        s = frame.signals
        w.fields(_U32, len(s))
        for tls_id, link, state in zip(s.tls_ids.tolist(), s.link_index.tolist(), s.state.tolist(), strict=True):
            phase = 0 if self.ros1 else (len(w.buf) - w._origin) % 8  # elements start 4-aligned: 0 or 4
            key = (tls_id, link, state, phase)
            element = self._elements.get(key)
            if element is None:
                element = self._elements[key] = self._element(tls_id, link, state, phase)
            w.buf += element
        return bytes(w.buf)
