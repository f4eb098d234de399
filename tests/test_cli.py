import json
import subprocess
import sys

import cv2
import pytest

from priboot.cli import main


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "priboot", *args], capture_output=True, text=True)


def test_help_lists_every_command():
    """Every sub-command the parser knows is listed in `priboot --help` with its help line, and
    each one's own --help works."""
    import argparse
    import re

    from priboot.cli import build_parser

    (commands,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    result = run_cli("--help")
    assert result.returncode == 0
    listed = re.findall(r"^    ([\w-]+)(?:\s{2,}\S|\n\s{10,}\S)", result.stdout, flags=re.M)
    assert listed == list(commands.choices), listed
    assert len(listed) >= 12
    for name, sub in commands.choices.items():
        assert sub.format_help().startswith(f"usage: priboot {name}"), name


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["drive", "--town", "atlantis"], "unknown town 'atlantis'; known towns:"),
        (["drive", "--density", "rush"], "unknown density 'rush'"),
        (["drive", "--agent", "pilot"], "unknown agent 'pilot'"),
        (["drive", "--rules", "lb3"], "unknown rule set 'lb3'"),
        (["drive", "--lambda", "-1"], "--lambda must be >= 0"),
        (["score", "nowhere.mcap"], "log nowhere.mcap does not exist"),
        (["towns", "show", "/nonexistent/x.net.xml", "--out", "x.png"], "does not exist"),
        (["serve", "--port", "99999"], "--port must be within 0-65535 (0: any free port), got 99999"),
        (["serve", "--port", "-1"], "--port must be within 0-65535 (0: any free port), got -1"),
    ],
)
def test_bad_input_gets_one_line_and_a_non_zero_exit(capsys, args, message):
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err and "Traceback" not in err


def test_routes_sample_check_and_drive(tmp_path, capsys):
    routes = tmp_path / "routes.json"
    assert (
        main(
            [
                "routes",
                "sample",
                "--town",
                "grid",
                "--count",
                "2",
                "--min-length-m",
                "250",
                "--seed",
                "5",
                "--out",
                str(routes),
            ]
        )
        == 0
    )
    assert len(json.loads(routes.read_text())["routes"]) == 2
    assert main(["routes", "check", str(routes)]) == 0
    data = json.loads(routes.read_text())
    data["routes"][1]["edges"] = [data["routes"][1]["edges"][0], data["routes"][1]["edges"][-1]]
    broken = tmp_path / "broken.json"
    broken.write_text(json.dumps(data))
    capsys.readouterr()
    assert main(["routes", "check", str(broken)]) == 2
    assert "broken link" in capsys.readouterr().err
    results = tmp_path / "results.json"
    assert main(["drive", "--agent", "autopilot", "--routes", str(routes), "--out", str(results)]) == 0
    out = capsys.readouterr().out
    assert "grid-5-000" in out and "grid-5-001" in out and f"wrote {results}" in out
    records = json.loads(results.read_text())["_checkpoint"]["records"]
    assert [r["priboot_route_id"] for r in records] == ["grid-5-000", "grid-5-001"]
    assert all(r["status"] in ("Perfect", "Completed") for r in records)


def test_towns_show_draws_the_roads_junction_control_and_signals(tmp_path):
    import numpy as np

    from priboot.report.townmap import BACKGROUND, JUNCTION_COLOURS, ROAD, SIDEWALK, SIGNAL_LINE, STOP_LINE

    out = tmp_path / "town.png"
    assert main(["towns", "show", "grid", "--out", str(out)]) == 0
    image = cv2.imread(str(out))
    assert image is not None and min(image.shape[:2]) > 500

    def share(colour):
        return float(np.all(image == np.array(colour, np.uint8), axis=2).mean())

    assert 0.05 < share(ROAD) < 0.5 and share(SIDEWALK) > 0.01 and share(BACKGROUND) > 0.3  # a map, framed
    for colour in (JUNCTION_COLOURS["traffic_light"], JUNCTION_COLOURS["allway_stop"], SIGNAL_LINE, STOP_LINE):
        assert share(colour) > 1e-5, f"nothing drawn in {colour}"  # grid has lights and stop junctions


def test_towns_list_and_build(capsys):
    assert main(["towns", "build", "grid"]) == 0
    assert main(["towns", "list"]) == 0
    out = capsys.readouterr().out
    assert "grid" in out and "spider" in out and "arterial" in out and "random" in out
    assert main(["towns", "build"]) == 2


@pytest.mark.slow
def test_logs_record_in_two_workers_then_info_skips_a_bad_file(tmp_path, capsys):
    out = tmp_path / "logs"
    args = ["logs", "record", "--town", "grid", "--count", "2", "--min-length-m", "200", "--density", "empty"]
    assert main([*args, "--seed", "9", "--workers", "2", "--out", str(out)]) == 0
    logs = sorted(out.glob("*.mcap"))
    assert len(logs) == 2 and not list(out.glob(".*.part"))
    (out / "broken.mcap").write_bytes(logs[0].read_bytes()[:1000])
    capsys.readouterr()
    assert main(["logs", "info", str(out)]) == 0
    captured = capsys.readouterr()
    assert "broken.mcap" in captured.err and "skipped" in captured.err
    assert logs[0].name in captured.out and "2 logs" in captured.out
    # the scores written while recording are those of replaying the logs
    recorded = json.loads((out / "results.json").read_text())["_checkpoint"]["records"]
    assert main(["score", str(out), "--out", str(tmp_path / "rescored.json")]) == 0
    rescored = json.loads((tmp_path / "rescored.json").read_text())["_checkpoint"]["records"]
    assert [(r["save_name"], r["scores"], r["events"]) for r in recorded] == [
        (r["save_name"], r["scores"], r["events"]) for r in rescored
    ]
    # one worker writes the same logs as two
    again = tmp_path / "again"
    assert main([*args, "--seed", "9", "--workers", "1", "--out", str(again)]) == 0
    from logs.mcap_log import read_log

    for log in logs:
        assert read_log(log)[1] == read_log(again / log.name)[1]


