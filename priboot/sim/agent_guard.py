"""A user's agent is untrusted code: every call into it (its import, its factory, `setup`, `reset`,
`act`) runs under a wall-clock limit, and whatever it does there (block, raise, `sys.exit`,
return garbage or NaN) becomes one AgentError line that names the agent, the call, the step and
the user's own failing line. `drive` prints it and exits 2; `generate` records a failed route
and goes on; `benchmark` leaves the route out as failed.

The limit is SIGALRM on the main thread (where every priboot command runs an agent): it breaks
a Python loop, a sleep, a lock or a socket wait alike. Off the main thread (an agent driven from
a thread of the user's) it is an exception raised in that thread, which Python delivers at the
next bytecode: a call blocked inside C code ends when that call returns. Code that never
returns to the interpreter, or that ends the process itself (`os._exit`, a crash), cannot be
stopped in the process: `generate` then records the worker's death as a failed route.
"""

from __future__ import annotations

import ctypes
import math
import signal
import threading
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from numbers import Real
from pathlib import Path
from typing import Any, TypeVar

from logs.errors import PribootError
from priboot.sim.vehicle import Command, Control, SpeedSteer

DEFAULT_AGENT_TIMEOUT_S = 30.0  # per call; a first act may warm a network up, a reset load a town's data
_REPEAT_S = 0.5  # after the limit: raised again this often, for an agent that catches it
_PRIBOOT_ROOTS = tuple(str(Path(__file__).resolve().parents[2] / room) for room in ("priboot", "logs", "metrics",
                                                                                    "datagen"))  # fmt: skip

T = TypeVar("T")


class AgentError(PribootError):
    """A user's agent failed a call: blocked past its limit, raised, exited or returned garbage."""


class _OutOfTime(BaseException):
    """Raised into an agent's call when its limit is up (BaseException: `except Exception` in
    the agent does not swallow it)."""


def check_timeout(timeout_s: float) -> float:
    if isinstance(timeout_s, bool) or not isinstance(timeout_s, Real) or not 0 < timeout_s < math.inf:
        raise PribootError(f"--agent-timeout-s must be a number of seconds > 0, got {timeout_s!r}")
    return float(timeout_s)


@contextmanager
def _wall_clock_limit(timeout_s: float) -> Iterator[list[bool]]:
    """Raise _OutOfTime into the block after `timeout_s` (and every _REPEAT_S after that, until
    the block ends); the yielded list is non-empty once it fired."""
    fired: list[bool] = []
    inside = [True]
    if threading.current_thread() is threading.main_thread():

        def on_alarm(_signum: int, _frame: Any) -> None:
            if inside[0]:
                fired.append(True)
                raise _OutOfTime

        previous = signal.signal(signal.SIGALRM, on_alarm)
        signal.setitimer(signal.ITIMER_REAL, timeout_s, _REPEAT_S)
        try:
            yield fired
        finally:
            inside[0] = False
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous)
        return
    target, done = threading.get_ident(), threading.Event()

    def watchdog() -> None:
        wait_s = timeout_s
        while not done.wait(wait_s) and inside[0]:
            fired.append(True)
            ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(target), ctypes.py_object(_OutOfTime))
            wait_s = _REPEAT_S

    thread = threading.Thread(target=watchdog, name="priboot-agent-watchdog", daemon=True)
    thread.start()
    try:
        yield fired
    finally:
        inside[0] = False
        done.set()
        thread.join()


def where(exc: BaseException, source: str | None = None) -> str:
    """`Type: message (file:line)` at the user's own failing line: the innermost frame in the
    agent's `source` file, else the innermost outside priboot and Python's libraries."""
    frames = traceback.extract_tb(exc.__traceback__)
    own = [f for f in frames if source is not None and Path(f.filename).resolve() == Path(source).resolve()]
    theirs = own or [f for f in frames if not f.filename.startswith(_PRIBOOT_ROOTS) and "importlib" not in f.filename
                     and "site-packages" not in f.filename and not f.filename.startswith("<frozen")]  # fmt: skip
    inner = theirs[-1] if theirs else (frames[-1] if frames else None)
    at = f" ({inner.filename}:{inner.lineno})" if inner is not None else ""
    message = str(exc) if len(str(exc)) <= 200 else f"{str(exc)[:197]}..."
    return f"{type(exc).__name__}: {message}{at}".replace("\n", " ")


def guarded(label: str, call: str, timeout_s: float, source: str | None, fn: Callable[..., T], *args: Any) -> T:
    """`fn(*args)`, the agent `label`'s `call` ("act at step 12"), under the limit; AgentError
    (one line) for whatever goes wrong in it. Ctrl-C is the user's and goes through."""
    try:
        with _wall_clock_limit(timeout_s) as fired:
            result = fn(*args)
    except _OutOfTime:
        raise AgentError(f"agent {label}: {call} took longer than {timeout_s:g} s (--agent-timeout-s)") from None
    except KeyboardInterrupt:
        raise
    except SystemExit as exc:
        raise AgentError(f"agent {label}: {call} called sys.exit({exc.code!r})") from None
    except BaseException as exc:  # noqa: BLE001 - the user's code: whatever it raises, one line
        raise AgentError(f"agent {label}: {call} failed: {where(exc, source)}") from None
    if fired:  # it caught the limit's exception and went on
        raise AgentError(f"agent {label}: {call} took longer than {timeout_s:g} s (--agent-timeout-s)")
    return result


def _number(value: Any) -> bool:
    return isinstance(value, Real) and not isinstance(value, bool) and math.isfinite(value)


def checked_command(label: str, step: int, command: Any, drives: bool) -> Command | None:
    """What an agent's `act` returned, as the world takes it: a SpeedSteer or Control of finite
    numbers (made plain floats) when it drives the ego, None or such a command when SUMO does."""
    if command is None and not drives:
        return None
    fields = {SpeedSteer: ("target_speed_mps", "steer"), Control: ("steer", "throttle", "brake")}.get(type(command))
    if fields is None:
        expected = "a SpeedSteer or Control" + ("" if drives else " (or None)")
        raise AgentError(f"agent {label}: act at step {step} returned {type(command).__name__} "
                         f"{_shown(command)}; it must return {expected} every step")  # fmt: skip
    values = {name: getattr(command, name) for name in fields}
    bad = {name: v for name, v in values.items() if not _number(v)}
    if bad:
        raise AgentError(f"agent {label}: act at step {step} returned {type(command).__name__} whose "
                         f"{', '.join(f'{k}={v!r}' for k, v in bad.items())} is not a finite number")  # fmt: skip
    return type(command)(**{name: float(v) for name, v in values.items()})


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else f"{text[:57]}..."
