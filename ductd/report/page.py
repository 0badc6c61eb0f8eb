"""The inspection report: one self-contained HTML page for a run directory.

Everything the page shows is inside it: the pictures as PNG ``data:`` URIs, the style
inline, one small inline script (no library) for "where was this filmed", its data as an
embedded JSON block. The only references out of the page are plain links to the video
segments beside it (``video/seg_NNNNN.*``), which the browser opens only when clicked.

Sections: mission summary (``report.json``), map and path (estimate and truth, hazards
numbered), position error plot (simulation), hazards table (with where each was filmed),
duct topology (drawing, branches with length and width, nodes), where was this filmed
(click on the map, or open the page with ``#at=X,Y`` in metres; a table of all regions),
processor profile. A missing optional file gives a sentence saying so.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np

from ..video.index import FilmedSpan, filmed_near_many, frame_poses
from . import render
from .rundir import RunData, Topology
from .where import FilmedRegions, filmed_regions

#: report.json keys shown first, in this order (any others follow).
SUMMARY_KEYS = (
    "world",
    "explorer",
    "outcome",
    "sim_time_s",
    "wall_time_s",
    "path_length_m",
    "explored_fraction",
    "return_error_m",
    "falls",
    "collisions",
    "goals",
    "dead_ends",
    "branches",
    "holes_found",
    "bars_found",
)

STYLE = """
body { font-family: "DejaVu Sans", Arial, sans-serif; margin: 0 auto; max-width: 1000px;
       padding: 0 16px 40px; color: #111; background: #fff; }
h1 { font-size: 1.6em; margin: 16px 0 4px; } h2 { border-bottom: 2px solid #ccc;
     padding-bottom: 3px; margin-top: 32px; }
nav a { margin-right: 12px; } .muted { color: #666; } .missing { color: #a33; }
table { border-collapse: collapse; margin: 8px 0; font-size: 0.92em; }
th, td { border: 1px solid #ccc; padding: 3px 8px; text-align: left; vertical-align: top; }
th { background: #f0f0f0; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
img.picture { max-width: 100%; height: auto; border: 1px solid #999; image-rendering: pixelated; }
.swatch { display: inline-block; width: 12px; height: 12px; border-radius: 6px;
          vertical-align: middle; margin: 0 4px 0 10px; }
.where-map { position: relative; display: inline-block; max-width: 100%; cursor: crosshair; }
#where-marker { position: absolute; width: 14px; height: 14px; margin: -9px 0 0 -9px;
                border: 2px solid #000; border-radius: 9px; background: rgba(255,255,0,0.6);
                pointer-events: none; }
#where-result { margin: 8px 0; min-height: 2em; }
"""

SCRIPT = """
(function () {
  "use strict";
  var block = document.getElementById("where-data");
  if (!block) { return; }
  var data = JSON.parse(block.textContent);
  var img = document.getElementById("where-img");
  var marker = document.getElementById("where-marker");
  var out = document.getElementById("where-result");
  function toMap(px, py) {
    return [data.ox + px / data.scale * data.res, data.oy + (data.h - py / data.scale) * data.res];
  }
  function cell(tag, text, cls) {
    var el = document.createElement(tag);
    el.textContent = text;
    if (cls) { el.className = cls; }
    return el;
  }
  function show(x, y) {
    var key = Math.floor(x / data.cell) + "," + Math.floor(y / data.cell);
    var spans = data.cells[key] || [];
    var k = img.clientWidth / data.w;
    marker.style.left = ((x - data.ox) / data.res * data.scale * k) + "px";
    marker.style.top = ((data.h - (y - data.oy) / data.res) * data.scale * k) + "px";
    marker.hidden = false;
    out.textContent = "";
    out.className = "";
    var where = "(" + x.toFixed(2) + ", " + y.toFixed(2) + ") m";
    if (!spans.length) {
      out.appendChild(cell("p", where + ": not filmed within " + data.radius + " m."));
      return;
    }
    out.appendChild(cell("p", where + ": filmed in " + spans.length + " span(s):"));
    var table = document.createElement("table");
    table.id = "where-spans";
    var head = document.createElement("tr");
    ["segment", "from (s into segment)", "daemon time (s)", "frames", "closest (m)"]
      .forEach(function (h) { head.appendChild(cell("th", h)); });
    table.appendChild(head);
    spans.forEach(function (s) {
      var row = document.createElement("tr");
      row.className = "where-span";
      var name = document.createElement("td");
      var link = cell("a", data.segments[s[0]]);
      link.href = data.hrefs[s[0]];
      name.appendChild(link);
      row.appendChild(name);
      row.appendChild(cell("td", s[3].toFixed(1), "num"));
      row.appendChild(cell("td", s[1].toFixed(1) + " - " + s[2].toFixed(1), "num"));
      row.appendChild(cell("td", String(s[4]), "num"));
      row.appendChild(cell("td", s[5].toFixed(2), "num"));
      table.appendChild(row);
    });
    out.appendChild(table);
  }
  img.addEventListener("click", function (event) {
    var box = img.getBoundingClientRect();
    var k = data.w / box.width;
    var m = toMap((event.clientX - box.left) * k, (event.clientY - box.top) * k);
    show(m[0], m[1]);
  });
  var at = /^#at=(-?[0-9.]+),(-?[0-9.]+)$/.exec(window.location.hash);
  if (at) { show(parseFloat(at[1]), parseFloat(at[2])); }
})();
"""


def esc(value: object) -> str:
    return html.escape(str(value), quote=True)


def data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _fmt(value: Any) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return f"{value:.3f}" if abs(value) < 1000 else f"{value:.1f}"
    if isinstance(value, int | str):
        return str(value)
    text = json.dumps(value, separators=(", ", ": "))
    return text if len(text) <= 300 else text[:297] + "..."


def _table(
    headers: list[str], rows: list[list[str]], *, row_class: str = "", ident: str = ""
) -> str:
    """``rows`` are already-escaped cell HTML."""
    id_attr = f' id="{ident}"' if ident else ""
    cls = f' class="{row_class}"' if row_class else ""
    head = "".join(f"<th>{esc(h)}</th>" for h in headers)
    body = "".join(f"<tr{cls}>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table{id_attr}><tr>{head}</tr>{body}</table>"


def _num(value: float | None, digits: int = 2) -> str:
    return "—" if value is None else f"{value:.{digits}f}"


def _missing(name: str, what: str) -> str:
    return (
        f'<p class="missing">No {esc(what)}: <code>{esc(name)}</code> is not in the run folder.</p>'
    )


class ReportBuilder:
    """Assembles the page for ``run``; links to video relative to ``out_path``'s folder."""

    def __init__(
        self, run: RunData, out_path: Path, *, region_m: float = 0.5, radius_m: float = 0.5
    ) -> None:
        self.run = run
        self.out_path = out_path
        self.view = render.MapView.fit(run.map)
        self.radius_m = radius_m
        self.regions: FilmedRegions | None = None
        if run.video is not None and len(run.video):
            self.regions = filmed_regions(
                run.video, run.trajectory, cell_m=region_m, radius_m=radius_m
            )

    # ------------------------------------------------------------------ helpers

    def segment_href(self, segment: str) -> str:
        target = self.run.video_dir / segment
        rel = os.path.relpath(target, self.out_path.parent)
        return quote(Path(rel).as_posix())

    def span_html(self, span: FilmedSpan) -> str:
        link = f'<a href="{esc(self.segment_href(span.segment))}">{esc(span.segment)}</a>'
        return (
            f"{link} from {span.offset_s:.1f} s (daemon {span.start_s:.1f}–{span.end_s:.1f} s, "
            f"{span.frames} frames)"
        )

    # ------------------------------------------------------------------ sections

    def build(self) -> str:
        run = self.run
        title = "Duct inspection report"
        world = (run.summary or {}).get("world")
        if isinstance(world, str) and world:
            title += f": {world}"
        parts = [
            "<!doctype html>",
            '<html lang="en"><head><meta charset="utf-8">',
            '<meta name="viewport" content="width=device-width, initial-scale=1">',
            f"<title>{esc(title)}</title><style>{STYLE}</style></head><body>",
            f"<header><h1>{esc(title)}</h1>",
            f'<p class="muted">Run folder <code>{esc(run.folder.resolve())}</code></p>',
            '<nav><a href="#summary">Summary</a><a href="#map">Map</a>'
            '<a href="#hazards">Hazards</a><a href="#topology">Topology</a>'
            '<a href="#where">Where filmed</a><a href="#profile">Profile</a></nav></header>',
            self.summary_section(),
            self.map_section(),
            self.hazard_section(),
            self.topology_section(),
            self.where_section(),
            self.profile_section(),
            self.files_section(),
            f"<script>{SCRIPT}</script>",
            "</body></html>",
        ]
        return "\n".join(parts)

    def summary_section(self) -> str:
        out = ['<section id="summary"><h2>Mission summary</h2>']
        summary = self.run.summary
        if summary is None:
            out.append(_missing("report.json", "mission summary"))
        else:
            keys = [k for k in SUMMARY_KEYS if k in summary]
            keys += [k for k in summary if k not in SUMMARY_KEYS and k != "profile"]
            rows = [[esc(k), esc(_fmt(summary[k]))] for k in keys]
            out.append(_table(["", "value"], rows, ident="summary-table"))
        traj = self.run.trajectory
        duration = float(traj.t_s[-1] - traj.t_s[0])
        out.append(
            f"<p>Trajectory: {len(traj)} poses over {duration:.1f} s, estimated path "
            f"{traj.path_length_m():.2f} m"
            + (", ground truth known." if traj.has_truth else ", no ground truth.")
            + "</p></section>"
        )
        return "".join(out)

    def map_section(self) -> str:
        run, view = self.run, self.view
        width, height = view.size_px
        png = render.map_picture(view, run.trajectory, run.hazards)
        legend = (
            f'<span class="swatch" style="background:rgb{render.ESTIMATE}"></span>estimated path'
            + (
                f'<span class="swatch" style="background:rgb{render.TRUTH}"></span>true path'
                if run.trajectory.has_truth
                else ""
            )
            + f'<span class="swatch" style="background:rgb{render.START}"></span>start (ring)'
            + '<span class="swatch" style="background:#000;border-radius:0"></span>end'
            + " · hazards numbered as in the table below"
        )
        res = run.map.resolution_m
        out = [
            '<section id="map"><h2>Map and path</h2>',
            f'<img id="map-img" class="picture" alt="occupancy map with the path" '
            f'width="{width}" height="{height}" src="{data_uri(png)}">',
            f"<p>{legend}</p>",
            f'<p class="muted">{run.map.width} x {run.map.height} cells of {res:.3f} m '
            f"({run.map.width * res:.1f} x {run.map.height * res:.1f} m), origin "
            f"({run.map.origin_xy[0]:.2f}, {run.map.origin_xy[1]:.2f}) m.</p>",
        ]
        plot = render.error_plot(run.trajectory)
        if plot is not None:
            out.append(
                "<h3>Position error (estimate against ground truth)</h3>"
                f'<img id="error-plot" class="picture" alt="position error over time" '
                f'src="{data_uri(plot)}">'
            )
        out.append("</section>")
        return "".join(out)

    def hazard_section(self) -> str:
        out = ['<section id="hazards"><h2>Hazards</h2>']
        hazards = self.run.hazards
        if hazards is None:
            out.append(_missing("hazards.json", "hazard list"))
            return "".join(out) + "</section>"
        if not hazards:
            out.append("<p>No hazard was found.</p></section>")
            return "".join(out)
        counts: dict[str, int] = {}
        for h in hazards:
            counts[h.kind] = counts.get(h.kind, 0) + 1
        out.append("<p>" + ", ".join(f"{n} {esc(k)}" for k, n in sorted(counts.items())) + ".</p>")
        filmed = self._filmed_at([[h.x_m, h.y_m] for h in hazards])
        rows = []
        for number, (h, spans) in enumerate(zip(hazards, filmed, strict=True), start=1):
            colour = render.HAZARD_COLOURS.get(h.kind, render.OTHER)
            rows.append(
                [
                    f'<span class="swatch" style="background:rgb{colour}"></span>{number}',
                    esc(h.kind),
                    _num(h.x_m),
                    _num(h.y_m),
                    _num(h.t_s, 1),
                    esc(h.detail),
                    spans,
                ]
            )
        out.append(
            _table(
                ["#", "kind", "x (m)", "y (m)", "t (s)", "detail", "filmed"],
                rows,
                row_class="hazard",
                ident="hazard-table",
            )
        )
        out.append("</section>")
        return "".join(out)

    def _filmed_at(self, points: list[list[float]]) -> list[str]:
        """HTML of the spans near each point, or why there are none."""
        video = self.run.video
        if video is None:
            return ['<span class="muted">no video</span>'] * len(points)
        poses = frame_poses(video, self.run.trajectory)
        all_spans = filmed_near_many(video, poses, np.asarray(points), self.radius_m)
        return [
            "<br>".join(self.span_html(s) for s in spans)
            if spans
            else f'<span class="muted">not filmed within {self.radius_m:g} m</span>'
            for spans in all_spans
        ]

    def topology_section(self) -> str:
        out = ['<section id="topology"><h2>Duct topology</h2>']
        topology = self.run.topology
        if topology is None:
            out.append(_missing("topology.json", "duct topology"))
            return "".join(out) + "</section>"
        out.append(self._topology_body(topology))
        out.append("</section>")
        return "".join(out)

    def _topology_body(self, topology: Topology) -> str:
        width, height = self.view.size_px
        png = render.topology_picture(self.view, topology)
        total = sum(e.length_m for e in topology.edges)
        widths = [e.width_m for e in topology.edges if e.width_m is not None]
        narrowest = f", narrowest {min(widths):.2f} m" if widths else ""
        kinds = {n.id: n.kind for n in topology.nodes}
        branch_rows = [
            [
                f"b{number}",
                f"{e.a} ({esc(kinds[e.a])})",
                f"{e.b} ({esc(kinds[e.b])})",
                _num(e.length_m),
                _num(e.width_m),
            ]
            for number, e in enumerate(topology.edges, start=1)
        ]
        node_rows = [[str(n.id), esc(n.kind), _num(n.x_m), _num(n.y_m)] for n in topology.nodes]
        return (
            f'<img id="topology-img" class="picture" alt="duct topology" width="{width}" '
            f'height="{height}" src="{data_uri(png)}">'
            f"<p>{len(topology.nodes)} nodes, {len(topology.edges)} branches, "
            f"{total:.2f} m of duct{narrowest}.</p>"
            "<h3>Branches</h3>"
            + _table(
                ["branch", "from node", "to node", "length (m)", "width (m)"],
                branch_rows,
                row_class="branch",
                ident="branch-table",
            )
            + "<h3>Nodes</h3>"
            + _table(["id", "kind", "x (m)", "y (m)"], node_rows, row_class="node")
        )

    def where_section(self) -> str:
        out = ['<section id="where"><h2>Where was this filmed</h2>']
        video = self.run.video
        if video is None:
            out.append(_missing("video/index.csv", "video"))
            return "".join(out) + "</section>"
        counts = video.frame_counts()
        out.append(
            f"<p>{len(video)} frames in {len(video.segments)} segments"
            + (
                f", daemon time {video.t_s.min():.1f}–{video.t_s.max():.1f} s."
                if len(video)
                else "."
            )
            + "</p>"
        )
        regions = self.regions
        if regions is None or not len(regions.cells):
            out.append("<p>No frame could be placed on the trajectory.</p></section>")
            return "".join(out)
        width, height = self.view.size_px
        png = render.where_picture(self.view, self.run.trajectory, regions.centres, regions.cell_m)
        out.append(
            f"<p>Click a place on the map (green: filmed within {regions.radius_m:g} m of "
            f"a {regions.cell_m:g} m region) to list the video segments and times.</p>"
            '<div class="where-map">'
            f'<img id="where-img" class="picture" alt="map of the filmed regions" '
            f'width="{width}" height="{height}" src="{data_uri(png)}">'
            '<div id="where-marker" hidden></div></div>'
            '<div id="where-result" class="muted">No place chosen yet.</div>'
        )
        out.append(self._where_data(regions))
        segment_rows = [
            [
                f'<a href="{esc(self.segment_href(name))}">{esc(name)}</a>',
                str(int(counts[i])),
                _num(float(video.t_s[video.segment_id == i].min()), 1),
                _num(float(video.t_s[video.segment_id == i].max()), 1),
            ]
            for i, name in enumerate(video.segments)
        ]
        out.append(
            "<h3>Segments</h3>"
            + _table(
                ["segment", "frames", "first frame (s)", "last frame (s)"],
                segment_rows,
                row_class="segment",
                ident="segment-table",
            )
        )
        region_rows = [
            [f"({cx:.2f}, {cy:.2f})", "<br>".join(self.span_html(s) for s in spans)]
            for (cx, cy), spans in zip(regions.centres.tolist(), regions.spans, strict=True)
        ]
        out.append(
            f"<details><summary>All {len(region_rows)} filmed regions</summary>"
            + _table(
                ["region centre (m)", "video"], region_rows, row_class="region", ident="regions"
            )
            + "</details></section>"
        )
        return "".join(out)

    def _where_data(self, regions: FilmedRegions) -> str:
        video = self.run.video
        assert video is not None
        segment_ids = {name: i for i, name in enumerate(video.segments)}
        cells = {
            f"{i},{j}": [
                [
                    segment_ids[s.segment],
                    round(s.start_s, 2),
                    round(s.end_s, 2),
                    round(s.offset_s, 2),
                    s.frames,
                    round(s.closest_m, 2),
                ]
                for s in spans
            ]
            for (i, j), spans in zip(regions.cells.tolist(), regions.spans, strict=True)
        }
        width, _ = self.view.size_px
        data = {
            "cell": regions.cell_m,
            "radius": regions.radius_m,
            "ox": self.run.map.origin_xy[0],
            "oy": self.run.map.origin_xy[1],
            "res": self.run.map.resolution_m,
            "h": self.run.map.height,
            "scale": self.view.scale,
            "w": width,
            "segments": list(video.segments),
            "hrefs": [self.segment_href(s) for s in video.segments],
            "cells": cells,
        }
        text = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")
        return f'<script type="application/json" id="where-data">{text}</script>'

    def profile_section(self) -> str:
        out = ['<section id="profile"><h2>Processor profile</h2>']
        profile = self.run.profile
        if profile is None:
            reason = (
                _missing("report.json", "profile")
                if self.run.summary is None
                else '<p class="missing">No profile: <code>report.json</code> has no '
                "<code>profile</code>.</p>"
            )
            return "".join(out) + reason + "</section>"
        for key, title, first in (
            ("tasks", "Tasks", ["task", "cpu_s", "cpu_percent", "wakeups"]),
            ("topics", "Topics", ["topic", "rate_hz"]),
        ):
            rows_data: list[dict[str, Any]] = profile.get(key, [])
            if not rows_data:
                out.append(f"<p>No {key} in the profile.</p>")
                continue
            columns = [c for c in first if any(c in r for r in rows_data)]
            columns += sorted({c for r in rows_data for c in r} - set(columns))
            rows = [[esc(_fmt(r.get(c))) for c in columns] for r in rows_data]
            out.append(
                f"<h3>{title}</h3>"
                + _table(columns, rows, row_class=f"profile-{key}", ident=f"profile-{key}")
            )
        out.append("</section>")
        return "".join(out)

    def files_section(self) -> str:
        missing = self.run.missing
        text = (
            "Optional files not in the run folder: "
            + ", ".join(f"<code>{esc(m)}</code>" for m in missing)
            + "."
            if missing
            else "Every optional file was found."
        )
        return f'<footer><h2>Files</h2><p class="muted">{text}</p></footer>'


def build_report(run: RunData, out_path: Path) -> str:
    return ReportBuilder(run, out_path).build()
