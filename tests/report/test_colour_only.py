"""The report of colour-only RoIs (images without depth: pixel-wise figures only) and of mixed
pages (some RoIs with depth, some without): what cannot be measured said once at the top, pixel
F1 with its interval in place of point F1, no filter or pose tables of zeros, the pixel-wise PR
curve, and the index and trend pages."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import pytest

from peduncle.report import plots, write_reports
from peduncle.report.tables import (
    COLOUR_ONLY,
    MIXED,
    WITH_DEPTH,
    comparison_lines,
    depth_coverage,
    loss_table,
)
from peduncle.report.text import summary_sentences

from . import test_write_reports as pages
from .colour_only import (
    COLOUR_TRIP,
    CULTIVAR,
    MIXED_TRIP,
    PIXEL_MODELS,
    write_colour_only_trip,
    write_mixed_trip,
)
from .factory import CFG, LATER, TRIP, make_storage

INTERVAL = r"\[\d\.\d{3}, \d\.\d{3}\]"


@pytest.fixture(scope="module")
def colour(tmp_path_factory):
    """The factory's storage (trips with depth) and a colour-only trip and a mixed one, each
    reported after the factory's trips."""
    storage = make_storage(tmp_path_factory.mktemp("colour-only-storage"))
    write_colour_only_trip(storage)
    write_mixed_trip(storage)
    paths = {t: write_reports(storage, CFG, t) for t in (TRIP, LATER, MIXED_TRIP, COLOUR_TRIP)}
    return storage, paths


def _section(html: str, name: str) -> str:
    start = html.index(f'<section id="{name}"')
    return html[start : html.index("</section>", start)]


def _page(paths, cultivar: str = "all") -> str:
    return next(Path(p).read_text() for p in paths.html if Path(p).name == f"{cultivar}.html")


def test_colour_only_page_says_what_cannot_be_measured(colour):
    _, paths = colour
    for cultivar in (CULTIVAR, "all"):
        html = _page(paths[COLOUR_TRIP], cultivar)
        where = [html.index(f'<section id="{s}">') for s in pages.SECTIONS]
        assert where == sorted(where)
        top = _section(html, "colour-only")
        assert html.index('id="colour-only"') < html.index('<section id="summary">')
        assert "Colour-only: what cannot be measured without depth" in top
        for missing in ("5-step 3D filter", "3D cutting pose", "cut success", "PFH-SVM"):
            assert missing in top
        assert "pixel-wise segmentation" in top and "are <b>false negatives</b>" in top
        assert "0.000 [0.000, 0.000]" not in html  # no point F1 of nothing
        assert "<th>F1 raw</th>" not in _section(html, "estimates")
        # the sections that need depth: one line each, no table of zeros
        for name in ("filter", "poses"):
            section = _section(html, name)
            assert "<table>" not in section and 'href="#colour-only"' in section
        assert "points scored" not in html and "inside 3D box" not in html


def test_colour_only_figures_are_pixel_f1_with_intervals(colour):
    _, paths = colour
    html = _page(paths[COLOUR_TRIP])
    estimates = _section(html, "estimates")
    assert "pixel F1 (colour-only RoIs)" in estimates
    assert len(re.findall(rf"<td>\d\.\d{{3}} {INTERVAL}</td>", estimates)) == len(PIXEL_MODELS)
    # paired comparisons on the figure that exists: pixel F1 alone
    assert "pixel F1 (colour-only RoIs): difference" in estimates
    assert "F1 raw: difference" not in estimates and "cut success: difference" not in estimates
    sites = _section(html, "sites")
    assert re.search(rf"<td>\d\.\d{{3}} {INTERVAL}</td>", sites) and "F1 filtered" not in sites
    assert "Pixel-wise precision-recall curves" in _section(html, "pr")
    assert "pixels marked peduncle" in _section(html, "examples")
    summary = " ".join(re.findall(r"<p>(.*?)</p>", _section(html, "summary")))
    assert "colour images without depth" in summary and "pixel-wise F1" in summary
    for claim in ("located a peduncle", "a cut at the place", "cut point lies", "after filtering"):
        assert claim not in summary