def test_logs_commands_report_bad_input(tmp_path, capsys):
    assert main(["logs", "info", str(tmp_path / "nothing.mcap")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["logs", "info", str(tmp_path)]) == 2
    assert "holds no logs" in capsys.readouterr().err
    bad = tmp_path / "bad.xml"
    bad.write_text("<routes/>")
    assert main(["logs", "import-fcd", str(bad), "--net", "grid", "--ego", "x", "--out", str(tmp_path / "x.mcap")]) == 2
    assert "is not SUMO FCD output" in capsys.readouterr().err


@pytest.mark.slow  # in the full suite; the fast set stays under 3 min
def test_bev_render_show_and_presets(tmp_path, capsys):
    logs_dir = tmp_path / "logs"
    args = ["logs", "record", "--town", "grid", "--count", "1", "--min-length-m", "150", "--density", "regular"]
    assert main([*args, "--seed", "2", "--out", str(logs_dir)]) == 0
    log = next(logs_dir.glob("*.mcap"))
    video, pngs = tmp_path / "drive.mp4", tmp_path / "png"
    assert (
        main(["bev", "render", str(log), "--preset", "roach", "--out", str(video), "--png", str(pngs), "--every", "50"])
        == 0
    )
    cap = cv2.VideoCapture(str(video))
    ok, first = cap.read()
    frames = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    assert ok and first.shape[0] == 192 * 3 and frames > 50
    from logs.mcap_log import LogReader

    with LogReader(log) as reader:
        assert len(list(pngs.glob("*.png"))) == -(-reader.frame_count // 50)
    assert not list(tmp_path.glob(".*part*"))
    out = tmp_path / "view.png"
    assert main(["bev", "show", "--town", "grid", "--at", "300,245,0", "--preset", "default", "--out", str(out)]) == 0
    assert cv2.imread(str(out)) is not None
    capsys.readouterr()
    assert main(["bev", "presets"]) == 0
    assert "roach" in capsys.readouterr().out
    assert main(["bev", "show", "--at", "1,2", "--out", str(out)]) == 2
    assert "--at must be X,Y,YAW" in capsys.readouterr().err
    assert main(["bev", "render", str(log), "--preset", "carla", "--out", str(video)]) == 2
    assert "unknown BEV preset 'carla'" in capsys.readouterr().err


def test_drive_log_dir_writes_logs_that_score_as_driven(tmp_path, capsys):
    logs, results = tmp_path / "logs", tmp_path / "drive.json"
    args = ["drive", "--agent", "blind", "--count", "1", "--min-length-m", "250", "--seed", "4"]
    assert main([*args, "--log-dir", str(logs), "--out", str(results)]) == 0
    assert main(["score", str(logs), "--out", str(tmp_path / "score.json")]) == 0
    driven = json.loads(results.read_text())
    scored = json.loads((tmp_path / "score.json").read_text())["_checkpoint"]["records"]
    assert driven["priboot"]["agent"] == "blind" and driven["priboot"]["safety_overrides"] is False
    assert [r["scores"] for r in driven["_checkpoint"]["records"]] == [r["scores"] for r in scored]
    # the leaderboard's merge tools mark a results file without sensors invalid; save_name names the log
    (log,) = logs.iterdir()
    assert [r["save_name"] for r in driven["_checkpoint"]["records"]] == [log.name]
    rescored = json.loads((tmp_path / "score.json").read_text())
    assert driven["sensors"] == rescored["sensors"] == ["priboot.privileged.route", "priboot.speedometer"]
    capsys.readouterr()
    assert main(["drive", "--agent", "idle", "--checkpoint", "x.pt"]) == 2
    assert "--checkpoint is for the expert agent" in capsys.readouterr().err


def test_train_reports_bad_input(tmp_path, capsys):
    assert main(["train", "--logs", str(tmp_path), "--out", str(tmp_path / "x.pt")]) == 2
    assert "holds no logs" in capsys.readouterr().err
    assert main(["train", "--logs", str(tmp_path), "--out", str(tmp_path / "x.pt"), "--epochs", "0"]) == 2
    assert "epochs must be >= 1" in capsys.readouterr().err
    assert main(["drive", "--agent", "expert", "--checkpoint", str(tmp_path / "none.pt")]) == 2
    assert "none.pt does not exist" in capsys.readouterr().err


def test_train_options_are_train_args_fields_with_their_defaults():
    """One source for every default: `priboot train`'s options come from TrainArgs."""
    from dataclasses import fields

    from priboot.cli import build_parser
    from priboot.cli_options import field_values
    from priboot.expert.train_args import TrainArgs

    args = build_parser().parse_args(["train", "--logs", "L", "--out", "o.pt"])
    values = field_values(args, TrainArgs)
    offered = {f.name: f.default for f in fields(TrainArgs) if "help" in f.metadata}
    assert values == offered and {"epochs", "rounds", "seed", "lr", "preset", "threads"} <= set(values)
    args = build_parser().parse_args(["train", "--logs", "L", "--out", "o.pt", "--round-routes", "5", "--lr", "0.01"])
    assert field_values(args, TrainArgs)["round_routes"] == 5 and field_values(args, TrainArgs)["lr"] == 0.01
    assert values["speed_profile"] is False  # a switch: --speed-profile, and --no-speed-profile
    assert field_values(build_parser().parse_args(["train", "--logs", "L", "--out", "o.pt", "--speed-profile"]),
                        TrainArgs)["speed_profile"] is True  # fmt: skip
