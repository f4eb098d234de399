"""The expert's runtimes compute the same function: ONNX Runtime (the default) against eager
torch on recorded inputs.

`fixtures/expert_inputs.npz` holds 32 observations (BEV `default` and measurements) spread over
the default job's routes (`priboot generate`, grid, regular, the shipped expert driving).
"""

from pathlib import Path

import numpy as np
import pytest

from logs.errors import PribootError
from priboot.expert.policy import ExpertPolicy
from priboot.expert.runtime import RUNTIME_ENV, default_runtime_name

FIXTURE = Path(__file__).parent / "fixtures" / "expert_inputs.npz"
WAYPOINT_TOLERANCE_M = 1e-3  # float rounding is ~1e-5 m; a layout or operator mistake is metres
SPEED_TOLERANCE_MPS = 1e-3


@pytest.fixture(scope="module")
def recorded():
    data = np.load(FIXTURE)
    return data["bev_u8"], data["measurements"]


@pytest.fixture(scope="module")
def policies():
    return {name: ExpertPolicy.load(runtime=name) for name in ("torch", "onnxruntime")}


def test_onnxruntime_agrees_with_torch_on_recorded_inputs(recorded, policies):
    bev, meas = recorded
    ref_wp, ref_speed = policies["torch"].predict(bev, meas)
    assert np.ptp(ref_wp[:, -1, 1]) > 2.0, "the recorded inputs should include turns"
    for batch in (1, 7, 32):  # batch 1 and odd sizes take other kernels
        wp = np.concatenate([policies["onnxruntime"].predict(bev[i : i + batch], meas[i : i + batch])[0]
                             for i in range(0, len(bev), batch)])  # fmt: skip
        np.testing.assert_allclose(wp, ref_wp, atol=WAYPOINT_TOLERANCE_M)
    _, speed = policies["onnxruntime"].predict(bev, meas)
    np.testing.assert_allclose(speed, ref_speed, atol=SPEED_TOLERANCE_MPS)


def test_both_runtimes_give_the_same_commands(recorded, policies):
    bev, meas = recorded
    torch_cmds = [a.command for a in policies["torch"].act(bev, meas)]
    ort_cmds = [a.command for a in policies["onnxruntime"].act(bev, meas)]
    for a, b in zip(torch_cmds, ort_cmds, strict=True):
        assert a.target_speed_mps == pytest.approx(b.target_speed_mps, abs=1e-3)
        assert a.steer == pytest.approx(b.steer, abs=1e-3)


# int8 is for serving the expert's commands fast; what it must keep is the driving: on the
# standard suite it agreed with float within 1.8 DS (an Intel AMX machine, BENCHMARKS.md). How far
# its outputs stray depends on the CPU's int8 kernels. Measured worst cases on these 32 inputs
# (waypoints at most ~10 m ahead): Intel with AMX/VNNI 0.23 m; AMD EPYC with AVX2 only 0.85 m,
# the same with oneDNN held to SSE4.1 (ONEDNN_MAX_CPU_ISA): never more than 6 % of the distance
# ahead; steering 0.012 rad, target speed 0.49 m/s. The bounds leave room above the worst.
INT8_WAYPOINT_RELATIVE = 0.10  # of the waypoint's distance ahead
INT8_WAYPOINT_FLOOR_M = 0.15
INT8_STEER_TOLERANCE_RAD = 0.05
INT8_SPEED_TOLERANCE_MPS = 0.75

_INT8_AGREEMENT = """
import json, sys
import numpy as np
from priboot.expert.policy import ExpertPolicy
data = np.load(sys.argv[1])
bev, meas = data["bev_u8"], data["measurements"]
ref, int8 = ExpertPolicy.load(runtime="onnxruntime"), ExpertPolicy.load(runtime="openvino-int8")
# pure pursuit, continuous in the path: the rollout picks among discrete plans, so a path 3 cm
# off can move its command by a grid step; the path's own bound is checked above
ref.steering = int8.steering = "pursuit"
ref_wp, ref_speed = ref.predict(bev, meas)
wp, speed = int8.predict(bev, meas)
ahead = np.linalg.norm(ref_wp, axis=-1)
error = np.linalg.norm(wp - ref_wp, axis=-1)
steer = max(abs(a.command.steer - b.command.steer) for a, b in zip(ref.act(bev, meas), int8.act(bev, meas)))
print(json.dumps({"max_error_m": float(error.max()), "worst_excess": float((error - ahead * RELATIVE).max()),
                  "steer": float(steer), "speed": float(np.abs(speed - ref_speed).max())}))
""".replace("RELATIVE", repr(INT8_WAYPOINT_RELATIVE))


