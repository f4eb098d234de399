"""`priboot report`: one self-contained HTML file for a dataset, a benchmark output or a results
file. Pictures are inline (PNG data URIs, SVG), the clips are PNG frames a few lines of script
cycle through: it opens from disk, offline, with no server."""

from __future__ import annotations

import base64
import datetime as dt
import html
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import orjson
from tqdm import tqdm

from logs.atomic import write_atomically
from logs.errors import PribootError
from logs.outputs import OutputKind, claim_output, head_text
from metrics.events import InfractionKind as K
from priboot import __version__
from priboot.bev.config import BevConfig
from priboot.bev.visual import composite
from priboot.map.route_path import build_route_path
from priboot.map.town import Town, cached_town
from priboot.report.report_data import Clip, ReportData, ReportRoute, load_report_data
from priboot.report.report_options import ReportOptions
from priboot.report.score_report import KIND_COLOURS, ROUTE_COLOURS
from priboot.report.townmap import MapCanvas, draw_town

CLIP_BEFORE_S = 3.0
CLIP_AFTER_S = 1.0
CLIP_FRAMES = 20  # at most, evenly spread over the window
CLIP_SCALE = 2
MAP_SIDE_PX = 900
# Events worth a clip, first the ones that end or cost most (a minimum-speed judgement has no moment)
CLIP_KINDS = (K.COLLISION_PEDESTRIAN, K.COLLISION_VEHICLE, K.COLLISION_LAYOUT, K.RED_LIGHT, K.STOP_SIGN,
              K.YIELD_EMERGENCY_VEHICLE, K.ROUTE_DEVIATION, K.VEHICLE_BLOCKED, K.OUTSIDE_ROUTE_LANES,
              K.SCENARIO_TIMEOUT, K.ROUTE_TIMEOUT)  # fmt: skip


_REPORT_HEAD = "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>priboot report: "
REPORT = OutputKind("a priboot HTML report", lambda p: p.is_file() and head_text(p, 512).startswith(_REPORT_HEAD))


def _esc(value: object) -> str:
    return html.escape(str(value))


def _cell(value: object) -> str:
    if value is None:
        return "-"
    return f"{value:.1f}" if isinstance(value, float) else str(value)


def _table(headers: Sequence[str], rows: Sequence[Sequence[object]], table_id: str = "",
           row_ids: Sequence[str] | None = None) -> str:  # fmt: skip
    head = "".join(f"<th>{_esc(h)}</th>" for h in headers)
    ids = [f' id="{r}"' for r in row_ids] if row_ids is not None else [""] * len(rows)
    body = "".join(f"<tr{ident}>" + "".join(f"<td>{_esc(_cell(v))}</td>" for v in row) + "</tr>"
                   for ident, row in zip(ids, rows, strict=True))  # fmt: skip
    ident = f' id="{table_id}"' if table_id else ""
    return f"<table{ident}><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _png_uri(image_bgr: np.ndarray) -> str:
    ok, png = cv2.imencode(".png", image_bgr)
    if not ok:
        raise PribootError("a picture of the report could not be encoded")
    return "data:image/png;base64," + base64.b64encode(png.tobytes()).decode()


def _histogram_svg(values: Sequence[float], title: str, colour: str, svg_id: str) -> str:
    """Ten 10-point bins over 0-100, counts on the bars."""
    counts = np.histogram(np.asarray(values, float), bins=10, range=(0.0, 100.0))[0] if values else np.zeros(10, int)
    width, height, left, bottom = 420, 220, 30, 30
    top = max(1, int(counts.max()))
    bars = []
    for b, c in enumerate(counts.tolist()):
        bar_h = (height - bottom - 30) * c / top
        x = left + b * (width - left - 10) / 10
        y = height - bottom - bar_h
        w = (width - left - 10) / 10 - 4
        bars.append(f'<rect class="bar" x="{x:.1f}" y="{y:.1f}" width="{w:.1f}" height="{bar_h:.1f}" fill="{colour}">'
                    f"<title>{b * 10}-{b * 10 + 10}: {c} routes</title></rect>")  # fmt: skip
        if c:
            bars.append(f'<text x="{x + w / 2:.1f}" y="{y - 3:.1f}" text-anchor="middle">{c}</text>')
        bars.append(f'<text x="{x:.1f}" y="{height - bottom + 14}" class="tick">{b * 10}</text>')
    mean = f"mean {np.mean(values):.1f}" if values else "no scored route"
    return (f'<svg id="{svg_id}" class="histogram" viewBox="0 0 {width} {height}" width="{width}" height="{height}">'
            f'<text x="{left}" y="16" class="title">{_esc(title)} ({len(values)} routes, {mean})</text>'
            f'<line x1="{left}" y1="{height - bottom}" x2="{width - 10}" y2="{height - bottom}" stroke="#333"/>'
            + "".join(bars) + "</svg>")  # fmt: skip


