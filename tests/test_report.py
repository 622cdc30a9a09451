"""`daq report RUN.h5 --out DIR`: the page and its figures, on a run of `daq run` (the quick
campaign on the stepped clock, with an encoder drop that makes a retry) and on synthetic runs of
`daq synth`; Table I against `daq identify --json`; the page in headless Chromium."""

from __future__ import annotations

import contextlib
import functools
import http.server
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Iterator
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from PIL import Image

from daq.report.build import FIGURES
from daq.report.content import TABLE_ONE_KEYS
from daq.tables import TABLE_DIGITS, TO_HUMAN
from tests.conftest import EXAMPLE, ROOT
from tests.test_hostile_kit import Outcome, run_in_process, snapshot, tree_diff

pytestmark = pytest.mark.slow

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
CHROMIUM, CHROMEDRIVER = Path("/usr/bin/chromium"), Path("/usr/bin/chromedriver")
DROP = 'rig.sim.faults=[{kind = "drop", target = "encoder", start = 3.0, duration = 0.5}]'
LIMIT = 180.0  # s a command may take in this process on a loaded 2-core machine


def daq(argv: list[str], cwd: Path) -> Outcome:
    """`daq ARGV` in this process, as a subprocess would see it (see tests.test_hostile_kit)."""
    return run_in_process(argv, cwd, limit=LIMIT)


def ok(argv: list[str], cwd: Path) -> Outcome:
    r = daq(argv, cwd)
    assert r.status == 0, r.err
    return r