@pytest.mark.slow  # int8 calibration and two runtimes over recorded inputs
@pytest.mark.parametrize("isa", [None, "SSE41"])
def test_int8_stays_near_float_on_recorded_inputs_on_any_instruction_set(isa):
    """`isa`: oneDNN's kernels held to an older instruction set (ONEDNN_MAX_CPU_ISA), standing in
    for a CPU without this one's int8 instructions."""
    import json
    import os
    import subprocess
    import sys

    pytest.importorskip("openvino", reason="the openvino-int8 runtime is an extra: pip install 'priboot[openvino]'")
    env = dict(os.environ)
    if isa is not None:
        env["ONEDNN_MAX_CPU_ISA"] = isa
    done = subprocess.run([sys.executable, "-c", _INT8_AGREEMENT, str(FIXTURE)], env=env, capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    got = json.loads(done.stdout.strip().splitlines()[-1])
    assert got["max_error_m"] > 0  # quantized: not the float graph
    assert got["worst_excess"] < INT8_WAYPOINT_FLOOR_M, got
    assert got["steer"] < INT8_STEER_TOLERANCE_RAD and got["speed"] < INT8_SPEED_TOLERANCE_MPS, got


def test_int8_of_another_checkpoint_needs_its_own_calibration(tmp_path):
    from priboot.expert.checkpoint import DEFAULT_CHECKPOINT

    other = tmp_path / "mine.pt"
    other.write_bytes(DEFAULT_CHECKPOINT.read_bytes())
    with pytest.raises(PribootError, match="needs calibration observations for this checkpoint"):
        ExpertPolicy.load(other, runtime="openvino-int8")
    bad = tmp_path / "calibration.npz"
    np.savez(bad, bev_u8=np.zeros((4, 3, 144, 144), np.uint8), measurements=np.zeros((4, 11), np.float32))
    with pytest.raises(PribootError, match=rf"calibration {bad}: BEV batch must be"):
        ExpertPolicy.load(other, runtime="openvino-int8", calibration=bad)
    with pytest.raises(PribootError, match="not an .npz of bev_u8 and measurements"):
        ExpertPolicy.load(other, runtime="openvino-int8", calibration=tmp_path / "missing.npz")


@pytest.mark.parametrize("name", ["torch", "onnxruntime"])
def test_a_wrong_shape_is_refused_by_name(recorded, policies, name):
    bev, meas = recorded
    with pytest.raises(PribootError, match=r"BEV batch must be \(B, 16, 144, 144\)"):
        policies[name].predict(bev[:, :3], meas)
    with pytest.raises(PribootError, match="measurements must be"):
        policies[name].predict(bev, meas[:, :5])
    with pytest.raises(PribootError, match="BEV batch of 32 but 2 measurement rows"):
        policies[name].predict(bev, meas[:2])


def test_the_runtime_override_is_validated(monkeypatch):
    monkeypatch.setenv(RUNTIME_ENV, "tensorrt")
    with pytest.raises(PribootError, match=f"{RUNTIME_ENV}='tensorrt'"):
        default_runtime_name()
    monkeypatch.setenv(RUNTIME_ENV, "torch")
    assert default_runtime_name() == "torch"


def test_the_exported_graph_is_cached_and_a_damaged_cache_is_rebuilt(recorded, policies, tmp_path, monkeypatch):
    from priboot.paths import CACHE_ENV

    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    bev, meas = recorded
    ref = policies["onnxruntime"].predict(bev, meas)[0]
    ExpertPolicy.load(runtime="onnxruntime")
    (graph,) = (tmp_path / "onnx").glob("expert-*.onnx")
    graph.write_bytes(b"not an onnx graph")
    again = ExpertPolicy.load(runtime="onnxruntime")
    np.testing.assert_array_equal(again.predict(bev, meas)[0], ref)
    assert graph.read_bytes().startswith(b"\x08")  # a protobuf ModelProto again


def test_a_cached_graph_is_not_used_once_the_networks_code_changes(recorded, tmp_path, monkeypatch):
    from priboot.expert import runtime
    from priboot.paths import CACHE_ENV

    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    ExpertPolicy.load(runtime="onnxruntime")
    assert len(list((tmp_path / "onnx").glob("expert-*.onnx"))) == 1
    source = runtime._network_source
    monkeypatch.setattr(runtime, "_network_source", lambda model: source(model) + b"# an edited forward pass")
    ExpertPolicy.load(runtime="onnxruntime")
    assert len(list((tmp_path / "onnx").glob("expert-*.onnx"))) == 2  # exported again, not taken from the cache


def test_the_int8_graph_is_cached_and_a_damaged_one_is_quantized_again(recorded, tmp_path, monkeypatch):
    pytest.importorskip("openvino", reason="the openvino-int8 runtime is an extra: pip install 'priboot[openvino]'")
    from priboot.paths import CACHE_ENV

    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    bev, meas = recorded
    ref = ExpertPolicy.load(runtime="openvino-int8").predict(bev, meas)[0]
    (graph,) = (tmp_path / "onnx").glob("expert-int8-*.onnx")
    graph.write_bytes(b"not an onnx graph")
    np.testing.assert_array_equal(ExpertPolicy.load(runtime="openvino-int8").predict(bev, meas)[0], ref)
    assert graph.read_bytes().startswith(b"\x08")
