"""A throwaway Ray cluster on loopback, for tests and benchmarks: a head and more nodes (each its
own raylet) on this machine, stopped by its own handle, its temp dir. `ray stop` would stop
every Ray process on the machine, not only this cluster's.

Ray >= 2.61 turns token authentication on by default and reads RAY_AUTH_MODE once, so it is
set here, before `import ray` in this process and in the cluster's processes: a throwaway
cluster needs no token.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _processes_of(marker: str) -> set[int]:
    """Pids whose command line names `marker` (every process `ray start` spawns names its temp
    dir), and their descendants (Ray's agents and workers rename themselves)."""
    parents: dict[int, int] = {}
    marked: set[int] = set()
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        with contextlib.suppress(OSError):
            parents[int(proc.name)] = int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1])
            if marker.encode() in (proc / "cmdline").read_bytes():
                marked.add(int(proc.name))
    grown = True
    while grown:
        children = {pid for pid, parent in parents.items() if parent in marked} - marked
        marked |= children
        grown = bool(children)
    return marked


@contextlib.contextmanager
def local_cluster(nodes: int = 1, cpus_per_node: int = 2) -> Iterator[str]:
    """Yields the address (host:port) of a cluster of `nodes` raylets with `cpus_per_node` CPUs
    each; everything it started is killed on exit."""
    os.environ["RAY_AUTH_MODE"] = "disabled"
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    ray_bin = Path(sys.executable).with_name("ray")
    port = _free_port()
    temp = tempfile.mkdtemp(prefix="priboot-ray-", dir="/tmp")  # short: Ray's socket paths must fit 107 bytes
    common = ["--node-ip-address=127.0.0.1", f"--num-cpus={cpus_per_node}", f"--temp-dir={temp}"]
    try:
        subprocess.run([str(ray_bin), "start", "--head", f"--port={port}", "--include-dashboard=false",
                        "--disable-usage-stats", *common], check=True, capture_output=True)  # fmt: skip
        for _ in range(nodes - 1):
            subprocess.run([str(ray_bin), "start", f"--address=127.0.0.1:{port}", *common],
                           check=True, capture_output=True)  # fmt: skip
        yield f"127.0.0.1:{port}"
    finally:
        for pid in _processes_of(temp):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        shutil.rmtree(temp, ignore_errors=True)
