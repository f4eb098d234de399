"""The expert's uncertainty: spread heads on its features, through every runtime and the policy,
without changing what drives."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from logs.errors import PribootError
from priboot.bev.config import preset
from priboot.expert.features import MEASUREMENT_SIZE, straight_road_measurement
from priboot.expert.model import ExpertNet, ModelConfig
from priboot.expert.path import PATH_POINTS
from priboot.expert.policy import ExpertPolicy

BEV = preset("default")


def _config(**kw) -> ModelConfig:
    c, h, w = len(BEV.channels), *BEV.size_px
    return ModelConfig(c, h, w, MEASUREMENT_SIZE, PATH_POINTS, **kw)


def _inputs(n: int = 3) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    bev = ((rng.random((n, len(BEV.channels), *BEV.size_px)) > 0.9) * 255).astype(np.uint8)
    meas = np.stack([straight_road_measurement(speed_mps=3.0 * i) for i in range(n)]).astype(np.float32)
    return bev, meas


def _with_spread(heads: int = 4, **spread_kw) -> tuple[ExpertNet, ExpertNet]:
    torch.manual_seed(0)
    plain = ExpertNet(_config()).eval()
    spread = ExpertNet(_config(spread_heads=heads, **spread_kw)).eval()
    missing = spread.load_state_dict(plain.state_dict(), strict=False).missing_keys
    bank = {f"spread_bank.{p}" for p in ("w1", "b1", "w2", "b2")}
    assert set(missing) == (bank if spread_kw.get("spread_hidden") else {"spread_head.weight", "spread_head.bias"})
    return plain, spread


# linear heads on the fused features (the first kind), and heads with a hidden layer on the trunk's map
@pytest.mark.parametrize("spread_kw", [{}, {"spread_input": "trunk", "spread_hidden": 16}])
def test_spread_heads_report_a_spread_in_every_runtime_and_leave_what_drives_as_it_was(spread_kw):
    plain, spread = _with_spread(**spread_kw)
    bev, meas = _inputs()
    before = ExpertPolicy(plain, BEV, runtime="torch").act(bev, meas)
    for runtime in ("torch", "onnxruntime"):
        actions = ExpertPolicy(spread, BEV, runtime=runtime).act(bev, meas)
        for a, b in zip(actions, before, strict=True):
            assert a.command.target_speed_mps == pytest.approx(b.command.target_speed_mps, abs=1e-3)
            np.testing.assert_allclose(a.waypoints_m, b.waypoints_m, atol=1e-3)
            assert b.spread is None and a.spread.shape == (2,) and np.all(a.spread > 0)
    read = spread.spread_features(torch.from_numpy(bev), torch.from_numpy(meas))
    heads_offsets, heads_speed = spread.spread_outputs(read)
    _, _, reported = spread(torch.from_numpy(bev), torch.from_numpy(meas))
    np.testing.assert_allclose(reported[:, 0].detach(), heads_speed.std(dim=1).detach(), rtol=1e-5)
    np.testing.assert_allclose(reported[:, 1].detach(), heads_offsets.std(dim=1).mean(dim=1).detach(), rtol=1e-5)


def test_a_model_config_without_spread_heads_reads_as_before_and_a_bad_count_is_refused():
    old = {k: v for k, v in _config().to_dict().items() if k != "spread_heads"}  # a checkpoint from before
    assert ModelConfig.from_dict(old).spread_heads == 0
    with pytest.raises(PribootError, match="spread_heads must be 0..16"):
        _config(spread_heads=17)
    with pytest.raises(PribootError, match="spread_heads must be 0..16"):
        _config(spread_heads=-1)


@pytest.fixture(scope="module")
def two_logs(tmp_path_factory, grid_town, grid_routes):
    from priboot.sim.recorder import profile_for, record_route

    directory = tmp_path_factory.mktemp("spread-logs")
    for i, route in enumerate(grid_routes[:2]):
        record_route(grid_town, route, profile_for(5, i), directory / f"{route.id}.mcap")
    return directory


@pytest.mark.slow  # two logs recorded and rendered, heads fitted: ~30 s each
@pytest.mark.parametrize("kind", [["--input", "fused", "--hidden", "0", "--lr", "3e-3"], []],
                         ids=["linear", "trunk"])  # fmt: skip
def test_spread_heads_fitted_onto_the_shipped_expert_learn_its_labels_and_drive_as_it_does(tmp_path, two_logs, kind):
    from priboot.cli import main
    from priboot.expert.checkpoint import load_checkpoint
    from priboot.expert.spread import sample_features
    from priboot.expert.train import build_samples
    from priboot.expert.train_args import SampleConfig

    out = tmp_path / "spread.pt"
    argv = ["spread-heads", "priboot/expert/default.pt", "--logs", str(two_logs), "--out", str(out), "--heads", "4",
            "--epochs", "15", "--workers", "1", *kind]  # fmt: skip
    assert main(argv) == 0
    assert main(argv) == 2  # an existing output needs --overwrite
    fitted, bev, record = load_checkpoint(out)
    shipped, _, _ = load_checkpoint(None)
    assert fitted.config.spread_heads == 4 and record["spread_fit"]["heads"] == 4
    assert (tmp_path / "spread.calibration.npz").is_file()
    inputs = np.load("tests/fixtures/expert_inputs.npz")
    bev_u8, meas = inputs["bev_u8"], inputs["measurements"]
    ours = ExpertPolicy(fitted, bev, runtime="onnxruntime").act(bev_u8, meas)
    theirs = ExpertPolicy(shipped, bev, runtime="onnxruntime").act(bev_u8, meas)
    for a, b in zip(ours, theirs, strict=True):
        assert a.command == b.command and np.all(np.isfinite(a.spread)) and np.all(a.spread > 0)
    samples = build_samples(sorted(two_logs.glob("*.mcap")), bev, SampleConfig(), 1, "samples")
    with torch.inference_mode():
        _, speed_k = fitted.spread_outputs(sample_features(fitted, samples, bev))
    target = torch.from_numpy(samples.target_speed)
    heads_l1 = (speed_k - target[:, None]).abs().mean()
    constant_l1 = (target - target.mean()).abs().mean()
    assert heads_l1 < 0.5 * constant_l1  # the heads learnt the speed, each on its own bootstrap


def test_bad_spread_head_requests_get_one_line(tmp_path, capsys):
    from priboot.cli import main

    (tmp_path / "logs").mkdir()
    assert main(["spread-heads", "priboot/expert/default.pt", "--logs", str(tmp_path / "logs"), "--out",
                 str(tmp_path / "x.pt"), "--heads", "1"]) == 2  # fmt: skip
    assert "--heads must be 2..16" in capsys.readouterr().err
    assert main(["spread-heads", "priboot/expert/default.pt", "--logs", str(tmp_path / "logs"), "--out",
                 str(tmp_path / "x.pt")]) == 2  # fmt: skip
    assert "no logs (.mcap) to fit spread heads on" in capsys.readouterr().err
    (tmp_path / "junk.pt").write_bytes(b"junk")
    assert main(["spread-heads", str(tmp_path / "junk.pt"), "--logs", str(tmp_path / "logs"), "--out",
                 str(tmp_path / "x.pt")]) == 2  # fmt: skip
    assert "junk.pt" in capsys.readouterr().err and not (tmp_path / "x.pt").exists()


@pytest.fixture(scope="module")
def plain_checkpoint(tmp_path_factory):
    """The shipped expert without its spread heads (a checkpoint from before them)."""
    from priboot.expert.checkpoint import load_checkpoint, record_extra, save_checkpoint

    shipped, bev, record = load_checkpoint(None)
    model = ExpertNet(ModelConfig.from_dict({**shipped.config.to_dict(), "spread_heads": 0})).eval()
    model.load_state_dict({k: v for k, v in shipped.state_dict().items() if not k.startswith("spread_")})
    path = tmp_path_factory.mktemp("plain") / "plain.pt"
    save_checkpoint(path, model, bev, record_extra(record))
    return path


@pytest.fixture(scope="module")
def spread_checkpoint(tmp_path_factory):
    """The shipped expert with 4 spread heads (untrained: their spread is what it is)."""
    from priboot.expert.checkpoint import load_checkpoint, record_extra, save_checkpoint

    shipped, bev, record = load_checkpoint(None)
    torch.manual_seed(1)
    model = ExpertNet(ModelConfig.from_dict({**shipped.config.to_dict(), "spread_heads": 4}))
    model.load_state_dict({k: v for k, v in shipped.state_dict().items() if not k.startswith("spread_")}, strict=False)
    path = tmp_path_factory.mktemp("spread") / "spread.pt"
    save_checkpoint(path, model, bev, record_extra(record))
    return path


def test_the_server_sends_the_spread_from_protocol_version_3_and_older_requests_get_the_replies_they_had(
    spread_checkpoint, plain_checkpoint
):
    import threading

    from priboot.serve.client import ExpertClient
    from priboot.serve.protocol import pack
    from priboot.serve.server import make_server

    bev, meas = _inputs(1)
    local = ExpertPolicy.load(spread_checkpoint).act(bev, meas)[0]
    for checkpoint, spread in ((spread_checkpoint, True), (plain_checkpoint, False)):
        server = make_server(checkpoint, "127.0.0.1", 0, max_batch=8, max_wait_ms=1.0, threads=1)
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        try:
            with ExpertClient(server.address) as client:
                assert client.info()["spread"] is spread and client.version == 3
                reply = client.act(bev[0], meas[0])
                if spread:
                    np.testing.assert_allclose(reply.spread, local.spread, rtol=1e-5)
                else:
                    assert reply.spread is None
                for version in (1, 2):  # an older client's reply is the one it had: no spread in it
                    old = client.request(pack({"v": version, "id": 99 + version, "op": "act", "bev": bev[0].tobytes(),
                                               "bev_shape": list(bev[0].shape), "measurements": meas[0].tobytes()}))
                    assert old["ok"] and "spread" not in old
        finally:
            server.stop()
            thread.join(10)


def test_the_env_puts_the_experts_spread_in_info_where_its_checkpoint_has_one(spread_checkpoint, plain_checkpoint):
    from priboot.env import UrbanDriveEnv

    env = UrbanDriveEnv(town="grid", expert=str(spread_checkpoint), route_length_m=150)
    plain = UrbanDriveEnv(town="grid", expert=str(plain_checkpoint), route_length_m=150)
    try:
        _, info = env.reset(seed=2)
        _, info_plain = plain.reset(seed=2)
        assert info["expert"]["spread"].shape == (2,) and np.all(info["expert"]["spread"] > 0)
        assert "spread" not in info_plain["expert"]
        np.testing.assert_array_equal(info["expert"]["command"], info_plain["expert"]["command"])
    finally:
        env.close()
        plain.close()