def _event_anchor(route_index: int, event_index: int) -> str:
    return f"ev-{route_index}-{event_index}"


def _rgb(bgr: tuple[int, int, int]) -> str:
    return f"rgb({bgr[2]},{bgr[1]},{bgr[0]})"


def _town_map(town: Town, routes: list[tuple[int, ReportRoute]]) -> str:
    """The town, each route's planned path, and its infractions as clickable marks."""
    image, canvas = draw_town(town, MapCanvas.fit(town.road_bounds_m, MAP_SIDE_PX))
    image = (image.astype(np.float32) * 0.55).astype(np.uint8)
    legend = []
    for n, (i, route) in enumerate(routes):
        colour = ROUTE_COLOURS[n % len(ROUTE_COLOURS)]
        if route.edges:
            path = build_route_path(town, route.edges, route.start_offset_m)
            cv2.polylines(image, [canvas.int_px(path.polyline_m)], False, colour, 2, cv2.LINE_AA, 4)
        swatch = f'<span class="swatch" style="background:{_rgb(colour)}"></span>'
        legend.append(f'<li>{swatch}<a href="#row-{i}">{_esc(route.id)}</a> ({_esc(route.group)}, '
                      f"DS {_cell(route.ds)})</li>")  # fmt: skip
    width, height = canvas.size_px
    marks, kinds = [], set()
    for i, route in routes:
        for j, event in enumerate(route.events):
            if event["kind"] == K.MIN_SPEED.value or event.get("x_m") is None:
                continue
            x, y = canvas.pixel_from_world(np.array([event["x_m"], event["y_m"]], float)).tolist()
            kinds.add(K(event["kind"]))
            colour = _rgb(KIND_COLOURS.get(K(event["kind"]), (255, 255, 255)))
            label = f"{route.id} at {event['time_s']:.1f} s: {event['kind']} - {event['description']}"
            circle = f'<circle class="mark" cx="{x:.1f}" cy="{y:.1f}" r="7" fill="{colour}" stroke="white"'
            marks.append(f'<a href="#{_event_anchor(i, j)}">{circle} stroke-width="1.5"><title>{_esc(label)}</title>'
                         "</circle></a>")  # fmt: skip
    size = f'width="{width}" height="{height}"'
    return (f'<div class="map" style="width:{width}px;height:{height}px">'
            f'<img src="{_png_uri(image)}" {size} alt="map of {_esc(town.name)}">'
            f'<svg viewBox="0 0 {width} {height}" {size}>{"".join(marks)}</svg></div>'
            f'<ul class="legend">{"".join(legend)}</ul>'
            + "".join(f'<span class="kind"><span class="swatch" style="background:{_rgb(KIND_COLOURS[k])}"></span>'
                      f"{_esc(k.value)}</span>" for k in K if k in kinds))  # fmt: skip


def _clip_html(event: dict, shown: Clip, config: BevConfig, clip_id: str) -> tuple[str, str]:
    """An <img> the script animates and the frames it cycles through (as a JSON script)."""
    t = float(event["time_s"])
    if not shown:
        return f'<p class="noclip">no stored frames around {t:.1f} s</p>', ""
    keep = np.unique(np.linspace(0, len(shown) - 1, min(CLIP_FRAMES, len(shown))).round().astype(int))
    frames = []
    for k in keep.tolist():
        picture = composite(shown[k][1], config)
        picture = cv2.resize(picture, None, fx=CLIP_SCALE, fy=CLIP_SCALE, interpolation=cv2.INTER_NEAREST)
        frames.append(_png_uri(picture))
    caption = f"{event['kind']} at {t:.1f} s: BEV ({config.name}) from {shown[0][0]:.1f} to {shown[-1][0]:.1f} s"
    img = (f'<figure><img class="clip" id="{clip_id}" data-frames="{clip_id}-frames" src="{frames[0]}" '
           f'alt="{_esc(caption)}"><figcaption>{_esc(caption)}</figcaption></figure>')  # fmt: skip
    data = f'<script type="application/json" id="{clip_id}-frames">{orjson.dumps(frames).decode()}</script>'
    return img, data


