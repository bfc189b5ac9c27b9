"""The index of a storage's reports and the links between pages (`peduncle.report.index`):
every reported trip and page listed, relative links that resolve (in a copy too), rewritten by
every report run, the same bytes on a rerun."""

from __future__ import annotations

import shutil
from pathlib import Path

from peduncle.report import write_reports, write_unlabelled_reports

from .factory import CFG, LATER, PREVIOUS, TRIP, UNLABELLED, _key, make_storage, write_frames
from .links import broken_links, hrefs


def _reports(storage) -> Path:
    return Path(storage.base) / "reports"


def _row(html: str, trip: str) -> str:
    """The index's table row of a trip."""
    start = html.index(f'<td class="l">{trip}</td>')
    return html[start : html.index("</tr>", start)]


def test_index_lists_every_reported_trip_and_page(trips):
    storage, paths = trips
    index = Path(paths[UNLABELLED].index)
    assert index == _reports(storage) / "index.html"
    html = index.read_text()
    # newest first; the trip evaluated but never reported has no row
    where = [html.index(f'<td class="l">{t}</td>') for t in (UNLABELLED, LATER, TRIP)]
    assert where == sorted(where) and f'<td class="l">{PREVIOUS}</td>' not in html
    links = set(hrefs(index))
    for trip in (TRIP, LATER, UNLABELLED):
        assert {f"{trip}/{c}.html" for c in ("ducati", "mercuno", "all")} <= links
        assert f"{trip}/summary.json" in links
        row = _row(html, trip)
        assert "ducati, mercuno" in row and "north, south" in row
    assert {f"{t}/headline.csv" for t in (TRIP, LATER)} <= links
    assert f"{UNLABELLED}/headline.csv" not in links  # a detections-only trip has none
    assert "not yet: detections only" in _row(html, UNLABELLED)
    assert "not yet" not in _row(html, LATER)
    assert _row(html, TRIP).count(f'<td class="l">{TRIP}</td>') == 2  # its frames name the date
    assert '<td class="l">–</td>' in _row(html, LATER)  # its frames name no date
    assert "miniinception-all-74f" in _row(html, LATER)  # the best model, with an interval
    assert {f"_trends/{c}.html" for c in ("ducati", "mercuno", "all")} <= links
    assert f"Storage root: <code>{Path(storage.base).resolve()}</code>" in html


def test_every_link_resolves_in_a_copy_of_the_reports(trips, tmp_path):
    storage, _ = trips
    copy = tmp_path / "elsewhere" / "reports"
    shutil.copytree(_reports(storage), copy)
    pages = sorted(copy.rglob("*.html"))
    assert len(pages) == 1 + 3 + 3 * 3  # the index, three trend pages, three trips' pages
    for page in pages:
        assert hrefs(page), f"{page} links nowhere"
        assert broken_links(page, copy) == [], page


def test_trip_pages_link_to_each_other(trips):
    storage, paths = trips
    ducati, mercuno, all_ = (Path(p) for p in paths[LATER].html)
    nav = hrefs(ducati)[:4]
    assert nav == ["../index.html", "mercuno.html", "all.html", "../_trends/ducati.html"]
    assert "<strong>ducati</strong>" in ducati.read_text()  # itself: shown, not linked
    assert hrefs(all_)[:4] == [
        "../index.html",
        "ducati.html",
        "mercuno.html",
        "../_trends/all.html",
    ]
    assert "../index.html" in hrefs(mercuno)
    # a detections-only trip has no trend of its own to link to
    unlabelled = Path(paths[UNLABELLED].html[0])
    assert hrefs(unlabelled)[:3] == ["../index.html", "mercuno.html", "all.html"]


def test_every_run_rewrites_the_index(trips):
    storage, paths = trips
    index = Path(paths[LATER].index)
    before = index.read_bytes()
    index.unlink()
    again = write_unlabelled_reports(storage, UNLABELLED)  # a detections-only run
    assert again == paths[UNLABELLED] and index.read_bytes() == before
    assert [Path(p).name for p in again.trends] == ["ducati.html", "mercuno.html", "all.html"]
    index.unlink()
    assert write_reports(storage, CFG, LATER) == paths[LATER]
    assert index.read_bytes() == before


def test_rerun_is_byte_identical(trips):
    storage, paths = trips
    files = sorted(p for p in _reports(storage).rglob("*") if p.is_file())
    before = {p: p.read_bytes() for p in files}
    for trip in (TRIP, LATER):
        write_reports(storage, CFG, trip)
    write_unlabelled_reports(storage, UNLABELLED)
    assert sorted(p for p in _reports(storage).rglob("*") if p.is_file()) == files
    assert {p: p.read_bytes() for p in files} == before
    for page in (paths[LATER].index, *paths[LATER].trends):
        html = Path(page).read_text()
        for external in ("http://", "https://", "<link", "<script"):
            assert external not in html  # self-contained


def test_on_a_url_root():
    storage = make_storage("memory://bucket/report-index")
    paths = write_reports(storage, CFG, TRIP)
    root = "memory://bucket/report-index"
    assert paths.index == f"{root}/reports/index.html"
    assert paths.trends[0] == f"{root}/reports/_trends/ducati.html"
    html = storage.read_bytes(storage.fs_path(paths.index)).decode()
    assert f'<td class="l">{TRIP}</td>' in html and f"{TRIP}/ducati.html" in html
    assert f"Storage root: <code>{root}</code>" in html  # the URL, as given
    assert "_trends/all.html" in html


def test_a_trip_whose_frames_moved_elsewhere_is_named_not_listed(tmp_path):
    """Sweep 14, V6: a trip whose recordings were all re-ingested under another trip kept its
    row, the same figures as two trips; now it is named under the table, its files kept (only
    `report --trip` of that trip retires it). No frames dataset at all: every trip listed."""
    storage = make_storage(tmp_path / "root")
    write_reports(storage, CFG, LATER)  # no frames dataset: nothing known to be gone
    html = (_reports(storage) / "index.html").read_text()
    assert f'<td class="l">{LATER}</td>' in html and 'id="gone"' not in html
    write_frames(storage, TRIP, TRIP)
    moved = _key("f", LATER)
    write_frames(storage, LATER, None, moved)
    write_reports(storage, CFG, LATER)
    write_frames(storage, "moved", None, moved)  # the same part, ingested again under "moved"
    write_reports(storage, CFG, TRIP)  # a report of another trip rewrites the index
    html = (_reports(storage) / "index.html").read_text()
    assert f'<td class="l">{TRIP}</td>' in html
    assert f'<td class="l">{LATER}</td>' not in html and f"{LATER}/all.html" not in html
    assert "1 trip(s) with a report" in html
    note = html[html.index('id="gone"') : html.index("</p>", html.index('id="gone"'))]
    assert "no recordings any more" in note and f"{LATER} —" in note
    assert f"<code>peduncle report --trip {LATER}</code>" in note
    assert (_reports(storage) / LATER / "all.html").is_file()  # deleted by its own report only
    assert (_reports(storage) / LATER / "summary.json").is_file()
