"""The index of a storage root's reports, ``<storage>/reports/index.html``, and the bars of links
atop every page.

The index is built from what the reports folder holds, not from this run: every
``reports/<trip>/summary.json`` (a trip's cultivars, sites, dates, whether it was labelled, the
best model's figures) and the trend pages in ``reports/_trends/``. So it lists the trips that
earlier runs reported too, and every report run, full or detections-only, rewrites it. Every
link is relative (``<trip>/<cultivar>.html``, ``_trends/<cultivar>.html``, ``../index.html``)
and points at a file that exists, so ``reports/`` can be copied elsewhere whole.

A trip whose folder is there but whose frames are not (all its recordings re-ingested into other
trips, or removed) has no row: its figures are those of frames that are now another trip's, so
a row would show the same frames twice. The index names it under the table instead (`gone_trips`);
its files stay until ``peduncle report --trip <it>`` retires it (`fieldtrip.retire_trip`): a
report of another trip deletes nothing of it.
"""

from __future__ import annotations

import pyarrow.compute as pc

from ..datasets import FRAMES
from ..detectors import ALL_CULTIVARS
from ..splits import SPLITS, TEST
from ..storage import REPORTS, Storage
from .data import ALL_SPLITS, trip_order
from .tables import WITH_DEPTH
from .text import page_title

INDEX = "index.html"
# reports/_trends/<cultivar>.html: a trip's name is a slug, which never starts with "_", so no
# trip's folder can collide with it (nor with index.html: a slug has no ".")
TRENDS = "_trends"
TRIP_FILES = ("summary.json", "headline.csv")


def index_path(storage: Storage) -> str:
    return storage.path(REPORTS, INDEX)


def trends_folder(split: str = TEST) -> str:
    """The trend pages' folder: ``_trends`` for the test split (held-out figures), beside it
    ``_trends-<split>`` for another split's, so that a report of the training split never
    replaces the test split's pages (it once did, its figures unmarked: sweep 22, D2)."""
    return TRENDS if split == TEST else f"{TRENDS}-{split}"


def trend_path(storage: Storage, cultivar: str = "", split: str = TEST) -> str:
    """``reports/_trends[-<split>]/[<cultivar>.html]``."""
    where = [f"{cultivar}.html"] if cultivar else []
    return storage.path(REPORTS, trends_folder(split), *where)


def page_order(cultivars: list[str] | set[str]) -> list[str]:
    """Cultivars by name, the all-cultivars page last (as a trip's pages are written)."""
    return sorted(cultivars, key=lambda c: (c == ALL_CULTIVARS, c))


def _link(title: str, href: str | None) -> dict:
    return {"title": title, "href": href}  # href None: the page itself (shown, not linked)


def index_nav() -> list[dict]:
    """The bar atop the index: itself only (every other page is in its tables)."""
    return [_link("all trips", None)]


def trip_nav(pages: list[str], current: str, trend: bool, split: str = TEST) -> list[dict]:
    """The bar atop a trip's page: the index, the trip's pages, this cultivar's trend page of
    the page's split (a labelled trip's cultivars always have one)."""
    nav = [_link("all trips", f"../{INDEX}")]
    nav += [_link(page_title(p), None if p == current else f"{p}.html") for p in pages]
    if trend:
        href = f"../{trends_folder(split)}/{current}.html"
        nav.append(_link(f"trend: {page_title(current)}", href))
    return nav


def trend_nav(cultivars: list[str], current: str) -> list[dict]:
    """The bar atop a trend page: the index and every cultivar's trend page."""
    nav = [_link("all trips", f"../{INDEX}")]
    return nav + [
        _link(f"trend: {page_title(c)}", None if c == current else f"{c}.html") for c in cultivars
    ]


def _best(summary: dict) -> dict | None:
    """The best model's figures across cultivars, from a labelled trip's summary (a colour-only
    trip's: pixel F1, no filtered F1 or cut success; a summary from before the depth
    coverage was kept is taken as one with depth)."""
    page = summary.get("cultivars", {}).get(ALL_CULTIVARS, {})
    if "best_model" not in page:
        return None
    figures = page.get("models", {}).get(page["best_model"], {})
    keep = ("f1_filtered", "f1_filtered_ci95", "cut_success", "cut_success_ci95")
    keep += ("f1_pixel", "f1_pixel_ci95")
    return {
        "model": page["best_model"],
        # False: it learnt from some of them; None: unknown (the model is no longer stored)
        "held_out": None
        if page["best_model"] in summary.get("held_out_unknown_models", ())
        else page["best_model"] not in summary.get("not_held_out_models", ()),
        "depth": page.get("depth", {}).get("kind", WITH_DEPTH),
        **{k: figures.get(k) for k in keep},
    }


def gone_trips(storage: Storage, trips: list[str] | set[str] | dict) -> list[str]:
    """Of the reported `trips`, those without a frame in the storage any more, by name: their
    recordings moved to other trips or removed (what `fieldtrip.left_behind` finds trip by trip;
    here the frames dataset's trip column is read once). No frames dataset at all: nothing is
    known to be gone (a storage whose datasets were written without it), so none."""
    if not trips or not storage.keys(FRAMES):
        return []
    have = set(pc.unique(storage.read(FRAMES, columns=["trip"]).column("trip")).to_pylist())
    return sorted(t for t in trips if t not in have)


def trip_entries(storage: Storage, summaries: dict[str, dict]) -> list[dict]:
    """The index's rows, newest trip first (`trip_order`): dates, cultivars, sites,
    labelled or not, the best model's headline, and links to those of its files that exist."""
    out = []
    for trip in sorted(summaries, key=trip_order(storage), reverse=True):
        s = summaries[trip]
        pages = page_order(s.get("cultivars", {}))
        present = {i.base_name for i in storage.list_dir(storage.report_path(trip))}
        links = [_link(page_title(c), f"{trip}/{c}.html") for c in pages if f"{c}.html" in present]
        files = [_link(f, f"{trip}/{f}") for f in TRIP_FILES if f in present]
        out.append(
            {
                "trip": trip,
                # a report of another split than test (not held out) says so in its row
                "split": None if s.get("split", TEST) == TEST or "labelled" in s else s["split"],
                "dates": s.get("dates") or [],
                "labelled": s.get("labelled", True),  # only detections-only summaries say so
                "cultivars": [c for c in pages if c != ALL_CULTIVARS],
                "sites": s.get("sites"),  # None: reported before sites were recorded
                "pages": links,
                "files": files,
                "best": _best(s),
            }
        )
    return out


def trend_cultivars(storage: Storage, split: str = TEST) -> list[str]:
    """The cultivars with a trend page of `split` (all cultivars last)."""
    pages = storage.list_dir(trend_path(storage, split=split))
    return page_order(
        [i.base_name[: -len(".html")] for i in pages if i.base_name.endswith(".html")]
    )


def trend_entries(storage: Storage) -> list[dict]:
    """The index's links to the trend pages: the test split's, then any other split's, said
    as not held out."""
    out = []
    for split in (TEST, *(s for s in (*SPLITS, ALL_SPLITS) if s != TEST)):
        what = "" if split == TEST else f" ({split} split)"
        out += [
            _link(page_title(c) + what, f"{trends_folder(split)}/{c}.html")
            for c in trend_cultivars(storage, split)
        ]
    return out