def _events_table(route_index: int, route: ReportRoute) -> str:
    rows = []
    for j, e in enumerate(route.events):
        scored = "" if e.get("scored", True) else " (not scored)"
        rows.append(f'<tr id="{_event_anchor(route_index, j)}"><td>{float(e["time_s"]):.1f}</td>'
                    f"<td>{_esc(e['kind'])}{scored}</td><td>{_esc(e['description'])}</td></tr>")  # fmt: skip
    if not rows:
        return "<p>no infractions</p>"
    return ("<table class=\"events\"><thead><tr><th>time s</th><th>kind</th><th>what happened</th></tr></thead>"
            f"<tbody>{''.join(rows)}</tbody></table>")  # fmt: skip


def _clip_events(route: ReportRoute, limit: int) -> list[dict]:
    order = {kind.value: n for n, kind in enumerate(CLIP_KINDS)}
    ranked = sorted((e for e in route.events if e["kind"] in order and e.get("scored", True)),
                    key=lambda e: (order[e["kind"]], e["time_s"]))  # fmt: skip
    return ranked[:limit]


def _summary_rows(routes: Sequence[ReportRoute]) -> list[list[object]]:
    """Per group, town and density: routes, mean DS / RC / IRS of the driven ones, km."""
    groups: dict[tuple[str, str, str], list[ReportRoute]] = defaultdict(list)
    for r in routes:
        groups[(r.group, r.town, r.density)].append(r)
    rows: list[list[object]] = []
    for (group, town, density), members in groups.items():
        driven = [r for r in members if r.ds is not None]
        means = [_mean([v for r in driven if (v := getattr(r, key)) is not None]) for key in ("ds", "rc", "irs")]
        rows.append([group, town, density or "-", len(members), len(driven), *means,
                     f"{sum(r.km for r in driven):.2f}"])  # fmt: skip
    return rows


def _mean(values: list[float]) -> object:
    return sum(values) / len(values) if values else "-"


_STYLE = """
body { font-family: system-ui, sans-serif; margin: 24px; color: #222; max-width: 1500px; }
h1 { font-size: 22px; } h2 { font-size: 18px; margin-top: 28px; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 8px 0; font-size: 13px; }
th, td { border: 1px solid #ccc; padding: 3px 8px; text-align: left; }
th { background: #f0f0f0; } tr:target { background: #ffe680; }
.histograms { display: flex; gap: 24px; flex-wrap: wrap; }
.histogram text { font-size: 11px; } .histogram .title { font-size: 12px; font-weight: 600; }
.map { position: relative; display: inline-block; margin: 8px 0; }
.map img, .map svg { position: absolute; left: 0; top: 0; }
.mark { cursor: pointer; } .legend { list-style: none; padding: 0; font-size: 13px; columns: 3; }
.swatch { display: inline-block; width: 12px; height: 12px; margin-right: 6px; vertical-align: middle; }
.kind { margin-right: 14px; font-size: 13px; }
.route { margin: 18px 0; padding: 8px 12px; border: 1px solid #ddd; }
.clips { display: flex; gap: 16px; flex-wrap: wrap; } figure { margin: 0; }
figcaption { font-size: 12px; max-width: 420px; } img.clip { image-rendering: pixelated; border: 1px solid #999; }
pre { background: #f6f6f6; padding: 8px; font-size: 12px; overflow-x: auto; }
"""
_SCRIPT = """
const clips = document.querySelectorAll("img.clip");
for (const clip of clips) {
  const frames = JSON.parse(document.getElementById(clip.dataset.frames).textContent);
  let i = 0;
  clip.dataset.frameCount = frames.length;
  setInterval(() => { i = (i + 1) % frames.length; clip.src = frames[i]; }, 150);
}
document.body.dataset.clips = clips.length;
document.body.dataset.ready = "1";
"""


