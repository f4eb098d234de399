"""Import rules a user relies on: training from a dataset and serving the expert need no SUMO."""

import subprocess
import sys

import pytest

BLOCK_LIBSUMO = "import sys; sys.modules['libsumo'] = None  # importing it now raises ImportError\n"


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", BLOCK_LIBSUMO + code], capture_output=True, text=True, timeout=120)


def test_libsumo_blocked_is_really_blocked():
    result = _run("import priboot.world")
    assert result.returncode != 0 and "import of libsumo halted" in result.stderr


@pytest.mark.parametrize("module", ["datagen.dataset", "priboot.serve.server", "priboot.expert.policy", "priboot.cli"])
def test_reading_datasets_and_serving_import_no_libsumo(module):
    result = _run(f"import {module}")
    assert result.returncode == 0, result.stderr[-2000:]


def test_the_expert_server_starts_and_answers_without_libsumo():
    code = (
        "import numpy as np\n"
        "from priboot.serve.client import ExpertClient\n"
        "from priboot.serve.server import make_server\n"
        "import threading\n"
        "server = make_server(None, '127.0.0.1', 0, 32, 2.0, 1)\n"
        "threading.Thread(target=server.serve_forever, daemon=True).start()\n"
        "with ExpertClient(server.address, timeout_s=30) as client:\n"
        "    reply = client.act(np.zeros((16, 144, 144), np.uint8), np.zeros(11, np.float32))\n"
        "server.stop()\n"
        "print('steer', reply.steer, 'libsumo' in sys.modules and sys.modules['libsumo'] is not None)\n"
    )
    result = _run(code)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip().endswith("False")
