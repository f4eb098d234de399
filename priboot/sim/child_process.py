"""A fresh interpreter that hosts one object for this process, spoken to over a socket pair.

The child runs `python -m MODULE FD PARENT_PID` (not a multiprocessing spawn: it never re-imports
the user's script, so a script needs no `if __name__ == "__main__":` guard, and `python -` works).
It dies with its parent; its stderr goes to a file, so when it dies its own last words reach the
user in the error. Messages are pickled between this process and its own child, never over a
network. A reply is ("ok", value) or ("error", one line); the child may also send other tags
(`receive` hands those back as they are).
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import tempfile
from multiprocessing.connection import Connection
from typing import Any

from logs.errors import PribootError

CLOSE_TIMEOUT_S = 10.0


class ChildProcess:
    """One child interpreter running `module`; `what` names it in errors ("the world process of
    route 'r1'")."""

    def __init__(self, module: str, what: str) -> None:
        self.what = what
        ours, theirs = socket.socketpair()
        self._stderr = tempfile.TemporaryFile()  # noqa: SIM115 - closed in close()
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}  # what this process imports
        with theirs:
            command = [sys.executable, "-m", module, str(theirs.fileno()), str(os.getpid())]
            self._process = subprocess.Popen(
                command, pass_fds=[theirs.fileno()], stdin=subprocess.DEVNULL, stderr=self._stderr, env=env
            )
        self._conn = Connection(ours.detach())

    def died(self) -> PribootError:
        """The child is gone: its exit code and its own last words, in one line."""
        with contextlib.suppress(subprocess.TimeoutExpired):
            self._process.wait(1.0)
        self._stderr.seek(0)
        lines = [line.strip() for line in self._stderr.read().decode(errors="replace").splitlines() if line.strip()]
        said = f": {lines[-1]}" if lines else ""
        return PribootError(f"{self.what} died (exit code {self._process.returncode}){said}")

    def send(self, message: Any) -> None:
        try:
            self._conn.send(message)
        except OSError:  # a broken pipe: the child was killed
            raise self.died() from None

    def receive_tagged(self, timeout_s: float | None = None) -> tuple[str, Any]:
        """The child's next message as it came, (tag, value); a child that has said nothing in
        `timeout_s` is killed and reported (a hang must not hang the caller)."""
        try:
            if timeout_s is not None and not self._conn.poll(timeout_s):
                self._process.kill()
                raise PribootError(f"{self.what} did not answer in {timeout_s:g} s; it was stopped")
            tag, value = self._conn.recv()
        except (EOFError, OSError):
            raise self.died() from None
        if tag == "error":
            raise PribootError(value)
        return tag, value

    def receive(self, timeout_s: float | None = None) -> Any:
        """The value of the child's next ("ok", value) reply."""
        return self.receive_tagged(timeout_s)[1]

    @property
    def pid(self) -> int:
        return self._process.pid

    def close(self) -> None:
        if self._process.poll() is None:
            with contextlib.suppress(OSError):  # the child is gone already
                self._conn.send(("close", None))
            try:
                self._process.wait(CLOSE_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait()
        self._conn.close()
        self._stderr.close()


def child_connection() -> Connection:
    """In the child (`python -m MODULE FD PARENT_PID`): arm death with the parent, and the pipe."""
    from priboot.sim.processes import die_with_parent

    die_with_parent(int(sys.argv[2]))
    return Connection(int(sys.argv[1]))
