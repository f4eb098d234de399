"""Split drivers: one agent's target speed, another's steering, for telling which half loses points."""

from __future__ import annotations

import json

import pytest

from logs.errors import PribootError
from priboot.cli import main
from priboot.sim.split_agent import SplitAgent, split_halves
from priboot.sim.vehicle import EgoDriver, SpeedSteer


class _Stub:
    driver = EgoDriver.EXTERNAL

    def __init__(self, name: str, command: SpeedSteer) -> None:
        self.name, self.command, self.sensors = name, command, (f"sensor.{name}",)
        self.calls: list[str] = []

    def reset(self, town, path) -> None:
        self.calls.append("reset")

    def attach_world(self, world) -> None:
        self.calls.append("attach")

    def act(self, frame) -> SpeedSteer:
        self.calls.append("act")
        return self.command


def test_a_split_driver_takes_one_agents_speed_and_the_others_steer():
    speed, path = _Stub("fast", SpeedSteer(9.0, 0.5)), _Stub("steady", SpeedSteer(1.0, -0.25))
    agent = SplitAgent(speed, path)
    agent.reset(None, None)
    agent.attach_world(None)
    assert agent.act(None) == SpeedSteer(9.0, -0.25)
    assert speed.calls == path.calls == ["reset", "attach", "act"]  # both halves see every frame
    assert agent.name == "speed=fast+path=steady" and agent.sensors == ("sensor.fast", "sensor.steady")


@pytest.mark.parametrize("name, message", [
    ("speed=expert+path=expert", "takes both halves from one agent"),
    ("speed=autopilot+path=labeller", "'autopilot' cannot give a half"),
    ("speed=expert,path=labeller", r"is written speed=A\+path=B"),
])  # fmt: skip
def test_a_split_driver_that_cannot_be_built_is_one_line(name, message):
    with pytest.raises(PribootError, match=message):
        split_halves(name)
    assert split_halves("expert") is None


def test_a_split_driver_drives_a_route_and_is_named_in_its_results(tmp_path, capsys):
    out = tmp_path / "split.json"
    assert main(["drive", "--agent", "speed=blind+path=labeller", "--count", "1", "--min-length-m", "150",
                 "--seed", "4", "--out", str(out)]) == 0  # fmt: skip
    document = json.loads(out.read_text())
    assert document["priboot"]["agent"] == "speed=blind+path=labeller"
    assert document["_checkpoint"]["records"][0]["scores"]["score_route"] > 50
    assert main(["drive", "--agent", "speed=blind+path=idle", "--count", "1", "--out", str(tmp_path / "x.json")]) == 2
    assert "'idle' cannot give a half" in capsys.readouterr().err
