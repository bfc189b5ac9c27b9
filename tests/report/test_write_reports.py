"""The report step end to end (`peduncle.report.write_reports`): the files, their sections, the
summary, byte-identical reruns, a first trip, and a real browser's rendering."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import cv2
import pytest

from peduncle.report import write_reports

from .factory import CFG, PREVIOUS, TRIP

SECTIONS = [
    "summary",
    "estimates",
    "sites",
    "figures",
    "pr",
    "size",
    "examples",
    "filter",
    "poses",
    "versions",
]


def test_files_and_sections(store, reports):
    out = Path(store.base) / "reports" / TRIP
    assert [Path(p).name for p in reports.html] == ["ducati.html", "mercuno.html", "all.html"]
    assert sorted(os.listdir(out)) == sorted(
        ["ducati.html", "mercuno.html", "all.html", "summary.json", "headline.csv"]
    )  # no temporary files left behind
    for path in reports.html:
        html = Path(path).read_text()
        where = [html.index(f'<section id="{s}">') for s in SECTIONS]
        assert where == sorted(where), "sections out of order"
        assert "data:image/png;base64," in html
        for external in ("http://", "https://", "<link", "<script"):
            assert external not in html  # self-contained; and the hostile name is escaped
        assert html.count('<div class="example">') == CFG.evaluation.examples
        assert "miniinception-all-74f" in html and "0.631" in html  # ours beside the study's
    ducati = Path(reports.html[0]).read_text()
    assert f"Storage root: <code>{Path(store.base).resolve()}</code>" in ducati  # absolute
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in ducati
    assert "Since the previous trip (2026-02-01)" in ducati
    assert "0.27 → 0.35" in ducati  # pfh-svm-all's filtered F1 (validation threshold), trip to trip
    assert "found 8 of the 9 visible fruit" in ducati  # the pepper detector's own row
    assert "reaches F1 0.200 (a cue)" in ducati  # the best single-cue rule of sim-hardness
    assert "succeeds" in ducati and "fails" in ducati  # examples mix successes and failures
    assert "straight above the top of the pepper" in ducati
    size = ducati[ducati.index('id="size"') : ducati.index('id="examples"')]
    assert "<td>41</td>" in size and "<td>74</td>" in size and "<img" in size


def test_summary_json(store, reports):
    summary = json.loads(Path(reports.summary_json).read_text())
    assert summary["trip"] == TRIP and summary["previous_trip"] == PREVIOUS
    assert summary["storage"] == str(Path(store.base).resolve())
    assert set(summary["cultivars"]) == {"ducati", "mercuno", "all"}
    duc = summary["cultivars"]["ducati"]
    assert duc["best_model"] == "miniinception-all-74f"
    m = duc["models"]["miniinception-all-74f"]
    assert m["filtered_best_f1"] == pytest.approx(0.71)
    assert m["raw_best_f1"] == pytest.approx(0.355)
    assert m["pose_cut_success_rate"] == pytest.approx(0.75)
    assert m["heuristic_cut_success_rate"] == pytest.approx(0.25)
    assert m["points_per_s"] == pytest.approx(12345.0) and m["train_frames"] == 74
    assert duc["since_previous"]["pfh-svm-all"]["filtered_best_f1"] == pytest.approx(0.32)
    # figures at the validation thresholds, with intervals; the grid's best as the oracle bound
    for m in duc["models"].values():
        assert {"f1_raw", "f1_filtered", "cut_success", "oracle_f1_filtered"} <= set(m)
        lo, hi = m["f1_raw_ci95"]
        assert lo <= m["f1_raw"] <= hi
    pair = duc["comparisons"]["miniinception-all-41f vs pfh-svm-all"]["f1_raw"]
    assert pair["verdict"] and len(pair["ci95"]) == 2


def test_rerun_is_byte_identical(store, reports):
    paths = [*reports.html, reports.summary_json, reports.csv]
    before = [Path(p).read_bytes() for p in paths]
    stale = Path(reports.summary_json).parent / "gone-cultivar.html"
    stale.write_text("a page from an earlier evaluation")
    again = write_reports(store, CFG, TRIP)
    assert again == reports
    assert [Path(p).read_bytes() for p in paths] == before
    assert not stale.exists()


def test_first_trip_without_size_variants(store):
    paths = write_reports(store, CFG, PREVIOUS)
    html = Path(paths.html[-1]).read_text()
    assert "This is the first trip with results" in html
    assert "No training-set size variants" in html
    assert "No example frames" in html  # no detections were kept for that trip


def _chromium() -> str | None:
    for name in ("/usr/bin/chromium", shutil.which("chromium"), shutil.which("chromium-browser")):
        if name and os.access(name, os.X_OK):
            return name
    return None


PAGES = {  # page: (its path among the ReportPaths, window height, least screenshot bytes)
    "trip": (lambda paths: paths.html[0], 3000, 50_000),
    "index": (lambda paths: paths.index, 1000, 20_000),
    "trend": (lambda paths: paths.trends[0], 3000, 50_000),
}


@pytest.mark.skipif(
    _chromium() is None, reason="no chromium on this machine: browser check skipped"
)
@pytest.mark.parametrize("page", PAGES)
def test_renders_in_a_browser(reports, tmp_path, page):
    path, height, least = PAGES[page]
    shot = tmp_path / f"{page}.png"
    subprocess.run(
        [
            _chromium(),
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--hide-scrollbars",
            f"--user-data-dir={tmp_path / 'profile'}",
            f"--screenshot={shot}",
            f"--window-size=1280,{height}",
            Path(path(reports)).as_uri(),
        ],
        check=True,
        capture_output=True,
        timeout=60,
    )
    assert shot.stat().st_size > least
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[:2] == (height, 1280)
    assert float(img.std()) > 10.0  # not blank: text, tables and plots drawn