@pytest.fixture(scope="module")
def campaign_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """16 postures of the quick campaign on the stepped clock, an encoder board's frames dropped
    for 0.5 s of rig time (Stale, SequenceGap: one posture retried), identified by daq run."""
    d = tmp_path_factory.mktemp("report-campaign")
    out = d / "run.h5"
    argv = ["run", str(ROOT / "examples" / "quick-campaign.toml"), "--out", str(out)]
    argv += ["--set", "rig.sim.speed=max", "--set", "postures.count=16", "--set", DROP, "-q"]
    r = subprocess.run(
        [sys.executable, "-m", "daq.cli", *argv], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def campaign_report(campaign_run: Path) -> Path:
    ok(["report", "run.h5", "--out", "report"], campaign_run.parent)
    return campaign_run.parent / "report"


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A synthetic run of 100 postures (seed 1) and its report with a fifth held out (seed 3)."""
    d = tmp_path_factory.mktemp("report-synth")
    ok(["synth", "synth.h5", "--model", str(EXAMPLE), "-q"], d)
    ok(["report", "synth.h5", "--out", "report", "--holdout", "0.2", "--seed", "3"], d)
    return d


class Page(HTMLParser):
    """The images, the Table I cells (by their data attributes) and the texts by id of a page."""

    def __init__(self, html: str) -> None:
        super().__init__()
        self.images: list[dict[str, str]] = []
        self.cells: list[tuple[dict[str, str], str]] = []
        self.cost: list[float] = []
        self.by_id: dict[str, str] = {}
        self._open: list[tuple[str, dict[str, str], list[str]]] = []
        self._in_cost = False
        self.feed(html)

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = {k: v or "" for k, v in attrs}
        if tag == "img":
            self.images.append(a)
            return
        if a.get("id") == "cost-history":
            self._in_cost = True
        self._open.append((tag, a, []))

    def handle_data(self, data: str) -> None:
        for _, _, texts in self._open:
            texts.append(data)

    def handle_endtag(self, tag: str) -> None:
        if not self._open or self._open[-1][0] != tag:
            return
        _, a, texts = self._open.pop()
        content = "".join(texts)
        if "id" in a:
            self.by_id[a["id"]] = content
            if a["id"] == "cost-history":
                self._in_cost = False
        if tag == "td" and "data-key" in a:
            self.cells.append((a, content))
        elif tag == "td" and self._in_cost and "data-si" in a:
            self.cost.append(float(a["data-si"]))


def page_of(report: Path) -> Page:
    return Page((report / "index.html").read_text(encoding="utf-8"))


def check_table_one(page: Page, summary: dict[str, Any]) -> int:
    """Every Table I cell of the page against the identify JSON: its SI value exactly, its text
    as that value in mm or degrees with the digits of `daq identify`; returns the cells seen."""
    comps = ("x", "y", "z", "phi")
    for attrs, shown in page.cells:
        key, comp = attrs["data-key"], attrs["data-component"]
        i = comps.index(comp)
        factor, digits = TO_HUMAN[i], TABLE_DIGITS[i]
        value = summary[key][comp]
        if "ci95" in key:
            low, high = float(attrs["data-low"]), float(attrs["data-high"])
            assert [low, high] == value, (key, comp)
            assert shown == f"{low * factor:.{digits}f} to {high * factor:.{digits}f}"
        else:
            assert float(attrs["data-si"]) == value, (key, comp)
            assert shown == f"{value * factor:.{digits}f}", (key, comp)
    return len(page.cells)


def identify_json(page: Page, cwd: Path) -> dict[str, Any]:
    """Run the `daq identify` command the page names (into a JSON file) and read the JSON."""
    words = page.by_id["identify-command"].split()
    assert words[:2] == ["daq", "identify"] and words[-2:] == ["--json", "OUT.json"]
    ok([*words[1:-1], "identify.json", "-q", "--force"], cwd)
    return json.loads((cwd / "identify.json").read_text())


# -- the figures --------------------------------------------------------------------------------


def check_figures(report: Path) -> list[str]:
    """Every image of the page is a PNG file of the report, decoded to the size the page states,
    with more than one colour in it; returns the names."""
    page = page_of(report)
    names = [img["src"] for img in page.images]
    assert sorted(names) == sorted(p.name for p in report.glob("*.png"))
    for img in page.images:
        data = (report / img["src"]).read_bytes()
        assert data[:8] == PNG_SIGNATURE, img["src"]
        with Image.open(report / img["src"]) as im:
            assert im.size == (int(img["width"]), int(img["height"])), img["src"]
            assert im.size[0] >= 600 and im.size[1] >= 200, img["src"]
            pixels = np.asarray(im.convert("L"))
        assert len(np.unique(pixels)) > 10, img["src"]
    return names


def test_every_figure_of_a_campaign_run_is_a_png_with_content(campaign_report: Path) -> None:
    # the page shows all ten figures and DIR holds no other PNG; each has the PNG signature, the
    # size the page states (at least 600 x 200) and more than 10 grey levels
    assert sorted(check_figures(campaign_report)) == sorted(FIGURES)


def test_every_figure_of_a_synthetic_run_is_a_png_with_content(synth_dir: Path) -> None:
    # the page shows the seven figures a synthetic run allows (not noise, settle or events), each
    # checked as above
    names = check_figures(synth_dir / "report")
    assert sorted(names) == sorted(set(FIGURES) - {"noise.png", "settle.png", "events.png"})


# -- the numbers --------------------------------------------------------------------------------


def test_table_one_equals_daq_identify_json_with_a_holdout(synth_dir: Path) -> None:
    # the page names `daq identify synth.h5 --holdout 0.2 --seed 3` (16 postures held out); its
    # 48 Table I cells cover every Table I key of the JSON (identification and hold-out sets) and
    # equal that command's JSON, and so does its cost history
    page = page_of(synth_dir / "report")
    assert "--holdout 0.2 --seed 3" in page.by_id["identify-command"]
    summary = identify_json(page, synth_dir)
    assert summary["n_holdout"] == 16
    assert check_table_one(page, summary) == 48
    assert page.cost == summary["cost_history"]
    assert {a["data-key"] for a, _ in page.cells} == set(TABLE_ONE_KEYS)


def test_table_one_of_a_campaign_run_equals_identify_with_its_campaign_options(
    campaign_run: Path, campaign_report: Path
) -> None:
    # the campaign's [identify] (hold-out 0) and seed 1 give the page's command; its Table I and
    # cost history equal that command's JSON and the page says the saved calibration agrees
    page = page_of(campaign_report)
    assert page.by_id["identify-command"] == "daq identify run.h5 --seed 1 --json OUT.json"
    summary = identify_json(page, campaign_run.parent)
    assert check_table_one(page, summary) == 24
    assert page.cost == summary["cost_history"]
    html = (campaign_report / "index.html").read_text()
    assert "saved calibration's Table I is the same as this page's" in html


def test_events_and_retries_are_listed_as_the_run_file_records_them(
    campaign_run: Path, campaign_report: Path
) -> None:
    # the page's count of each event kind equals /events; the drop gave a fault, and as many retry
    # events as /postures/retries counts
    with h5py.File(campaign_run, "r") as f:
        kinds = Counter(k.decode() for k in f["events/kind"][()])
        retries = int(np.sum(f["postures/retries"][()]))
    assert kinds["fault"] >= 1 and kinds["retry"] == retries >= 1
    html = (campaign_report / "index.html").read_text()
    table = html[html.index('<table id="event-counts"') :]
    table = table[: table.index("</table>")]
    rows = re.findall(r'<tr><td>([^<]*)</td><td class="num">(\d+)</td></tr>', table)
    assert {k: int(n) for k, n in rows} == dict(kinds)


# -- what a run holds and does not ------------------------------------------------------------


def test_a_synthetic_run_says_what_it_does_not_record(synth_dir: Path) -> None:
    # a run of daq synth has no noise, settle times or events: the page says so for each
    html = (synth_dir / "report" / "index.html").read_text()
    for said in ("no per-posture noise", "no settle times", "no events (/events)"):
        assert said in html


def test_a_run_that_cannot_be_identified_is_reported_without_calibration(tmp_path: Path) -> None:
    # 10 postures cannot identify 56 parameters: exit 0, stdout and the page say why, and DIR
    # holds only the page and the shell figure
    ok(["synth", "few.h5", "--model", str(EXAMPLE), "--postures", "10", "-q"], tmp_path)
    r = ok(["report", "few.h5", "--out", "rep"], tmp_path)
    assert "no calibration" in r.out
    html = (tmp_path / "rep" / "index.html").read_text()
    assert "No calibration: " in html and "postures are needed" in html
    assert sorted(p.name for p in (tmp_path / "rep").iterdir()) == ["index.html", "shell.png"]


def test_no_identify_and_a_replay_are_said_on_the_page(synth_dir: Path, tmp_path: Path) -> None:
    # a copy marked as a replay names its original; --no-identify says why there is no Table I
    shutil.copy(synth_dir / "synth.h5", tmp_path / "replay.h5")
    with h5py.File(tmp_path / "replay.h5", "r+") as f:
        f.attrs["replay_of"] = "original <run>.h5"
    ok(["report", "replay.h5", "--out", "rep", "--no-identify", "-q"], tmp_path)
    page = page_of(tmp_path / "rep")
    assert page.by_id["replay-of"] == "This run is a replay of original <run>.h5."
    assert "No calibration: not asked for" in (tmp_path / "rep" / "index.html").read_text()


# -- the output directory -----------------------------------------------------------------------


def test_an_existing_directory_is_refused_without_force_and_kept(
    synth_dir: Path, tmp_path: Path
) -> None:
    # without --force: exit 2, one line naming --force, nothing in the directory changed; with
    # --force: the page is replaced, a file of the user's is kept as it was, no temporary file left
    shutil.copy(synth_dir / "synth.h5", tmp_path / "run.h5")
    (tmp_path / "rep").mkdir()
    (tmp_path / "rep" / "index.html").write_text("precious")
    (tmp_path / "rep" / "notes.txt").write_text("mine")
    before = snapshot(tmp_path)
    r = daq(["report", "run.h5", "--out", "rep", "--no-identify"], tmp_path)
    assert r.status == 2 and r.err.count("\n") == 1 and "--force" in r.err, r.err
    assert tree_diff(before, snapshot(tmp_path)) == []
    ok(["report", "run.h5", "--out", "rep", "--no-identify", "--force", "-q"], tmp_path)
    assert (tmp_path / "rep" / "index.html").read_text().startswith("<!DOCTYPE html>")
    assert (tmp_path / "rep" / "notes.txt").read_text() == "mine"
    assert sorted(os.listdir(tmp_path)) == ["rep", "run.h5"]  # no temporary file left


def test_a_new_directory_appears_whole(synth_dir: Path, tmp_path: Path) -> None:
    # a new DIR (given with a trailing slash) holds the page and its one figure, and no temporary
    # directory is left beside it
    shutil.copy(synth_dir / "synth.h5", tmp_path / "run.h5")
    ok(["report", "run.h5", "--out", "new/", "--no-identify", "-q"], tmp_path)
    assert sorted(os.listdir(tmp_path)) == ["new", "run.h5"]
    assert sorted(os.listdir(tmp_path / "new")) == ["index.html", "shell.png"]


# -- the page in a browser ----------------------------------------------------------------------


@contextlib.contextmanager
def served(directory: Path) -> Iterator[str]:
    """`directory` served on 127.0.0.1 by http.server in a thread; yields its base URL."""

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, format: str, *args: Any) -> None:
            pass

    handler = functools.partial(Quiet, directory=str(directory))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}/"
    finally:
        server.shutdown()
        server.server_close()
        thread.join(5)


@contextlib.contextmanager
def chromium() -> Iterator[Any]:
    """Headless Chromium driven by selenium, with a fresh profile and no background traffic."""
    os.environ.setdefault("SE_AVOID_STATS", "true")  # selenium-manager: no statistics sent
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    with tempfile.TemporaryDirectory() as profile:
        for flag in (
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            f"--user-data-dir={profile}",
        ):
            options.add_argument(flag)
        options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
        driver = webdriver.Chrome(options=options, service=Service(str(CHROMEDRIVER)))
        try:
            yield driver
        finally:
            driver.quit()


def loaded(driver: Any, url: str) -> tuple[dict[str, tuple[bool, int, int]], list[dict[str, Any]]]:
    """Open `url`; each image's (complete, naturalWidth, naturalHeight) by src, and the console's
    entries. The page is waited for until its load is complete (at most 10 s): `get` can return
    while it is still "interactive", a failed image's request not yet ended."""
    driver.get(url)
    deadline = time.monotonic() + 10.0
    while (
        driver.execute_script("return document.readyState") != "complete"
        and time.monotonic() < deadline
    ):
        time.sleep(0.05)
    ready, images = driver.execute_script(
        "return [document.readyState, Array.from(document.images).map("
        "i => [i.getAttribute('src'), i.complete, i.naturalWidth, i.naturalHeight])]"
    )
    assert ready == "complete", (url, ready)
    return {src: (c, w, h) for src, c, w, h in images}, driver.get_log("browser")


@pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is not installed")
def test_the_page_loads_in_headless_chromium(campaign_report: Path, tmp_path: Path) -> None:
    # served on 127.0.0.1: all ten images of the page loaded (naturalWidth > 0) and no console
    # error; the same page with one figure removed shows that image unloaded and a console error
    shutil.copytree(campaign_report, tmp_path / "good")
    shutil.copytree(campaign_report, tmp_path / "broken")
    (tmp_path / "broken" / "cost.png").unlink()
    with served(tmp_path) as url, chromium() as driver:
        images, log = loaded(driver, url + "good/index.html")
        broken, broken_log = loaded(driver, url + "broken/index.html")
    assert sorted(images) == sorted(FIGURES), images
    for src, (complete, width, height) in images.items():
        assert complete and width > 0 and height > 0, src
    assert [e for e in log if e.get("level") == "SEVERE"] == [], log
    assert broken["cost.png"][1] == 0 and broken["shell.png"][1] > 0, broken
    assert any(
        e.get("level") == "SEVERE" and "cost.png" in e.get("message", "") for e in broken_log
    ), broken_log
