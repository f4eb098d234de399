"""`priboot report`: one self-contained HTML file for a dataset, a benchmark output or a results
file, checked as HTML here and, where Chromium is installed, in a real headless browser."""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from datagen.generate import run_job
from datagen.job import JobSpec, RouteSpec
from logs.mcap_log import LogReader
from priboot.benchmark.run import run_suite
from priboot.benchmark.suite import Condition, Suite
from priboot.bev.config import preset
from priboot.cli import main

ARTEFACTS = Path(os.environ.get("PRIBOOT_TEST_ARTEFACTS", Path(__file__).parent.parent / "build" / "test-artefacts"))
JOB = JobSpec()  # the default job of `priboot generate`: its report is the one a new user opens first


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, grid_town):
    out = tmp_path_factory.mktemp("report") / "data"
    report = run_job(replace(JOB, out=str(out)), progress=False)
    assert not report.failed
    return out


def _clip_frames(text: str) -> dict[str, list[str]]:
    return {m.group(1): json.loads(m.group(2)) for m in
            re.finditer(r'<script type="application/json" id="(clip-[\d-]+)-frames">(.*?)</script>', text)}  # fmt: skip


def _no_outside_resource(text: str) -> bool:
    return not re.search(r'(src|href)="(https?:)?//', text) and "<link" not in text and "@import" not in text


@pytest.mark.slow
def test_a_dataset_report_shows_tables_histograms_the_map_and_clips_of_the_worst_routes(dataset, capsys):
    assert main(["report", str(dataset)]) == 0
    out = dataset / "report.html"
    assert f"report: {out.resolve()}" in capsys.readouterr().out
    text = out.read_text()
    from datagen.manifest import read_manifest

    manifest = read_manifest(dataset)
    routes = manifest.routes
    assert _no_outside_resource(text)
    assert 'id="summary"' in text and 'id="hist-ds"' in text and 'id="hist-irs"' in text
    assert text.count('class="bar"') == 20  # ten bins each
    # the map: one mark per placed infraction, each a link to its row in the events tables
    placed = [(i, j) for i, r in enumerate(routes) for j, e in enumerate(r.score.events)
              if e["kind"] != "min_speed_infractions"]  # fmt: skip
    assert text.count('class="mark"') == len(placed) > 0
    worst = sorted(range(len(routes)), key=lambda i: (routes[i].score.ds, routes[i].id))
    shown = [int(m) for m in re.findall(r'<div class="route" id="route-(\d+)">', text)]
    assert shown == worst  # lowest DS first
    for i, j in placed:
        assert f'href="#ev-{i}-{j}"' in text and f'<tr id="ev-{i}-{j}">' in text
    # a clip per infraction worth one (up to 3 a route), frames from the stored BEV around its time
    clips = _clip_frames(text)
    assert clips and all(2 <= len(frames) <= 20 for frames in clips.values())
    first = clips[sorted(clips)[0]][0]
    picture = cv2.imdecode(np.frombuffer(base64.b64decode(first.split(",", 1)[1]), np.uint8), cv2.IMREAD_COLOR)
    h, w = preset("default").size_px
    assert picture.shape[:2] == (2 * h, 2 * w) and picture.std() > 10
    assert "[routes]" in text and "min_length_m = 400.0" in text  # the job that produced it


@pytest.mark.slow
@pytest.mark.slow  # a two-worker benchmark run
def test_a_benchmark_report_has_the_condition_table_and_clips_from_the_kept_logs(tmp_path, grid_routes, capsys):
    suite = Suite("tiny", 1, "two grid routes", (Condition("grid-regular", "the grid", tuple(grid_routes[:2])),))
    run_suite(suite, ("blind",), "", tmp_path, workers=2, fresh_autopilot=True, progress=False, keep_logs=True)
    assert len(list((tmp_path / "logs" / "grid-regular").glob("*.mcap"))) == 2
    assert main(["report", str(tmp_path), "--out", str(tmp_path / "r.html")]) == 0
    text = (tmp_path / "r.html").read_text()
    assert "DS, RC and IRS by condition" in text and "grid-regular / blind" in text and "autopilot" in text
    assert _clip_frames(text)  # the blind agent leaves its lane: clips from its logs
    assert "suite tiny v1" in text


