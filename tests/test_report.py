"""``ductd report``: the HTML inspection report, checked as written and as rendered.

The page is opened in headless Chromium (offline: every host name resolves to nothing, no
background services, a throw-away profile): a screenshot must show the map with the path
and the hazard marks, the DOM must hold the hazard and branch rows, the "where was this
filmed" script must answer a place given in the URL (``#at=X,Y``) with the spans that
Python computes, and the browser's log must hold no console message (the page logs
nothing; script errors are logged as ``Uncaught ...``, which a control page confirms).
"""

from __future__ import annotations

import html.parser
import json
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from ductd.cli import main
from ductd.report import render
from ductd.report.commands import write_report
from ductd.report.rundir import load_run
from ductd.report.where import filmed_regions
from ductd.video.index import RunFileError, filmed_near

from .sample_run import SampleRun, write_sample_run

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
OFFLINE_FLAGS = (
    "--headless",
    "--no-sandbox",  # we run as root
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-default-apps",
    "--disable-extensions",
    "--disable-breakpad",
    "--disable-domain-reliability",
    "--disable-client-side-phishing-detection",
    "--no-pings",
    "--no-first-run",
    "--metrics-recording-only",
    "--password-store=basic",
    "--use-mock-keychain",
    "--disable-dev-shm-usage",
    "--host-resolver-rules=MAP * ~NOTFOUND",  # no name (or address) resolves: offline
    "--enable-logging=stderr",
    "--v=0",
)


def chromium() -> str:
    for name in CHROMIUM_NAMES:
        found = shutil.which(name)
        if found:
            return found
    pytest.skip("headless Chromium not found (apt-get install chromium; .ci/run installs it)")


def run_chromium(url: str, *extra: str, timeout_s: float = 60.0) -> tuple[str, str]:
    """(stdout, stderr) of one headless Chromium run on ``url``, in a fresh profile."""
    with tempfile.TemporaryDirectory(prefix="ductd-chromium-") as profile:
        result = subprocess.run(
            [chromium(), *OFFLINE_FLAGS, f"--user-data-dir={profile}", *extra, url],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=False,
            env={**os.environ, "HOME": profile},
        )
    assert result.returncode == 0, result.stderr[-2000:]
    return result.stdout, result.stderr


def console_messages(stderr: str) -> list[str]:
    """What the page said on its console (messages, errors, uncaught exceptions)."""
    return [line for line in stderr.splitlines() if ":CONSOLE" in line or "Uncaught" in line]


@pytest.fixture(scope="module")
def sample(tmp_path_factory: pytest.TempPathFactory) -> SampleRun:
    run = write_sample_run(tmp_path_factory.mktemp("run") / "run")
    write_report(run.folder)
    return run


class PageParts(html.parser.HTMLParser):
    """Every URL the page references, and its table rows by class."""

    def __init__(self) -> None:
        super().__init__()
        self.sources: list[str] = []
        self.links: list[str] = []
        self.tags: set[str] = set()
        self.rows: dict[str, list[list[str]]] = {}
        self._row: list[str] | None = None
        self._row_class = ""
        self._cell: list[str] | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        self.tags.add(tag)
        if a.get("src"):
            self.sources.append(str(a["src"]))
        if tag == "a" and a.get("href"):
            self.links.append(str(a["href"]))
        if tag == "link" and a.get("href"):
            self.sources.append(str(a["href"]))
        if tag == "tr":
            self._row, self._row_class = [], a.get("class") or ""
        if tag == "td" and self._row is not None:
            self._cell = []

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell.append(data)

    def handle_endtag(self, tag: str) -> None:
        if tag == "td" and self._row is not None and self._cell is not None:
            self._row.append("".join(self._cell).strip())
            self._cell = None
        if tag == "tr" and self._row is not None:
            if self._row_class and self._row:
                self.rows.setdefault(self._row_class, []).append(self._row)
            self._row = None


def parse(text: str) -> PageParts:
    parts = PageParts()
    parts.feed(text)
    return parts


# -------------------------------------------------------------------- the page itself