def render_report(data: ReportData, options: ReportOptions, towns: dict[str, Town], progress: bool = True) -> str:
    routes = data.routes
    indexed = list(enumerate(routes))
    parts = [f"<h1>priboot report: {_esc(data.kind)} {_esc(data.source)}</h1>",
             f"<p>{len(routes)} routes. Made {dt.datetime.now().strftime('%Y-%m-%d %H:%M')} by priboot {__version__}."
             " Click a mark on a map for its event; the worst routes come first.</p>"]  # fmt: skip
    parts.append("<h2>Scores by town and density</h2>")
    if data.tables:  # the source's own: a dataset's routes by status, a benchmark's by condition and driver
        for title, headers, rows in data.tables:
            parts += [f"<h3>{_esc(title)}</h3>", _table(headers, rows, "summary")]
    else:
        parts.append(_table(["group", "town", "density", "routes", "driven", "DS", "RC", "IRS", "km"],
                            _summary_rows(routes), "summary"))  # fmt: skip
    driven = [r for r in routes if r.ds is not None]
    parts.append("<h2>Score distributions</h2><div class=\"histograms\">")
    parts.append(_histogram_svg([r.ds for r in driven], "Driving Score", "#3b7dd8", "hist-ds"))
    parts.append(_histogram_svg([r.irs for r in driven if r.irs is not None], "Infraction Rate Score", "#e07b2a",
                                "hist-irs"))  # fmt: skip
    parts.append("</div>")
    by_town: dict[str, list[tuple[int, ReportRoute]]] = defaultdict(list)
    for i, r in indexed:
        if r.town_source:
            by_town[r.town_source].append((i, r))
    if by_town:
        parts.append("<h2>Route maps with infractions</h2>")
        for source, members in by_town.items():
            town = cached_town(towns, source)
            parts += [f"<h3>{_esc(town.name)}: {len(members)} routes</h3>", _town_map(town, members)]
    worst = sorted((p for p in indexed if p[1].ds is not None), key=lambda p: (p[1].ds, p[1].id))[: options.worst]
    parts.append(f"<h2>The {len(worst)} worst routes</h2>")
    data_scripts = []
    bar = tqdm(worst, desc="report", unit="route", disable=not progress)
    for i, route in bar:
        parts.append(f'<div class="route" id="route-{i}"><h3>{_esc(route.id)} ({_esc(route.group)}): DS {route.ds:.1f},'
                     f" RC {_cell(route.rc)}, IRS {_cell(route.irs)}, {_esc(route.status)}</h3>")  # fmt: skip
        parts.append(_events_table(i, route))
        if options.clips and route.clip is not None:
            events = _clip_events(route, options.clips_per_route)
            windows = [(float(e["time_s"]) - CLIP_BEFORE_S, float(e["time_s"]) + CLIP_AFTER_S) for e in events]
            shown, config = route.clip(windows)
            clips = []
            for n, (event, frames) in enumerate(zip(events, shown, strict=True)):
                img, script = _clip_html(event, frames, config, f"clip-{i}-{n}")
                clips.append(img)
                data_scripts.append(script)
            parts.append(f'<div class="clips">{"".join(clips)}</div>')
        elif options.clips:
            parts.append("<p class=\"noclip\">no clip: no stored BEV or log for this route</p>")
        parts.append("</div>")
    parts.append("<h2>Every route, lowest DS first</h2>")
    every = sorted(indexed, key=lambda p: (p[1].ds is not None, p[1].ds or 0.0))
    rows = [[r.id, r.group, r.town, r.density, r.ds, r.rc, r.irs, f"{r.km:.2f}", r.status or r.error,
             sum(1 for e in r.events if e.get("scored", True))] for _, r in every]  # fmt: skip
    parts.append(_table(["route", "group", "town", "density", "DS", "RC", "IRS", "km", "status", "infractions"],
                        rows, "routes", [f"row-{i}" for i, _ in every]))  # fmt: skip
    parts += [f"<h2>What produced it: {_esc(data.provenance_title)}</h2>", f"<pre>{_esc(data.provenance)}</pre>"]
    body = "\n".join(parts + data_scripts)
    return (f"{_REPORT_HEAD}{_esc(data.source.name)}</title><style>{_STYLE}</style></head><body>{body}"
            f"<script>{_SCRIPT}</script></body></html>")  # fmt: skip


def default_report_path(source: Path) -> Path:
    return source / "report.html" if source.is_dir() else source.with_suffix(".html")


def write_report(source: Path, out: Path | None = None, options: ReportOptions | None = None,
                 progress: bool = True, overwrite: bool = False) -> Path:  # fmt: skip
    """Write the report of `source` to `out` (default: DIR/report.html, or RESULTS.html). An
    existing `out` is replaced only with `overwrite`, and only if it is a priboot report."""
    out = claim_output(out or default_report_path(source), REPORT, overwrite, inputs=[source])
    towns: dict[str, Town] = {}
    data = load_report_data(source, towns)
    text = render_report(data, options or ReportOptions(), towns, progress)
    try:
        write_atomically(out, text.encode())
    except OSError as exc:
        raise PribootError(f"cannot write the report {out}: {exc.strerror or exc}") from None
    return out