@pytest.mark.slow
def test_a_results_file_report_finds_the_logs_it_names(tmp_path):
    assert main(["drive", "--agent", "blind", "--count", "1", "--min-length-m", "150",
                 "--log-dir", str(tmp_path / "logs"), "--out", str(tmp_path / "results.json")]) == 0  # fmt: skip
    assert main(["report", str(tmp_path / "results.json")]) == 0
    text = (tmp_path / "results.html").read_text()
    assert 'class="map"' in text and _clip_frames(text)


def test_bad_sources_get_one_line(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nothing")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["report", str(tmp_path)]) == 2
    assert "not a dataset directory" in capsys.readouterr().err
    (tmp_path / "manifest.json").write_text("{not json")
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "manifest.json: not valid JSON" in err and err.count("\n") == 1
    assert not (tmp_path / "report.html").exists()


# ---- a real browser ----------------------------------------------------------------------
def _browser() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


@pytest.mark.slow
def test_the_report_opens_offline_in_headless_chromium(dataset):
    browser = _browser()
    if browser is None:
        pytest.skip("no Chromium here (Debian: apt-get install chromium): the report is checked as HTML only")
    report = dataset / "report.html"
    if not report.exists():
        assert main(["report", str(dataset)]) == 0
    flags = [browser, "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
             "--no-first-run", "--window-size=1300,2600"]  # fmt: skip
    dom = subprocess.run([*flags, "--virtual-time-budget=2000", "--dump-dom", report.as_uri()], capture_output=True,
                         text=True, timeout=120).stdout  # fmt: skip
    clips = len(_clip_frames(report.read_text()))
    assert 'data-ready="1"' in dom and f'data-clips="{clips}"' in dom  # its script ran: every clip plays
    assert dom.count("data-frame-count=") == clips
    ARTEFACTS.mkdir(parents=True, exist_ok=True)
    shot = ARTEFACTS / "report.png"
    shot.unlink(missing_ok=True)
    subprocess.run([*flags, f"--screenshot={shot}", report.as_uri()], capture_output=True, timeout=120)
    picture = cv2.imread(str(shot))
    assert picture is not None and picture.shape[:2] == (2600, 1300)
    # the page drew its tables, bars and map: the histogram's blue, the map's dark background
    blue = np.all(np.abs(picture.astype(int) - (216, 125, 59)) <= 8, axis=2).sum()
    dark = np.all(picture <= 40, axis=2).sum()
    assert blue > 2000 and dark > 100_000, (blue, dark)


@pytest.mark.slow
def test_generate_and_benchmark_write_the_report_when_asked(tmp_path, grid_routes, capsys):
    from datagen.job import job_toml
    from priboot.benchmark.suite import save_suite

    job = replace(JOB, out=str(tmp_path / "data"), routes=RouteSpec(count=1, min_length_m=150.0))
    (tmp_path / "job.toml").write_text(job_toml(job))
    assert main(["generate", str(tmp_path / "job.toml"), "--report", "--no-progress"]) == 0
    assert f"report: {(tmp_path / 'data' / 'report.html').resolve()}" in capsys.readouterr().out
    assert 'id="hist-ds"' in (tmp_path / "data" / "report.html").read_text()
    route = grid_routes[0]
    suite = Suite("tiny", 1, "one grid route at two densities", (
        Condition("grid-regular", "the grid", (route,)),
        Condition("grid-dense", "the same route at dense", (replace(route, density="dense"),)),
    ))  # fmt: skip
    save_suite(suite, tmp_path / "tiny.json")
    assert main(["benchmark", "--suite", str(tmp_path / "tiny.json"), "--agent", "blind", "--fresh-autopilot",
                 "--out", str(tmp_path / "bench"), "--report", "--no-progress"]) == 0  # fmt: skip
    assert f"report: {(tmp_path / 'bench' / 'report.html').resolve()}" in capsys.readouterr().out
    # one log per condition although they share the route's id: the dense drive does not replace the regular one
    logs = {c: list((tmp_path / "bench" / "logs" / c).glob("*.mcap")) for c in ("grid-regular", "grid-dense")}
    assert all(len(found) == 1 for found in logs.values()), logs
    with LogReader(logs["grid-dense"][0]) as reader:
        assert reader.metadata.route["density"] == "dense"
    assert "DS, RC and IRS by condition" in (tmp_path / "bench" / "report.html").read_text()
