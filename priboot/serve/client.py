"""A Python client of `priboot serve`. One client per thread or process (ZeroMQ sockets are
not shared between threads).

    client = ExpertClient("tcp://127.0.0.1:7701")
    reply = client.act(bev_u8, measurements)      # (C, H, W) uint8, (11,) float32
    reply.target_speed_mps, reply.steer, reply.waypoints_m
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import zmq

from logs.codec import encode_frame
from logs.errors import PribootError
from logs.frame import Frame
from priboot.serve import protocol as wire


@dataclass(frozen=True)
class ExpertReply:
    target_speed_mps: float  # the command (after the expert's stop floor)
    steer: float
    waypoints_m: np.ndarray  # (K, 2) ego frame
    network_target_speed_mps: float
    model: str
    batch_size: int
    spread: np.ndarray | None = None  # [target speed m/s, path m]; None from a server without spread heads


def _as_bev_u8(bev: np.ndarray) -> np.ndarray:
    """The BEV as the wire carries it: uint8 as it is, or an array of another type whose every
    value is 0 or 255 (a float mask); anything else would be wrapped modulo 256 or cut, so it is
    refused with one line."""
    array = np.asarray(bev)
    if array.dtype != np.uint8:
        if array.dtype.kind not in "biuf" or not np.isin(array, (0, 255)).all():
            raise PribootError(
                f"the BEV must be uint8 (0-255), or of another type holding only 0 and 255; got {array.dtype} "
                "with other values: scale and convert it yourself (np.uint8), nothing was sent"
            )
        array = array.astype(np.uint8)
    return np.ascontiguousarray(array)


BEV_ENCODINGS = ("auto", "raw", "bits")
_LOCAL_HOSTS = ("tcp://127.", "tcp://localhost:", "tcp://[::1]:", "ipc://", "inproc://")
REFUSAL_WAIT_MS = 500  # after a send that no server took: time for the handshake refusal to be reported


class ExpertClient:
    """Requests time out after `timeout_s`; the socket is then replaced (a fresh connection)
    and the request is sent again up to `retries` times before a PribootError.

    `bev_encoding`: how `act` sends the BEV. "raw" (331 KB for `default`), "bits" (bit-packed,
    ~62 KB, lossless: protocol version 2), or "auto": raw to a server on this machine, where
    copying is cheaper than packing (measured: 2,670 against 1,951 actions/s through the
    transport alone, 32 clients), bits to another machine, where the link is the bound (a
    1 Gbit/s link carries ~370 raw BEVs a second)."""

    def __init__(self, address: str, timeout_s: float = 5.0, retries: int = 1, bev_encoding: str = "auto") -> None:
        if not address.startswith(("tcp://", "ipc://", "inproc://")):
            raise PribootError(f"expert server address must look like tcp://HOST:PORT, got {address!r}")
        if bev_encoding not in BEV_ENCODINGS:
            raise PribootError(f"bev_encoding must be one of {', '.join(BEV_ENCODINGS)}, got {bev_encoding!r}")
        if bev_encoding == "auto":
            bev_encoding = "raw" if address.startswith(_LOCAL_HOSTS) else "bits"
        self.address, self.timeout_s, self.retries, self.bev_encoding = address, timeout_s, retries, bev_encoding
        self._context = zmq.Context.instance()
        self._ids = itertools.count(1)
        self._socket: zmq.Socket | None = None
        self._monitor: zmq.Socket
        self.max_message_bytes: int | None = None  # the server's (its info), learnt before the first observation
        self.version = wire.SCHEMA_VERSION  # what act speaks: the server's version where it is older (info)
        self._connect()

    def _connect(self) -> None:
        self._close_socket()
        self._socket = self._context.socket(zmq.DEALER)
        self._socket.setsockopt(zmq.LINGER, 0)
        # A DEALER with no live pipe (refused at the handshake, or the server gone) blocks its
        # send for ever: bound it like the wait for the answer.
        self._socket.setsockopt(zmq.SNDTIMEO, max(1, int(self.timeout_s * 1000)))
        self._monitor = self._socket.get_monitor_socket(zmq.EVENT_HANDSHAKE_FAILED_AUTH)
        self._socket.connect(self.address)

    def _close_socket(self) -> None:
        if self._socket is not None:
            self._socket.disable_monitor()
            self._monitor.close(linger=0)
            self._socket.close(linger=0)
            self._socket = None

    def _refused(self, wait_ms: int = 0) -> bool:
        """Whether the server refused this connection at its handshake (it serves no more clients)."""
        return bool(self._monitor.poll(wait_ms))

    def request(self, message: dict[str, Any] | bytes) -> dict[str, Any]:
        """Send one request (a map, or packed bytes with their own id) and return the reply map."""
        payload = wire.pack(message) if isinstance(message, dict) else message
        limit = self.max_message_bytes or wire.MAX_MESSAGE_BYTES
        if len(payload) > limit:  # the server's ZeroMQ would drop the connection unanswered
            raise PribootError(f"request of {len(payload)} bytes is over the server's limit of {limit}; not sent")
        request_id = message.get("id") if isinstance(message, dict) else None
        for _ in range(self.retries + 1):
            assert self._socket is not None
            unsent = False
            try:
                self._socket.send(payload)
                deadline = time.monotonic() + self.timeout_s
            except zmq.Again:  # no server to take it within the timeout: as if it did not answer
                deadline, unsent = time.monotonic(), True
            while (left := deadline - time.monotonic()) > 0:
                if not self._socket.poll(left * 1000.0):
                    break
                reply = wire.unpack(self._socket.recv(), 1 << 30)
                if request_id is None or reply.get("id") == request_id:  # a late answer to an old request is dropped
                    return reply
                if reply.get("id") is None and reply.get("ok") is False:
                    return reply  # the server could not read this request's id: its error is this request's
            if self._refused(REFUSAL_WAIT_MS if unsent else 0):
                raise PribootError(f"the expert server at {self.address} refused this client: it serves as many "
                                   "clients as it takes (--max-clients); close some, or start it with more")
            self._connect()  # the server may have restarted: a fresh connection for the next try
        raise PribootError(f"the expert server at {self.address} did not answer within {self.timeout_s:g} s")

    def _checked(self, message: dict[str, Any]) -> dict[str, Any]:
        reply = self.request(message)
        if not reply.get("ok"):
            raise PribootError(f"expert server: {reply.get('error', 'malformed reply')}")
        return reply

    def info(self) -> dict[str, Any]:
        """The server's info (asked at version 1, which every server reads); it also sets the
        version this client speaks to it: its own, or the server's if that is older."""
        info = self._checked({"v": 1, "id": next(self._ids), "op": "info"})
        limit = info.get("max_message_bytes")
        self.max_message_bytes = limit if isinstance(limit, int) and limit > 0 else wire.MAX_MESSAGE_BYTES
        schema = info.get("schema")
        self.version = min(wire.SCHEMA_VERSION, schema) if isinstance(schema, int) and schema >= 1 else 1
        return info

    def _learn_limits(self) -> None:
        """The server's message limit, once: a larger request would be dropped unanswered."""
        if self.max_message_bytes is None:
            self.info()

    def act(self, bev_u8: np.ndarray, measurement: np.ndarray) -> ExpertReply:
        """The expert's decision for a BEV (C, H, W) and measurements (the BEV sent as
        `bev_encoding` says)."""
        self._learn_limits()
        request_id = next(self._ids)
        bev_u8 = _as_bev_u8(bev_u8)
        if bev_u8.ndim != 3:
            raise PribootError(f"the BEV must be (C, H, W), got shape {bev_u8.shape}; nothing was sent")
        bits = self.bev_encoding == "bits" and self.version >= 2  # a version-1 server reads only the raw BEV
        bev = wire.pack_bev(bev_u8) if bits else {"bev": bev_u8.tobytes(), "bev_shape": list(bev_u8.shape)}
        return self._parse(self._checked({
            "v": self.version, "id": request_id, "op": "act", **bev,
            "measurements": np.ascontiguousarray(measurement, "<f4").tobytes(),
        }))  # fmt: skip

    def act_frame(self, session: str, town: str, edges: list[str], start_offset_m: float, frame: Frame) -> ExpertReply:
        """The server rasterises `frame` (send a session's frames in order: history channels)."""
        self._learn_limits()
        return self._parse(self._checked({
            "v": self.version, "id": next(self._ids), "op": "act_frame", "session": session, "town": town,
            "route": {"edges": list(edges), "start_offset_m": float(start_offset_m)}, "frame": encode_frame(frame),
        }))  # fmt: skip

    def end_session(self, session: str) -> None:
        self._checked({"v": self.version, "id": next(self._ids), "op": "end_session", "session": session})

    @staticmethod
    def _parse(reply: dict[str, Any]) -> ExpertReply:
        try:
            shape = tuple(reply["waypoints_shape"])
            waypoints = np.frombuffer(reply["waypoints_m"], "<f4").reshape(shape)
            command = reply["command"]
            spread = reply.get("spread")
            return ExpertReply(
                float(command["target_speed_mps"]), float(command["steer"]), waypoints,
                float(reply["target_speed_mps"]), str(reply["model"]), int(reply["batch_size"]),
                None if spread is None else np.asarray(spread, np.float32).reshape(2),
            )  # fmt: skip
        except (KeyError, TypeError, ValueError) as exc:
            raise PribootError(f"expert server: malformed reply ({exc})") from None

    def close(self) -> None:
        self._close_socket()

    def __enter__(self) -> ExpertClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