def test_colour_only_summary_json_and_csv(colour):
    _, paths = colour
    summary = json.loads(Path(paths[COLOUR_TRIP].summary_json).read_text())
    page = summary["cultivars"]["all"]
    assert page["depth"]["kind"] == COLOUR_ONLY and page["depth"]["rois_without_depth"] == 6
    for model in PIXEL_MODELS:
        m = page["models"][model]
        lo, hi = m["f1_pixel_ci95"]
        assert lo <= m["f1_pixel"] <= hi and lo < hi
        assert m["f1_pixel"] == pytest.approx(m["pixel_f1_at_operating"])
        assert m["pixel_precision_at_operating"] is not None and m["oracle_f1_pixel"] is not None
        assert m["f1_raw"] is None and m["f1_filtered"] is None and m["cut_success"] is None
        assert m["point_rois"] == 0 and m["pixel_rois"] == 6
        assert m["points_per_s"] is None  # no point scored: no throughput, not 0
    (pair,) = page["comparisons"].values()
    assert set(pair) == {"f1_pixel"}
    assert set(page["by_site"]["north"]["models"]["colour-only-all"]) >= {"f1_pixel_ci95"}
    with open(paths[COLOUR_TRIP].csv, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["pixel_rois"] for r in rows} == {"6"}
    assert all(re.fullmatch(r"\d\.\d{3}", r["pixel_f1_at_operating"]) for r in rows)
    assert (
        {r["filtered_f1_at_operating"] for r in rows} == {r["points_per_s"] for r in rows} == {""}
    )


def test_mixed_page_shows_both_and_counts_the_filter_over_rois_with_depth(colour):
    _, paths = colour
    html = _page(paths[MIXED_TRIP], "ducati")
    top = _section(html, "colour-only")
    assert "6 of the 10 regions of interest on this page have no depth" in top
    assert "3 of them target fruit" in top
    estimates = _section(html, "estimates")
    assert "<th>F1 raw</th>" in estimates and "pixel F1 (colour-only RoIs)" in estimates
    assert "<th>cut success</th>" in estimates
    # the point detector scored no colour-only RoI: its pixel F1 is not there ("–")
    svm = re.search(r"<tr><td class=\"l\">PFH-SVM — pfh-svm-all</td>.*?</tr>", estimates)[0]
    assert len(re.findall(INTERVAL, svm)) == 2 and "<td>– </td>" in svm
    assert "points scored" in _section(html, "filter")
    assert "6 colour-only regions have no points" in _section(html, "filter")
    assert "<table>" in _section(html, "poses")
    assert "have no depth (colour-only)" in " ".join(re.findall(r"<p>(.*?)</p>", html))
    summary = json.loads(Path(paths[MIXED_TRIP].summary_json).read_text())
    assert summary["cultivars"]["ducati"]["depth"]["kind"] == MIXED
    assert summary["cultivars"]["mercuno"]["depth"]["kind"] == WITH_DEPTH
    assert 'id="colour-only"' not in _page(paths[MIXED_TRIP], "mercuno")  # all with depth


def test_index_and_trends_with_colour_only_trips(colour):
    _, paths = colour
    index = Path(paths[COLOUR_TRIP].index).read_text()
    start = index.index(f'<td class="l">{COLOUR_TRIP}</td>')
    row = index[start : index.index("</tr>", start)]
    assert "yes (colour-only)" in row and re.search(rf"\d\.\d{{3}} {INTERVAL} pixel", row)
    start = index.index(f'<td class="l">{MIXED_TRIP}</td>')
    assert "some RoIs colour-only" in index[start : index.index("</tr>", start)]
    trends = {Path(p).name: Path(p).read_text() for p in paths[COLOUR_TRIP].trends}
    assert f"{CULTIVAR}.html" in trends
    mine = trends[f"{CULTIVAR}.html"]
    assert "pixel F1 (colour-only RoIs)" in mine and "<th>F1 filtered</th>" not in mine
    assert re.search(rf"\d\.\d{{3}} {INTERVAL}", mine)  # the trip's own report's interval
    # all cultivars: trips with depth and the colour-only one on one model's trend
    start = trends["all.html"].index('<section id="model-miniinception-all-74f">')
    section = trends["all.html"][start:]
    assert "<th>F1 filtered</th>" in section and "pixel F1 (colour-only RoIs)" in section


