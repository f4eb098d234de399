"""Import rules a user relies on: training from a dataset and serving the expert need no SUMO."""

import functools
import subprocess
import sys
from pathlib import Path

import pytest

FIXTURE_LOG = Path(__file__).parent / "fixtures" / "bev_drive.mcap"
BLOCK_LIBSUMO = "import sys; sys.modules['libsumo'] = None  # importing it now raises ImportError\n"


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", BLOCK_LIBSUMO + code], capture_output=True, text=True, timeout=120)


def test_libsumo_blocked_is_really_blocked():
    result = _run("import priboot.sim.world")
    assert result.returncode != 0 and "import of libsumo halted" in result.stderr


@pytest.mark.parametrize("module", ["datagen.dataset", "priboot.serve.server", "priboot.expert.policy", "priboot.cli"])
def test_reading_datasets_and_serving_import_no_libsumo(module):
    result = _run(f"import {module}")
    assert result.returncode == 0, result.stderr[-2000:]


def test_the_expert_server_starts_and_answers_without_libsumo():
    code = (
        "import numpy as np\n"
        "from priboot.expert.features import straight_road_measurement\n"
        "from priboot.serve.client import ExpertClient\n"
        "from priboot.serve.server import make_server\n"
        "import threading\n"
        "server = make_server(None, '127.0.0.1', 0, 32, 2.0, 1)\n"
        "threading.Thread(target=server.serve_forever, daemon=True).start()\n"
        "with ExpertClient(server.address, timeout_s=30) as client:\n"
        "    reply = client.act(np.zeros((16, 144, 144), np.uint8), straight_road_measurement(5.0))\n"
        "server.stop()\n"
        "print('steer', reply.steer, 'libsumo' in sys.modules and sys.modules['libsumo'] is not None)\n"
    )
    result = _run(code)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip().endswith("False")


# ---- the import graph ----------------------------------------------------------------------
ROOMS = ("logs", "metrics", "priboot", "datagen")


@functools.cache
def _module_graph():
    """(imports at module level, imports inside functions) between the project's modules, from
    their source. TYPE_CHECKING blocks are left out: they run only for type checkers."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    names = {}
    for room in ROOMS:
        for path in (root / room).rglob("*.py"):
            parts = path.relative_to(root).with_suffix("").parts
            names[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    top: dict[str, set[str]] = {m: set() for m in names}
    inner: dict[str, set[str]] = {m: set() for m in names}

    def targets(node) -> set[str]:
        found = set()
        for alias in node.names:
            full = alias.name if isinstance(node, ast.Import) else f"{node.module}.{alias.name}"
            for candidate in (full, node.module if isinstance(node, ast.ImportFrom) else None):
                while candidate:
                    if candidate in names:
                        found.add(candidate)
                        break
                    candidate = candidate.rpartition(".")[0]
        return found

    def walk(module: str, body, in_function: bool) -> None:
        for node in body:
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                walk(module, node.orelse, in_function)
                continue
            if isinstance(node, ast.Import | ast.ImportFrom) and (isinstance(node, ast.Import) or node.level == 0):
                (inner if in_function else top)[module].update(targets(node) - {module})
            inside = in_function or isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
            for child_body in ("body", "orelse", "finalbody", "handlers"):
                children = getattr(node, child_body, None)
                if isinstance(children, list):
                    walk(module, children, inside)

    for module, path in names.items():
        walk(module, ast.parse(path.read_text()).body, False)
    return top, inner


def _reachable(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for nxt in graph.get(todo.pop(), ()):
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return seen


def test_module_level_imports_have_no_cycle():
    top, _ = _module_graph()
    cycles = sorted(m for m in top if m in _reachable(top, m))
    # a package and its own submodules re-exporting each other is how packages work; anything else is a cycle
    real = [m for m in cycles if any(not (n.startswith(m + ".") or m.startswith(n + ".")) for n in _cycle_of(top, m))]
    assert not real, f"module-level import cycles through: {real}"


def _cycle_of(graph: dict[str, set[str]], module: str) -> set[str]:
    return {n for n in _reachable(graph, module) if module in _reachable(graph, n)}


def test_no_function_level_import_hides_a_cycle():
    """An import inside a function is fine for speed or an optional dependency; one whose target
    imports the importer back (at module level) hides a cycle between two modules."""
    top, inner = _module_graph()
    hidden = sorted(f"{m} -> {t}" for m, ts in inner.items() for t in ts if m in _reachable(top, t))
    assert not hidden, f"function-level imports that hide a cycle: {hidden}"


def test_metrics_imports_only_logs_and_the_map():
    """Scoring reads logs and the map: nothing of the simulator, the BEV, the expert or datasets."""
    top, inner = _module_graph()
    allowed = ("logs", "metrics", "priboot.map")
    reached = {t for m in top if m.startswith("metrics") for t in top[m] | inner[m]}
    outside = sorted(t for t in reached if t != "priboot" and not t.startswith(allowed))  # priboot: __version__
    assert not outside, f"metrics imports {outside}"


def test_scoring_a_log_needs_neither_the_simulator_nor_the_town_build_pipeline_nor_opencv(grid_town):
    """The map (Town, lanes, stop lines, route paths, drivable area) and the scorer run on logs
    and numpy alone: a drive recorded on the (built) grid town is scored, off-road checks included,
    with all three blocked."""
    code = (
        "import sys\n"
        "sys.modules['priboot.towns.build'] = None\n"
        "sys.modules['cv2'] = None\n"
        "from metrics.replay import score_log\n"
        "from metrics.rules import rule_set\n"
        f"scored = score_log({str(FIXTURE_LOG)!r}, rule_set('lb2'), 1.0)\n"
        "print(scored.score.driving_score, len(scored.outcome.events))\n"
    )
    result = _run(code)
    assert result.returncode == 0, result.stderr[-2000:]
    from metrics.replay import score_log
    from metrics.rules import rule_set

    scored = score_log(FIXTURE_LOG, rule_set("lb2"), 1.0)
    assert result.stdout.split() == [str(scored.score.driving_score), str(len(scored.outcome.events))]
