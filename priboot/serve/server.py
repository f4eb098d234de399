"""`priboot serve`: the expert answering many trainer processes at once, with dynamic batching.

One thread owns the ROUTER socket: it drains every request that has arrived, answers `info`
and bad requests at once, and hands the observations gathered to the network as one batch, as
soon as `max_batch` are waiting, every active client is, or the oldest has waited
`max_wait_ms`. The network runs on a thread of its own (ONNX Runtime and OpenVINO compute
without the GIL), one batch at a time: while it computes, the loop sends the last batch's
replies and gathers the next batch, so the clients' work and the network's overlap. A bad
request gets an error reply and nobody else notices.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import queue
import time
from collections import OrderedDict, deque
from dataclasses import dataclass, field
from threading import Event, Thread
from typing import Any

import numpy as np
import zmq

from logs.codec import decode_frame
from logs.errors import PribootError
from logs.frame import frame_problem
from priboot.bev.render import BevDrive, BevRenderer
from priboot.expert.checkpoint import checkpoint_sha256
from priboot.expert.device import DEFAULT_DEVICE
from priboot.expert.features import LAYOUT, MEASUREMENT_SIZE, measurements
from priboot.expert.policy import ExpertPolicy
from priboot.map.route_path import build_route_path
from priboot.map.town import Town
from priboot.serve import protocol as wire
from priboot.serve.gate import ConnectionGate
from priboot.serve.protocol import SCHEMA_VERSION, SPREAD_VERSION, ProtocolError
from priboot.sim.routes import Route, validate_route
from priboot.towns import recipe_names
from priboot.towns.cache import cached_town_path, is_intact

MAX_SESSIONS = 256
ACTIVE_S = 1.0  # a client that sent within this long counts as active


@dataclass
class BatchStats:
    requests: int = 0
    errors: int = 0
    batches: int = 0
    largest_batch: int = 0
    recent_sizes: deque = field(default_factory=lambda: deque(maxlen=1000))

    def to_dict(self) -> dict[str, Any]:
        mean = float(np.mean(self.recent_sizes)) if self.recent_sizes else 0.0
        return {"requests": self.requests, "errors": self.errors, "batches": self.batches,
                "largest_batch": self.largest_batch, "mean_batch_recent": round(mean, 2)}  # fmt: skip


@dataclass
class _Pending:
    identity: bytes
    request_id: int
    bev: np.ndarray
    measurement: np.ndarray
    received_s: float
    version: int  # the request's schema version: what its reply may carry


class _Inference:
    """The network on a thread of its own, one batch at a time. A finished batch is announced on
    an inproc socket that the loop polls beside the ROUTER (zmq sockets stay on one thread each)."""

    _ids = itertools.count()

    def __init__(self, policy: ExpertPolicy, context: zmq.Context) -> None:
        self.policy, self.busy = policy, False
        self._jobs: queue.SimpleQueue[list[_Pending] | None] = queue.SimpleQueue()
        self._done: deque[tuple[list[_Pending], Any]] = deque()
        address = f"inproc://priboot-inference-{next(self._ids)}"
        self.wake = context.socket(zmq.PAIR)
        self.wake.bind(address)
        self._notify = context.socket(zmq.PAIR)  # used by the thread alone once it starts
        self._notify.connect(address)
        self._thread = Thread(target=self._work, name="priboot-inference", daemon=True)
        self._thread.start()

    def submit(self, batch: list[_Pending]) -> None:
        self.busy = True
        self._jobs.put(batch)

    def _work(self) -> None:
        while (batch := self._jobs.get()) is not None:
            try:
                result: Any = self.policy.act(np.stack([p.bev for p in batch]),
                                              np.stack([p.measurement for p in batch]))  # fmt: skip
            except Exception as exc:  # noqa: BLE001 - reported to each client of the batch
                result = exc
            self._done.append((batch, result))
            self._notify.send(b"")
        self._notify.close(linger=0)

    def finished(self) -> list[tuple[list[_Pending], Any]]:
        """The batches done since the last call, with their actions or the exception raised."""
        with contextlib.suppress(zmq.Again):
            while True:
                self.wake.recv(zmq.NOBLOCK)
        done = []
        while self._done:
            done.append(self._done.popleft())
        if done:
            self.busy = False
        return done

    def close(self) -> None:
        self._jobs.put(None)
        self._thread.join(timeout=60)
        self.wake.close(linger=0)


class ExpertServer:
    """What the server holds in memory is bounded (protocol.md, "Limits"): at most `max_clients`
    connections (more are refused at their handshake), each with at most
    `wire.QUEUED_REQUESTS` whole requests and one partly received message of at most
    `max_message_bytes` buffered; `max_request_bytes` (default: the model's raw BEV plus
    `wire.REQUEST_MARGIN_BYTES`) is the largest request answered, and up to twice that an
    error reply still comes."""

    def __init__(
        self, policy: ExpertPolicy, address: str, max_batch: int = wire.DEFAULT_MAX_BATCH,
        max_wait_ms: float = wire.DEFAULT_MAX_WAIT_MS, max_request_bytes: int | None = None, model_hash: str = "",
        max_clients: int = wire.DEFAULT_MAX_CLIENTS,
    ) -> None:  # fmt: skip
        if max_batch < 1 or not 0 <= max_wait_ms < math.inf:
            raise PribootError(f"max_batch must be >= 1 and max_wait_ms >= 0, got {max_batch}, {max_wait_ms}")
        if max_clients < 1:
            raise PribootError(f"max_clients must be >= 1, got {max_clients}")
        self.policy, self.max_batch, self.max_wait_s = policy, max_batch, max_wait_ms / 1000.0
        self.model_hash = model_hash
        c = policy.model.config
        self.bev_shape = (c.channels, c.height_px, c.width_px)
        self.max_request_bytes = max_request_bytes or wire.request_limit_bytes(self.bev_shape)
        self.max_message_bytes = 2 * self.max_request_bytes
        self.stats = BatchStats()
        self.stopping = Event()
        self._context = zmq.Context()  # its own: the gate's ZAP endpoint is one per context
        self._socket = self._context.socket(zmq.ROUTER)
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.setsockopt(zmq.MAXMSGSIZE, self.max_message_bytes)  # beyond this zmq drops the peer
        self._socket.setsockopt(zmq.SNDHWM, wire.MAX_QUEUED_REPLIES)  # a client that never reads: replies dropped
        self._socket.setsockopt(zmq.RCVHWM, wire.QUEUED_REQUESTS)  # a client that sends ahead: it waits
        self.gate = ConnectionGate(self._context, self._socket, max_clients)
        try:
            self._socket.bind(address)
        except zmq.ZMQError as exc:
            self.gate.stop()
            self._socket.close()
            self._context.term()
            raise PribootError(f"cannot listen on {address}: {exc}") from None
        self.address = self._socket.getsockopt_string(zmq.LAST_ENDPOINT)
        self._pending: list[_Pending] = []
        self._active: dict[bytes, float] = {}  # client identity -> when it last sent, oldest first
        self._towns: dict[str, Town] = {}
        self._renderers: dict[str, BevRenderer] = {}  # per town; each session is a drive of its town's
        self._sessions: OrderedDict[str, tuple[tuple, BevDrive, Any]] = OrderedDict()
        self._inference = _Inference(policy, self._context)

    # ---- the loop ----------------------------------------------------------------------------
    def serve_forever(self) -> None:
        inference = self._inference
        listening, waiting = zmq.Poller(), zmq.Poller()  # with a full batch waiting, only for the network
        listening.register(self._socket, zmq.POLLIN)
        for poller in (listening, waiting):
            poller.register(inference.wake, zmq.POLLIN)
        self.gate.start()
        try:
            while not self.stopping.is_set():
                timeout_ms = 100.0
                if self._pending and not inference.busy:
                    timeout_ms = max(0.0, (self._pending[0].received_s + self.max_wait_s - time.perf_counter()) * 1e3)
                full = len(self._pending) >= self.max_batch
                ready = dict((waiting if full else listening).poll(timeout_ms))
                if inference.wake in ready:
                    self._reply_finished()
                if self._socket in ready:
                    self._drain()
                if self._pending and not inference.busy and self._batch_due():
                    self._start_batch()
            while self._pending or inference.busy:  # answer what was accepted before stopping
                if not inference.busy:
                    self._start_batch()
                if waiting.poll(1000):
                    self._reply_finished()
        finally:
            self.close()

    def close(self) -> None:
        """Release the port, the gate and the network's thread (serve_forever does it when it stops)."""
        if not self._socket.closed:
            self.gate.stop()
            self._inference.close()
            self._socket.close()
            self._context.term()

    def _batch_due(self) -> bool:
        """Full, or every client active in the last second is waiting (a trainer has one
        request out at a time, so waiting longer only adds latency), or max_wait is up."""
        now = time.perf_counter()
        if len(self._active) > 4 * self.max_batch or next(iter(self._active.values()), now) < now - ACTIVE_S:
            self._active = {k: t for k, t in self._active.items() if t >= now - ACTIVE_S}
        waiting = {p.identity for p in self._pending}
        everyone = waiting >= set(self._active)
        return len(self._pending) >= self.max_batch or everyone or now - self._pending[0].received_s >= self.max_wait_s

    def stop(self) -> None:
        self.stopping.set()

    def _drain(self) -> None:
        while len(self._pending) < self.max_batch:
            try:
                parts = self._socket.recv_multipart(zmq.NOBLOCK, copy=True)
            except zmq.Again:
                return
            if len(parts) < 2:
                continue
            identity, payload = parts[0], parts[-1]
            self.stats.requests += 1
            self._active.pop(identity, None)
            self._active[identity] = time.perf_counter()  # re-inserted: the dict stays oldest first
            self._handle(identity, payload)

    def _handle(self, identity: bytes, payload: bytes) -> None:
        request_id = None
        try:
            try:
                message = wire.unpack(payload, self.max_request_bytes)
            except ProtocolError:  # too large or a field too long: the id may still be read
                request_id = wire.peek_id(payload)
                raise
            request_id = message.get("id") if isinstance(message.get("id"), int) else None
            request_id, op = wire.check_header(message)
            if op == "info":
                self._reply(identity, {"v": SCHEMA_VERSION, "id": request_id, "ok": True, **self.info()})
            elif op == "act":
                bev, meas = wire.observation(message, self.bev_shape, MEASUREMENT_SIZE)
                _check_measurements(meas)
                self._pending.append(_Pending(identity, request_id, bev, meas, time.perf_counter(), message["v"]))
            elif op == "act_frame":
                bev, meas = self._rasterise(message)
                self._pending.append(_Pending(identity, request_id, bev, meas, time.perf_counter(), message["v"]))
            else:
                self._sessions.pop(wire.field(message, "session", str), None)
                self._reply(identity, {"v": SCHEMA_VERSION, "id": request_id, "ok": True})
        except PribootError as exc:  # ProtocolError, and a bad town, route or frame
            self.stats.errors += 1
            self._send(identity, wire.error_reply(request_id, str(exc)))
        except Exception as exc:  # a request must never take the server down
            self.stats.errors += 1
            self._send(identity, wire.error_reply(request_id, f"request could not be handled ({type(exc).__name__})"))

    def _rasterise(self, message: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        session = wire.field(message, "session", str)
        town_name = wire.field(message, "town", str)
        route = wire.field(message, "route", dict)
        edges = tuple(wire.field(route, "edges", list))
        start_m = float(wire.field(route, "start_offset_m", (int, float)))
        if not edges or not all(isinstance(e, str) for e in edges):
            raise ProtocolError("route.edges must be a non-empty list of edge ids")
        key = (town_name, edges, start_m)
        entry = self._sessions.get(session)
        if entry is None or entry[0] != key:
            town = self._town(town_name)
            try:  # the rules of a route file's routes: known, connected edges, a start on the first
                validate_route(town, Route("act_frame", town_name, edges, start_m))
            except PribootError as exc:
                raise ProtocolError(str(exc).replace("route 'act_frame': ", "route: ")) from None
            path = build_route_path(town, edges, start_m)
            renderer = self._renderers.get(town_name)
            if renderer is None:
                renderer = self._renderers[town_name] = BevRenderer(town, self.policy.bev_config)
            drive = renderer.start_drive(path)
            entry = (key, drive, path)
            self._sessions[session] = entry
            while len(self._sessions) > MAX_SESSIONS:
                self._sessions.popitem(last=False)
        self._sessions.move_to_end(session)
        _, drive, path = entry
        try:
            frame = decode_frame(wire.field(message, "frame", bytes))
        except PribootError:
            raise
        except Exception as exc:
            raise ProtocolError(f"frame cannot be decoded ({type(exc).__name__})") from None
        problem = frame_problem(frame)
        if problem is not None:
            raise ProtocolError(f"frame: {problem}")
        meas = measurements(frame, path)
        _check_measurements(meas)
        return drive.push(frame), meas

    def _town(self, name: str) -> Town:
        """The towns loaded at start (--towns, by the names given there) and the built-in towns
        already built on this machine: nothing a client names opens a file of its choice or
        starts a build, and the cache holds at most these."""
        town = self._towns.get(name)
        if town is not None:
            return town
        if name not in recipe_names():
            served = ", ".join(sorted({*self._towns, *recipe_names()}))
            raise ProtocolError(f"town {wire.shown(name)} is not served here; served: {served} "
                                "(start priboot serve with --towns to serve others)")  # fmt: skip
        if not is_intact(cached_town_path(name)):  # missing or damaged: loading it would start a build
            raise ProtocolError(f"town {name!r} is not built on the server; start priboot serve with --towns {name}")
        town = self._towns[name] = Town.load(name)
        return town

    def _start_batch(self) -> None:
        batch, self._pending = self._pending[: self.max_batch], self._pending[self.max_batch :]
        self._inference.submit(batch)

    def _reply_finished(self) -> None:
        for batch, result in self._inference.finished():
            self._reply_batch(batch, result)

    def _reply_batch(self, batch: list[_Pending], actions: Any) -> None:
        if isinstance(actions, Exception):  # cannot happen with checked inputs; if it does, say so and serve on
            self.stats.errors += len(batch)
            for p in batch:
                self._send(p.identity, wire.error_reply(p.request_id, f"inference failed ({type(actions).__name__})"))
            return
        self.stats.batches += 1
        self.stats.largest_batch = max(self.stats.largest_batch, len(batch))
        self.stats.recent_sizes.append(len(batch))
        for p, a in zip(batch, actions, strict=True):
            waypoints = np.ascontiguousarray(a.waypoints_m, "<f4")
            outputs = [a.command.target_speed_mps, a.command.steer, a.target_speed_mps]
            if not (np.all(np.isfinite(waypoints)) and np.all(np.isfinite(outputs))):  # inputs far out of range
                self.stats.errors += 1
                message = "the expert's output is not finite for this input (measurements or BEV far out of range)"
                self._send(p.identity, wire.error_reply(p.request_id, message))
                continue
            reply = {
                "v": SCHEMA_VERSION, "id": p.request_id, "ok": True,
                "command": {"target_speed_mps": a.command.target_speed_mps, "steer": a.command.steer},
                "waypoints_m": waypoints.tobytes(), "waypoints_shape": list(waypoints.shape),
                "target_speed_mps": a.target_speed_mps, "model": self.model_hash, "batch_size": len(batch),
            }  # fmt: skip
            if p.version >= SPREAD_VERSION:
                reply["spread"] = None if a.spread is None else [float(x) for x in a.spread]
            self._reply(p.identity, reply)

    def _reply(self, identity: bytes, message: dict[str, Any]) -> None:
        self._send(identity, wire.pack(message))

    def _send(self, identity: bytes, payload: bytes) -> None:
        with contextlib.suppress(zmq.ZMQError):  # the client went away (or its queue is full)
            self._socket.send_multipart([identity, payload], zmq.NOBLOCK)

    def preload(self, towns: dict[str, Town]) -> None:
        self._towns.update(towns)

    def info(self) -> dict[str, Any]:
        return {
            "schema": SCHEMA_VERSION, "model": self.model_hash, "bev_config": self.policy.bev_config.to_dict(),
            "bev_shape": list(self.bev_shape), "measurement_size": MEASUREMENT_SIZE,
            "max_batch": self.max_batch, "max_wait_ms": self.max_wait_s * 1000.0, "stats": self.stats.to_dict(),
            "towns": sorted(self._towns), "max_request_bytes": self.max_request_bytes,
            "max_message_bytes": self.max_message_bytes, "max_clients": self.gate.max_clients,
            "clients": self.gate.clients, "refused_clients": self.gate.refused,
            "spread": self.policy.has_spread,
        }  # fmt: skip


def _check_measurements(measurement: np.ndarray) -> None:
    """Measurements within what a road vehicle can give (protocol.md): the network's answer to
    1e30 m/s is 1e30 m, which no trainer should receive as an expert's."""
    problem = LAYOUT.range_problem(measurement)
    if problem is not None:
        raise ProtocolError(problem)


def make_server(
    checkpoint: str | None, host: str, port: int, max_batch: int, max_wait_ms: float, threads: int,
    towns: tuple[str, ...] = (), runtime: str | None = None, calibration: str | None = None,
    max_clients: int = wire.DEFAULT_MAX_CLIENTS, device: str = DEFAULT_DEVICE,
) -> ExpertServer:  # fmt: skip
    """A server listening on host:port; `towns` are loaded now rather than on the first
    act_frame that names them (a town takes seconds to load, which would stall every client)."""
    import torch

    if not 0 <= port <= 65535:
        raise PribootError(f"--port must be within 0-65535 (0: any free port), got {port}")
    if threads < 1:
        raise PribootError(f"--threads must be >= 1, got {threads}")
    torch.set_num_threads(threads)
    policy = ExpertPolicy.load(checkpoint, runtime=runtime, calibration=calibration, device=device)
    loaded = {name: Town.load(name) for name in towns}
    if max_clients < 1:
        raise PribootError(f"--max-clients must be >= 1, got {max_clients}")
    server = ExpertServer(policy, f"tcp://{host}:{port}", max_batch, max_wait_ms,
                          model_hash=checkpoint_sha256(checkpoint)[:16], max_clients=max_clients)  # fmt: skip
    server.preload(loaded)
    return server