def test_page_is_self_contained(sample: SampleRun) -> None:
    page = (sample.folder / "report.html").read_text()
    parts = parse(page)
    assert parts.sources and all(s.startswith("data:image/png;base64,") for s in parts.sources)
    assert "link" not in parts.tags and "iframe" not in parts.tags
    assert not re.search(r"(?i)\b(https?:)?//[a-z0-9.-]+\.[a-z]{2,}", page.replace("&#x27;", ""))
    for href in parts.links:  # in-page anchors, or the video segments beside the page
        if not href.startswith("#"):
            assert (sample.folder / href).is_file(), href


def test_page_holds_every_hazard_branch_and_segment(sample: SampleRun) -> None:
    parts = parse((sample.folder / "report.html").read_text())
    hazards = parts.rows["hazard"]
    assert [row[1] for row in hazards] == [h["kind"] for h in sample.hazards]
    assert [(float(r[2]), float(r[3])) for r in hazards] == [
        (h["x_m"], h["y_m"]) for h in sample.hazards
    ]
    # the dead end (hazard 2) was filmed on the way up the branch, in the second segment
    run = load_run(sample.folder)
    assert run.video is not None
    spans = filmed_near(run.video, run.trajectory, 2.7, 1.75, 0.5)
    assert spans and spans[0].segment in hazards[1][6]
    branches = parts.rows["branch"]
    edges = sample.topology["edges"]
    assert isinstance(edges, list)
    assert [(float(r[3]), float(r[4])) for r in branches] == [
        (e["length_m"], e["width_m"]) for e in edges
    ]
    segments = parts.rows["segment"]
    assert [r[0] for r in segments] == list(run.video.segments)
    assert sum(int(r[1]) for r in segments) == len(sample.frame_times_s)
    assert [r[0] for r in parts.rows["profile-tasks"]] == ["mapping", "fusion"]


def test_report_in_headless_chromium(sample: SampleRun, tmp_path: Path) -> None:
    url = (sample.folder / "report.html").as_uri()
    shot = tmp_path / "report.png"
    _, stderr = run_chromium(url, f"--screenshot={shot}", "--window-size=1100,1400")
    assert console_messages(stderr) == []
    pixels = np.asarray(Image.open(shot).convert("RGB")).astype(np.int16)
    assert pixels.std() > 20  # not a blank page

    def count(colour: tuple[int, int, int], tol: int = 30) -> int:
        return int((np.abs(pixels - np.array(colour)).max(axis=2) <= tol).sum())

    assert count(render.ESTIMATE) > 300  # the estimated path on the map
    assert count(render.TRUTH) > 100  # the true path
    for kind in ("bump", "dead_end", "stuck"):  # the hazard marks (numbered discs)
        assert count(render.HAZARD_COLOURS[kind], tol=20) > 50, kind
    dom, stderr = run_chromium(url, "--dump-dom")
    assert console_messages(stderr) == []
    assert len(parse(dom).rows["hazard"]) == len(sample.hazards)
    assert 'id="where-spans"' not in dom  # nothing chosen yet


def test_where_filmed_answers_a_place_in_the_browser(sample: SampleRun) -> None:
    run = load_run(sample.folder)
    assert run.video is not None
    x, y = 2.70, 1.50  # up the dead-end branch
    page = (sample.folder / "report.html").as_uri()
    dom, stderr = run_chromium(f"{page}#at={x},{y}", "--dump-dom")
    assert console_messages(stderr) == []
    shown = parse(dom).rows["where-span"]
    regions = filmed_regions(run.video, run.trajectory, cell_m=0.5, radius_m=0.5)
    k = regions.cells.tolist().index([int(np.floor(x / 0.5)), int(np.floor(y / 0.5))])
    expected = regions.spans[k]
    assert [r[0] for r in shown] == [s.segment for s in expected]
    times = [tuple(float(v) for v in r[2].split(" - ")) for r in shown]  # shown to 0.1 s
    assert np.allclose(times, [(s.start_s, s.end_s) for s in expected], atol=0.051)
    assert [int(r[3]) for r in shown] == [s.frames for s in expected]
    # the robot was up the branch (y > 1) only between its turns there
    up = sample.trajectory.t_s[sample.trajectory.truth[:, 1] > 1.0]
    assert all(up[0] - 10 <= s.start_s and s.end_s <= up[-1] + 10 for s in expected)
    dom, _ = run_chromium(f"{page}#at=-5,-5", "--dump-dom")
    assert "not filmed within" in dom


