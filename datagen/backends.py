"""Where routes run: a local process pool (default) or a Ray cluster. Both run the same
`generate_route` and hand back (task, record or error) pairs as routes finish."""

from __future__ import annotations

import os
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context
from typing import Any, Protocol

from datagen.job import JobSpec
from datagen.records import RouteRecord
from datagen.tasks import RouteTask
from datagen.worker import failure_reason, generate_route
from logs.errors import PribootError
from priboot.sim.processes import die_with_parent

Finished = tuple[RouteTask, int, RouteRecord | None, str | None]  # task, attempt, record, error


class Backend(Protocol):
    slots: int

    def submit(self, task: RouteTask, attempt: int) -> None: ...

    def finished(self) -> list[Finished]:
        """Block until at least one submitted route is done; return every done one."""
        ...

    def close(self) -> None: ...

    def abort(self) -> None:
        """Stop now (Ctrl-C): running routes are dropped, their .part files stay for the next run."""
        ...


class InlineBackend:
    """Routes one after another in this process: for debugging (pdb, profilers) and tests."""

    slots = 1

    def __init__(self, job: JobSpec, out_dir: str) -> None:
        self.job, self.out_dir = job, out_dir
        self._queue: list[tuple[RouteTask, int]] = []

    def submit(self, task: RouteTask, attempt: int) -> None:
        self._queue.append((task, attempt))

    def finished(self) -> list[Finished]:
        task, attempt = self._queue.pop(0)
        try:
            return [(task, attempt, generate_route(task, self.job, self.out_dir, attempt), None)]
        except Exception as exc:  # RouteFailed, or writing the record failed (disk full, ...)
            return [(task, attempt, None, failure_reason(exc))]

    def close(self) -> None:
        self._queue.clear()

    abort = close


class LocalBackend:
    """`workers` spawned processes; a pool broken by a dying worker (killed, out of memory) is
    replaced, and the routes it held come back as failed attempts."""

    def __init__(self, job: JobSpec, out_dir: str) -> None:
        self.job, self.out_dir, self.slots = job, out_dir, job.workers
        self._pool: ProcessPoolExecutor | None = None
        self._running: dict[Future, tuple[RouteTask, int]] = {}
        self._pool_of: dict[Future, ProcessPoolExecutor] = {}

    def _executor(self) -> ProcessPoolExecutor:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(
                max_workers=self.slots,
                mp_context=get_context("spawn"),
                initializer=die_with_parent,
                initargs=(os.getpid(),),
            )
        return self._pool

    def submit(self, task: RouteTask, attempt: int) -> None:
        try:
            future = self._executor().submit(generate_route, task, self.job, self.out_dir, attempt)
        except BrokenProcessPool:  # a worker died since the last route finished: a fresh pool takes this one
            self._replace_pool()
            future = self._executor().submit(generate_route, task, self.job, self.out_dir, attempt)
        self._running[future] = (task, attempt)
        self._pool_of[future] = self._executor()

    def finished(self) -> list[Finished]:
        done, _ = wait(self._running, return_when=FIRST_COMPLETED)
        out: list[Finished] = []
        broken = False
        for future in done:
            task, attempt = self._running.pop(future)
            pool = self._pool_of.pop(future)
            try:
                out.append((task, attempt, future.result(), None))
            except BrokenProcessPool:
                broken = broken or pool is self._pool  # (a pool already replaced at submit stays replaced)
                out.append((task, attempt, None, "its worker process died (killed or out of memory)"))
            except Exception as exc:  # RouteFailed, or writing the record failed (disk full, ...)
                out.append((task, attempt, None, failure_reason(exc)))
        if broken:
            self._replace_pool()
        return out

    def _replace_pool(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool = None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
        self._pool = None

    def abort(self) -> None:
        # Do not wait for running routes: a worker that missed the Ctrl-C (another process
        # group, a blocked signal) would hold the job until its route ends.
        if self._pool is not None:
            for process in list(getattr(self._pool, "_processes", {}).values()):
                process.kill()
            self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool = None


class RayBackend:
    """Routes as Ray tasks (one CPU each) on a running cluster (`address`) or a local one that
    Ray starts. Every node needs priboot installed and the output directory at the same path
    (a shared file system): workers write shards there directly."""

    def __init__(self, job: JobSpec, out_dir: str, address: str | None) -> None:
        try:
            import ray
        except ImportError:
            raise PribootError("--backend ray needs Ray: pip install 'priboot[ray]'") from None
        self.ray, self.job, self.out_dir = ray, job, out_dir
        try:
            if not ray.is_initialized():
                ray.init(address=address, include_dashboard=False, log_to_driver=False,
                         configure_logging=False)  # fmt: skip
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise PribootError(f"cannot reach the Ray cluster at {address or 'a local one'}: {exc}") from None
        self.slots = job.workers
        self._remote = ray.remote(num_cpus=1, max_retries=0)(generate_route)
        self._running: dict[Any, tuple[RouteTask, int]] = {}

    def submit(self, task: RouteTask, attempt: int) -> None:
        ref = self._remote.remote(task, self.job, self.out_dir, attempt)
        self._running[ref] = (task, attempt)

    def finished(self) -> list[Finished]:
        ray = self.ray
        done, _ = ray.wait(list(self._running), num_returns=1)
        out: list[Finished] = []
        for ref in done:
            task, attempt = self._running.pop(ref)
            try:
                out.append((task, attempt, ray.get(ref), None))
            except ray.exceptions.RayTaskError as exc:
                cause = exc.cause if isinstance(exc.cause, Exception) else exc
                out.append((task, attempt, None, str(cause).strip().splitlines()[-1]))
            except ray.exceptions.RayError as exc:  # a worker or node died
                out.append((task, attempt, None, f"its Ray worker failed ({type(exc).__name__})"))
        return out

    def close(self) -> None:
        for ref in self._running:
            self.ray.cancel(ref, force=True)
        self._running.clear()
        self.ray.shutdown()

    abort = close


BACKENDS = ("local", "ray", "inline")


def make_backend(name: str, job: JobSpec, out_dir: str, address: str | None = None) -> Backend:
    if name != "ray" and address is not None:
        raise PribootError("--address is for --backend ray")
    if name == "local":
        return LocalBackend(job, out_dir)
    if name == "inline":
        return InlineBackend(job, out_dir)
    if name == "ray":
        return RayBackend(job, out_dir, address)
    raise PribootError(f"unknown backend {name!r}; known: {', '.join(BACKENDS)}")
