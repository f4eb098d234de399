"""The server's connection gate: at most `max_clients` connections at once.

ZeroMQ asks a ZAP handler about every new connection after TCP accepts it and before any
message of it can arrive; this gate is that handler, on a thread of its own, and counts the
server socket's live connections from the socket's monitor (accepted, then disconnected). A
connection over the limit is refused at its handshake: it never buffers a byte of a request,
and its client's ExpertClient says so in one line. Each server has a ZeroMQ context of its own,
so the gate's ZAP endpoint (one a context) never meets another server's.
"""

from __future__ import annotations

import threading

import zmq
from zmq.utils.monitor import recv_monitor_message

ZAP_ENDPOINT = "inproc://zeromq.zap.01"  # fixed by ZeroMQ's ZAP (RFC 27)
ZAP_DOMAIN = b"priboot"  # a NULL-mechanism socket consults ZAP only when it names a domain
REFUSED_STATUS = b"400"


class ConnectionGate:
    """Admit at most `max_clients` connections to `socket` (call before it binds)."""

    def __init__(self, context: zmq.Context, socket: zmq.Socket, max_clients: int) -> None:
        self.max_clients = max_clients
        self.refused = 0
        self._live: set[int] = set()  # the accepted connections' file descriptors
        self._zap = context.socket(zmq.REP)
        self._zap.setsockopt(zmq.LINGER, 0)
        self._zap.bind(ZAP_ENDPOINT)
        socket.setsockopt(zmq.ZAP_DOMAIN, ZAP_DOMAIN)
        self._monitor = socket.get_monitor_socket(zmq.EVENT_ACCEPTED | zmq.EVENT_DISCONNECTED)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="priboot-serve-gate", daemon=True)

    @property
    def clients(self) -> int:
        return len(self._live)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._zap.close()
        self._monitor.close()

    def _run(self) -> None:
        poller = zmq.Poller()
        poller.register(self._zap, zmq.POLLIN)
        poller.register(self._monitor, zmq.POLLIN)
        while not self._stop.is_set():
            ready = dict(poller.poll(100))
            self._count()  # before answering: a connection's accept is queued before its handshake
            if self._zap in ready:
                self._answer(self._zap.recv_multipart())

    def _count(self) -> None:
        while self._monitor.poll(0):
            event = recv_monitor_message(self._monitor)
            fd = int(event["value"])
            if event["event"] == zmq.EVENT_ACCEPTED:
                self._live.add(fd)
            else:
                self._live.discard(fd)

    def _answer(self, request: list[bytes]) -> None:
        version, request_id = request[0], request[1]
        admitted = len(self._live) <= self.max_clients  # the asking connection is counted already
        if not admitted:
            self.refused += 1
        status, text = (b"200", b"OK") if admitted else (REFUSED_STATUS, b"the server serves no more clients")
        self._zap.send_multipart([version, request_id, status, text, b"", b""])
