"""The trend pages (`peduncle.report.trends`): each model's headline figures over every trip of
the metrics, in date order, with the intervals of the trips' own reports."""

from __future__ import annotations

import re
from pathlib import Path

from peduncle.report import plots
from peduncle.report.data import reported_trips
from peduncle.report.trends import trend_rows

from .factory import LATER, PREVIOUS, TRIP, UNLABELLED

INTERVAL = re.compile(r"\[\d\.\d{3}, \d\.\d{3}\]")


def _section(html: str, model: str) -> str:
    start = html.index(f'<section id="model-{model}">')
    return html[start : html.index("</section>", start)]


def _rows(section: str) -> list[str]:
    return section.split("<tbody>", 1)[1].split("</tbody>", 1)[0].split("<tr>")[1:]


def test_trend_page_shows_every_trip_in_date_order_with_intervals(trips):
    storage, paths = trips
    pages = {Path(p).name: Path(p) for p in paths[LATER].trends}
    assert list(pages) == ["ducati.html", "mercuno.html", "all.html"]
    html = pages["ducati.html"].read_text()
    mini = _rows(_section(html, "miniinception-all-74f"))
    assert [r.split("</td>", 1)[0] for r in mini] == [
        f'<td class="l"><a href="../{t}/ducati.html">{t}</a>' for t in (TRIP, LATER)
    ]
    for row in mini:  # both reported: F1 raw and filtered with the interval of their report
        assert len(INTERVAL.findall(row)) == 2 and re.search(r"\d+% \[\d+-\d+%\]", row)
    assert "0.660" in mini[0] and "0.731" in mini[1]  # filtered F1 at operating, from metrics
    # evaluated but never reported: on the trend, first, without interval or link
    svm = _rows(_section(html, "pfh-svm-all"))
    assert [re.search(r"\d{4}-\d{2}-\d{2}", r).group() for r in svm] == [PREVIOUS, TRIP, LATER]
    assert "<a " not in svm[0] and not INTERVAL.search(svm[0]) and "0.270" in svm[0]
    assert html.count("<img") == 3  # a plot per model
    assert UNLABELLED not in html  # no metrics: not on any trend


def test_an_interval_of_another_model_version_is_left_out(trips):
    storage, _ = trips
    summaries = reported_trips(storage)
    models = summaries[TRIP]["cultivars"]["ducati"]["models"]
    models["pfh-svm-all"]["model_version"] = "v-retrained"  # reported before a retraining
    rows = {r["trip"]: r for r in trend_rows(storage, "test", summaries)["ducati"]["pfh-svm-all"]}
    assert rows[TRIP]["filtered_f1_at_operating_ci95"] is None
    assert rows[LATER]["filtered_f1_at_operating_ci95"] is not None
    assert rows[TRIP]["report"] == f"../{TRIP}/ducati.html"  # still its page
    assert trend_rows(storage, "validation", summaries) == {}  # no metrics of that split


def test_trend_plot_is_deterministic(trips):
    storage, _ = trips
    rows = trend_rows(storage, "test", reported_trips(storage))["all"]["pfh-svm-all"]
    with plots.pinned_style():
        first, again = plots.trend_plot(rows), plots.trend_plot(rows)
        one_trip = plots.trend_plot(rows[:1])
    assert first == again and first.startswith("data:image/png;base64,")
    assert one_trip != first


def test_a_row_pooling_two_versions_names_both(trips):
    # sweep 11: the trend page labelled a row pooling two versions (after `run
    # reprocess-cultivar`) with one, as summary.json once did
    storage, _ = trips
    summaries = reported_trips(storage)
    entry = summaries[TRIP]["cultivars"]["all"]["models"]["pfh-svm-all"]
    entry["mixed_versions"] = {entry["model_version"]: ["ducati"], "v-newer": ["mercuno"]}
    rows = {r["trip"]: r for r in trend_rows(storage, "test", summaries)["all"]["pfh-svm-all"]}
    assert rows[TRIP]["model_version"] == f"{entry['model_version']}: ducati; v-newer: mercuno"
    assert rows[TRIP]["filtered_f1_at_operating_ci95"] is not None  # still its report's
    assert rows[LATER]["model_version"] == entry["model_version"]