def test_console_error_check_catches_a_script_error(tmp_path: Path) -> None:
    page = tmp_path / "broken.html"
    page.write_text("<!doctype html><p>x</p><script>undefinedFunction();</script>")
    _, stderr = run_chromium(page.as_uri(), "--dump-dom")
    assert any("undefinedFunction" in m for m in console_messages(stderr))


# ------------------------------------------------------------- missing and malformed


def test_missing_optional_files_are_said_not_fatal(tmp_path: Path) -> None:
    run = write_sample_run(
        tmp_path / "bare", video=False, hazards=False, topology=False, profile=False
    )
    out = write_report(run.folder)
    page = out.read_text()
    for name in ("hazards.json", "topology.json", "video/index.csv"):
        assert f"<code>{name}</code> is not in the run folder" in page
    assert "has no <code>profile</code>" in page
    _, stderr = run_chromium(out.as_uri(), "--dump-dom")
    assert console_messages(stderr) == []
    (run.folder / "report.json").unlink()
    page = write_report(run.folder).read_text()
    assert "<code>report.json</code> is not in the run folder" in page


def break_json(folder: Path, name: str, edit: object) -> None:
    (folder / name).write_text(edit if isinstance(edit, str) else json.dumps(edit))


@pytest.mark.parametrize(
    ("name", "content", "words"),
    [
        ("hazards.json", '[{"kind": "hole", "x_m": 1.0,', "not valid JSON"),
        ("hazards.json", [{"kind": "hole", "x_m": "one", "y_m": 0.0}], "[0].x_m"),
        ("hazards.json", {"kind": "hole"}, "must be a list"),
        (
            "topology.json",
            {
                "nodes": [{"id": 0, "kind": "start", "x_m": 0, "y_m": 0}],
                "edges": [{"a": 0, "b": 9, "length_m": 1, "width_m": 0.3}],
            },
            "edges[0]",
        ),
        ("report.json", [1, 2], "JSON object"),
        ("report.json", {"profile": {"tasks": 3}}, "profile.tasks"),
        ("map.yaml", "image: map.pgm\nresolution: 0.05\n", "origin"),
        ("map.pgm", "P2\n1 1\n255\n0\n", "PGM"),
        ("trajectory.csv", "t,x,y,yaw,gt_x,gt_y,gt_yaw\n1,0,0,0,,,\n0,0,0,0,,,\n", "increase"),
        ("video/index.csv", "segment,frame,t_s\nseg_00000.webp,5,1.0\n", "numbered"),
    ],
)
def test_malformed_files_name_the_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str, content: object, words: str
) -> None:
    run = write_sample_run(tmp_path / "run")
    break_json(run.folder, name, content)
    with pytest.raises(RunFileError, match=re.escape(words)):
        load_run(run.folder)
    assert main(["report", str(run.folder)]) == 2
    err = capsys.readouterr().err
    assert str(run.folder / name) in err and words in err
    assert not (run.folder / "report.html").exists()


def test_missing_required_file_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = write_sample_run(tmp_path / "run", video=False)
    (run.folder / "trajectory.csv").unlink()
    assert main(["report", str(run.folder)]) == 2
    assert "trajectory.csv: missing" in capsys.readouterr().err


def test_out_option_keeps_the_video_links_working(
    sample: SampleRun, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "elsewhere" / "inspection.html"
    assert main(["report", str(sample.folder), "--out", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    links = [h for h in parse(out.read_text()).links if not h.startswith("#")]
    assert links and all((out.parent / h).resolve().is_file() for h in links)


def test_unmeasured_branch_width_is_shown_as_unknown(tmp_path: Path) -> None:
    run = write_sample_run(tmp_path / "run", video=False)
    topology = json.loads((run.folder / "topology.json").read_text())
    topology["edges"][1]["width_m"] = None  # the explorer could not measure it
    (run.folder / "topology.json").write_text(json.dumps(topology))
    branches = parse(write_report(run.folder).read_text()).rows["branch"]
    assert [r[4] for r in branches] == ["0.30", "—", "0.31"]