def test_depth_coverage():
    det = {"cultivar": "c", "recording": "r", "stamp_ns": 1, "is_target": True}
    point = {**det, "pepper_index": 0, "n_points": 10, "raw_tp": [1], "filtered_tp": [1]}
    pixel = {**det, "pepper_index": 1, "n_points": 0, "raw_tp": [1], "filtered_tp": None}
    assert depth_coverage([point], [])["kind"] == WITH_DEPTH
    only = depth_coverage([pixel, {**pixel, "model": "other"}], [])  # two models, one RoI
    assert only["kind"] == COLOUR_ONLY and only["colour_only"] and not only["points"]
    assert (only["rois_without_depth"], only["targets_without_depth"]) == (1, 1)
    mixed = depth_coverage([point, pixel], [])
    assert mixed["kind"] == MIXED and mixed["points"] and mixed["pixels"]
    # no detections kept: the metrics' counts decide
    assert depth_coverage([], [{"point_rois": 0, "pixel_rois": 4}])["kind"] == COLOUR_ONLY
    assert depth_coverage([], [{"point_rois": 2, "pixel_rois": 0}])["kind"] == WITH_DEPTH


def test_no_filter_table_of_zeros_and_pixel_comparisons_named():
    dets = [{"model": "m", "n_points": 0, "survivors": {}}]
    assert loss_table(dets, [{"model": "m"}]) == []
    (line,) = comparison_lines({"a vs b": {"f1_pixel": {"difference": 0.1, "ci95": [0, 1]}}})
    assert line["figure"] == "pixel F1 (colour-only RoIs)"


def test_colour_only_summary_sentences():
    m = {
        "model": "miniinception-all",
        "model_kind": "miniinception",
        "frames": 1,
        "fruit_seen": 14,
        "targets": 1,
        "peduncles_found": 0,
        "pixel_f1_at_operating": 0.25,
        "pixel_best_f1": 0.3,
        "pixel_precision_at_operating": 0.2,
        "pixel_recall_at_operating": 0.33,
    }
    out, _ = summary_sentences("all", TRIP, "test", [m], None, [], {"kind": COLOUR_ONLY})
    text = " ".join(out)
    assert "1 colour image without depth" in text and "pixel-wise F1" in text and "0.25" in text
    assert "no model has validation figures" in text  # it was not chosen on validation
    assert "peduncle (the stalk to cut) on" not in text and "succeed" not in text
    out, _ = summary_sentences(
        "all", TRIP, "test", [{**m, "pixel_f1_at_operating": None}], None, [], {"kind": COLOUR_ONLY}
    )
    assert any("undefined" in s for s in out)


def test_pr_plot_draws_the_pixel_curve():
    base = {"model": "m", "model_kind": "miniinception"}
    for stage in ("raw", "filtered", "pixel"):
        base.update({f"{stage}_{k}": None for k in ("precision", "recall", "f1", "best_f1")})
    curve = {
        "pixel_precision": [0.1, 0.5, 1.0],
        "pixel_recall": [1.0, 0.6, 0.0],
        "pixel_f1": [0.18, 0.55, 0.0],
        "pixel_best_f1": 0.55,
    }
    with plots.pinned_style():
        empty, drawn = plots.pr_plot([base]), plots.pr_plot([{**base, **curve}])
        # nothing labelled peduncle: precision without recall, no curve (and no error)
        nothing = plots.pr_plot([{**base, "pixel_precision": [0.0, 0.0, 1.0]}])
    assert empty != drawn and nothing == empty


@pytest.mark.skipif(
    pages._chromium() is None, reason="no chromium on this machine: browser check skipped"
)
@pytest.mark.parametrize("page", pages.PAGES)
def test_colour_only_pages_render_in_a_browser(colour, tmp_path, page):
    _, paths = colour
    assert pages.PAGES["trip"][0](paths[COLOUR_TRIP]).endswith(f"{CULTIVAR}.html")
    pages.test_renders_in_a_browser(paths[COLOUR_TRIP], tmp_path, page)


def test_rerun_is_byte_identical(colour):
    storage, paths = colour
    files = [*paths[COLOUR_TRIP].html, paths[COLOUR_TRIP].summary_json, paths[COLOUR_TRIP].csv]
    before = [Path(p).read_bytes() for p in files]
    assert write_reports(storage, CFG, COLOUR_TRIP) == paths[COLOUR_TRIP]
    assert [Path(p).read_bytes() for p in files] == before
