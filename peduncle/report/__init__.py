"""Reports for agronomists: per trip, one self-contained HTML page per cultivar and one across
cultivars, a machine-readable ``summary.json`` and a ``headline.csv``; per storage root, an index
of every reported trip (``reports/index.html``) and a trend page per cultivar over every trip
(``reports/_trends/<cultivar>.html``). A colour-only page (RoIs without depth, from images) says
what cannot be measured without depth and shows the pixel-wise figures in place of the
point-wise ones (`tables.depth_coverage`).

Everything comes from the datasets (``metrics``, ``pose_errors``, ``detections``, ``rois``,
``points``) of one storage root, on the held-out split (``evaluation.split``). Files go to
``<storage>/reports/<trip>/`` and are byte-identical for the same datasets (no timestamps; plots
are PNG with fixed metadata; example frames are chosen without randomness), so rerunning a flow
rewrites the same bytes. Each file is written whole or not at all (`Storage.write_bytes`).

The parts: `data` reads the trip's results, `text` words them, `tables` lays out the tables
(the breakdown by site too) and ``headline.csv``, `plots` draws the figures, `examples` picks and
draws example frames, `trends` gathers each model's figures over trips, `index` lists what the
reports folder holds and makes the bars of links between the pages; the pages themselves are
``templates/*.html.j2``. Every report run, full or detections-only, rewrites the index (and a full
one every trend page), so callers need nothing more than `write_reports` or
`write_unlabelled_reports`.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import jinja2
import pyarrow.compute as pc
import pyarrow.fs as pafs

from .. import artefacts, evaluation
from ..config import PipelineConfig
from ..datasets import DETECTIONS, ROIS
from ..detectors import ALL_CULTIVARS, display_name
from ..hashing import rows_sha256
from ..method import PUBLISHED
from ..names import listed
from ..schema import SchemaError
from ..storage import DatasetError, Storage, check_partition_value
from ..training_data import data_changed, learnt_from
from . import index, plots, tables, text, trends
from .data import (
    ALL_SPLITS,
    ReportError,
    clean,
    frame_detections,
    pose_errors,
    previous_trip,
    read_hardness,
    reported_trips,
    require,
    root_location,
    split_frames,
    survivors,
    trip_dates,
    trip_metrics,
    trip_rois,
)
from .examples import example_frames
from .tables import HEADLINE_COLUMNS

__all__ = [
    "HEADLINE_COLUMNS",
    "ReportError",
    "ReportPaths",
    "is_unlabelled",
    "remove_reports",
    "write_reports",
    "write_unlabelled_reports",
]


@dataclass(frozen=True)
class ReportPaths:
    """Where the files went, as `Storage.location` names them (a URL on a URL root)."""

    html: list[str]  # one per cultivar, then all.html
    summary_json: str
    csv: str
    index: str = ""  # reports/index.html: every reported trip, every trend page
    trends: list[str] = field(default_factory=list)  # reports/_trends/<cultivar>.html
    # why the figures do not describe the trip's data as it is now (`stale_figures`)
    warnings: list[str] = field(default_factory=list)


def write_reports(storage: Storage, cfg: PipelineConfig, trip: str) -> ReportPaths:
    """Write the trip's reports under `<storage>/reports/<trip>/`: `<cultivar>.html` per
    cultivar, `all.html`, `summary.json`, `headline.csv`. Raises ReportError when the trip has
    no metrics or a dataset is missing or damaged."""
    try:
        trip = check_partition_value("trip", trip)
    except ValueError as exc:
        raise ReportError(f"report: bad trip name ({exc})") from exc
    try:
        return _write_reports(storage, cfg, trip)
    except (DatasetError, SchemaError, OSError) as exc:
        raise ReportError(f"report for trip {trip!r} in {storage.root}: {exc}") from exc


def _environment() -> jinja2.Environment:
    env = jinja2.Environment(
        loader=jinja2.PackageLoader(__name__),  # templates/
        autoescape=True,  # cultivar, trip, recording and model names are untrusted text
        undefined=jinja2.StrictUndefined,
        keep_trailing_newline=True,
        trim_blocks=True,
        lstrip_blocks=True,
    )
    env.filters.update(
        num=text.num,
        pct=text.pct,
        interval=text.interval,
        thousands=text.thousands,
        kind=display_name,
        split_note=text.split_note,
    )
    return env


def _drop_stale(storage: Storage, directory: str, keep: list[str]) -> None:
    """Delete the pages in `directory` this run did not write (cultivars no longer in the
    metrics), so the folder holds exactly what it wrote (a rerun after re-evaluation then
    matches a fresh run)."""
    for info in storage.list_dir(directory):
        if info.base_name.endswith(".html") and info.path not in keep:
            storage.delete_file(info.path)


def _on_page(row: dict, cultivar: str) -> bool:
    """Whether a row belongs to a cultivar's page (every row belongs to the all-cultivars one)."""
    return cultivar == ALL_CULTIVARS or row["cultivar"] == cultivar


def _estimates(
    cfg: PipelineConfig,
    models: list[dict],
    counts: list[dict],
    errors: list[dict],
    keep: Callable[[dict], bool],
) -> tuple[dict[str, dict], dict[str, dict]]:
    """`evaluation.estimates` of each model over the detections and pose errors `keep` takes
    (a page's, or one site's of a page)."""
    return evaluation.estimates(
        {
            m["model"]: (
                [d for d in counts if d["model"] == m["model"] and keep(d)],
                [e for e in errors if e["model"] == m["model"] and keep(e)],
            )
            for m in models
        },
        cfg,
        {m["model"]: m.get("filtered_operating_threshold") for m in models},
    )


def _by_site(
    cfg: PipelineConfig,
    cultivar: str,
    models: list[dict],
    held_out: list[dict],
    no_roi: list[dict],
    counts: list[dict],
    errors: list[dict],
) -> list[dict]:
    """A page's breakdown by site (`tables.site_rows`): each site's figures worked out as the
    page's own are, over that site's frames only, those without a RoI (`no_roi`: their missed
    targets' false negatives and failed cuts) among them."""
    sites = tables.site_of(held_out, no_roi)
    rows = tables.site_counts(held_out, cultivar, no_roi, errors)
    figures = {
        r["site"]: _estimates(
            cfg,
            models,
            counts,
            errors,
            lambda d, site=r["site"]: _on_page(d, cultivar) and tables.frame_site(d, sites) == site,
        )[0]
        for r in rows
    }
    return tables.site_rows(rows, figures, models)


def _write_trends(
    storage: Storage, split: str, summaries: dict[str, dict], scored_with: str | None = None
) -> list[str]:
    """Every trend page (`trends`): one per cultivar in the metrics, all cultivars last; the
    pages of cultivars gone from the metrics are removed. `scored_with`: `trends.trend_rows`."""
    by_cultivar = trends.trend_rows(storage, split, summaries, scored_with)
    cultivars = index.page_order(by_cultivar)
    template = _environment().get_template("trend.html.j2")
    paths = []
    with plots.pinned_style():
        for cultivar in cultivars:
            sections = [
                {**s, "plot": plots.trend_plot(s["rows"])}
                for s in trends.sections(by_cultivar[cultivar])
            ]
            ctx = {
                "title": text.page_title(cultivar),
                "split": split,
                "trips": sorted({r["trip"] for s in sections for r in s["rows"]}),
                "sections": sections,
                "nav": index.trend_nav(cultivars, cultivar),
                "storage_root": root_location(storage),
            }
            path = index.trend_path(storage, cultivar, split)
            storage.write_bytes(path, template.render(**ctx).encode())
            paths.append(path)
    _drop_stale(storage, index.trend_path(storage, split=split), paths)
    return paths


def _write_index(storage: Storage) -> str:
    """``reports/index.html`` from what the reports folder now holds (`index`), less the trips
    with a report but no frames any more: named under the table, not listed (`index.gone_trips`)."""
    summaries = reported_trips(storage)
    gone = index.gone_trips(storage, summaries)
    ctx = {
        "nav": index.index_nav(),
        "trips": index.trip_entries(storage, {t: s for t, s in summaries.items() if t not in gone}),
        "gone": gone,
        "trends": index.trend_entries(storage),
        "storage_root": root_location(storage),
    }
    path = index.index_path(storage)
    storage.write_bytes(path, _environment().get_template("index.html.j2").render(**ctx).encode())
    return path


def stale_figures(storage: Storage, cfg: PipelineConfig, trip: str, models: set[str]) -> list[str]:
    """Sentences saying why the trip's figures of `models` are not of its data as it is now,
    as `peduncle trips` judges it: its build is stale (labels corrected and re-ingested, a
    frames part gone), or a model's detections or metrics are. Once a report of figures that
    `trips` called stale said nothing."""
    from ..catalog import DONE, STALE, CatalogError, trips

    try:
        (info,) = trips(storage, cfg, trip, quick=True)
    except CatalogError:
        return []
    if not info.frames["total"]:  # every frame gone: the pages of its cultivars go too
        return []
    b = info.build
    if b["state"] != DONE:
        why = [f"{b['stale']} of {b['parts']} recording(s) changed since their RoIs were built"]
        why = why if b["stale"] else []  # "0 of 6 changed" beside "2 not built" (sweep 24, F2)
        if b["missing"]:
            why.append(f"{b['missing']} not built")
        if b["left_behind"]:
            why.append(f"{b['left_behind']} whose frames are gone")
        return [
            f"These figures are stale: trip {trip}'s build is {b['state']} ({'; '.join(why)}); "
            "run build, detect and evaluate, then report again."
        ]
    out = []
    for m, steps in sorted(info.models.items()):
        if m in models and steps["metrics"]["state"] == STALE:
            why = steps["metrics"].get("detail") or steps["detections"].get("detail")
            # detections up to date (made again since, truth or pose errors gone): evaluate
            # alone; once every stale page said "run detect and evaluate"
            run = "evaluate" if steps["detections"]["state"] == DONE else "detect and evaluate"
            out.append(
                f"{m}'s figures are stale ({why or 'its detections changed'}): run {run} "
                f"(`--model {m} --trip {trip}`), then report again."
            )
    return out


def _not_held_out(
    storage: Storage, model: str, manifest: dict, scored: list[dict], split: str
) -> list[str]:
    """A sentence when `model`'s test detections (`scored`: rows with recording and its
    sha256) are of recordings it was trained or validated on (the same bytes, or frames:
    `learnt_from`): evaluate said so, the report once did not and called the figures held out
    (sweep 14, V5; sweep 18, Z2)."""
    seen = learnt_from(storage, manifest, {r["recording_sha256"] for r in scored})
    names = {r["recording"] for r in scored}
    overlap = sorted({r["recording"] for r in scored if r["recording_sha256"] in seen})
    if not overlap:
        return []
    return [
        f"{model}'s figures are not held out: {len(overlap)} of the {len(names)} recording(s) "
        f"of the {split} split were in its training or validation data (the same bytes or frames: "
        f"{listed(overlap)}); train it without them."
    ]


def _write_reports(storage: Storage, cfg: PipelineConfig, trip: str) -> ReportPaths:
    split = cfg.evaluation.split
    stored = trip_metrics(storage, trip, split)
    scored = {r["evaluation_hash"] for r in stored if r.get("evaluation_hash")}
    if scored - {evaluation.evaluation_hash(cfg)}:  # the page would describe another cut test
        raise ReportError(
            f"report for trip {trip!r}: its metrics were scored with other evaluation settings "
            "than this config's (evaluation.*: the cut test, fruit matching or the bootstrap): "
            "evaluate again with this config, or report with the one they were scored with"
        )
    for name in (DETECTIONS, ROIS):
        require(storage, name, trip)
    previous, previous_rows = previous_trip(storage, trip, split, evaluation.evaluation_hash(cfg))
    dets = survivors(storage, trip, split)
    counts = frame_detections(storage, trip, split)
    errors = pose_errors(storage, trip, split)
    rois = trip_rois(storage, trip)
    held_out = [r for r in rois if split == ALL_SPLITS or r["split"] == split]
    # the frames without a RoI, which the metrics' counts (of RoIs) leave out: every frame of
    # the split and every target fruit is counted (sweep 15, W5)
    no_roi = tables.frames_without_rois(
        split_frames(storage, trip, split), held_out, errors, counts
    )
    rows = tables.full_counts(stored, no_roi, errors)
    cultivars = sorted({r["cultivar"] for r in rows} - {ALL_CULTIVARS})
    pages = [c for c in [*cultivars, ALL_CULTIVARS] if any(r["cultivar"] == c for r in rows)]
    hardness = read_hardness(storage)
    stored_versions, changed, not_held_out, learnt = set(), {}, [], set()
    unknown = set()  # models no longer stored: whether they learnt from these is unknown (C4)
    for model, version in sorted({(r["model"], r["model_version"]) for r in rows}):
        path = artefacts.resolve(storage, model, version)
        if path is None:
            unknown.add(model)
        if path is not None:
            stored_versions.add((model, version))
            manifest = artefacts.read_manifest(storage, path)
            changed[model, version] = len(data_changed(storage, manifest))
            # of what the model scored (a depth-less image PFH-SVM passed over is not its
            # figures: sweep 19, A6)
            scored = [d for d in dets if d["model"] == model]
            said = _not_held_out(storage, model, manifest, scored, split)
            not_held_out += said
            learnt |= {model} if said else set()
    template = _environment().get_template("report.html.j2")
    config_json = json.dumps(cfg.to_dict(), indent=2, sort_keys=True)
    summary: dict[str, Any] = {
        "trip": trip,
        "split": split,
        "storage": root_location(storage),
        "sites": sorted({r["site"] or tables.NO_SITE for r in [*rois, *no_roi]}),
        "dates": trip_dates(storage, trip),
        "previous_trip": previous,
        "published": PUBLISHED,
        # the metrics rows this report shows: `trips` calls it stale once they change (new
        # truth, a re-evaluation) though the model versions stay the same
        "metrics_sha256": rows_sha256(stored, evaluation.MEASURED_COLUMNS),
        "cultivars": {},
    }
    stale = stale_figures(storage, cfg, trip, {r["model"] for r in rows})
    summary["stale"] = stale
    summary["not_held_out"] = not_held_out
    # which: the index, the trends and headline.csv mark their figures (sweep 20, B3)
    summary["not_held_out_models"] = sorted(learnt)
    summary["held_out_unknown_models"] = sorted(unknown - learnt)
    html_paths, csv_rows = [], []
    with plots.pinned_style():
        for cultivar in pages:
            models = [r for r in rows if r["cultivar"] == cultivar]
            mine = [d for d in dets if _on_page(d, cultivar)]
            best = text.best_model(models)
            depth = tables.depth_coverage([d for d in counts if _on_page(d, cultivar)], models)
            summary_text, changes = text.summary_sentences(
                cultivar, trip, split, models, previous, previous_rows, depth
            )
            if cultivar == ALL_CULTIVARS:  # a model of some cultivars: its "all" is theirs
                summary_text += text.partial_models(models, rows, cultivars)
            summary_text += text.other_cultivar_models(models, rows)
            summary_text += text.deleted_models(models, stored_versions)
            summary_text += text.mixed_versions(mine, trip)
            pooled = {m: v for m, v in text.detection_versions(mine).items() if len(v) > 1}
            summary_text += text.retrain_models(models, changed)
            # first: the page's figures are of older data, or of data a model learnt from
            summary_text = stale + not_held_out + summary_text
            sizes = tables.size_variants(models)
            pepper = tables.pepper_row(models)
            rules = tables.hardness_rows(hardness, cultivar)
            poses = tables.pose_table(models)
            losses = tables.loss_table(mine, models)
            figures, comparisons = _estimates(
                cfg, models, counts, errors, lambda r, c=cultivar: _on_page(r, c)
            )
            by_site = _by_site(cfg, cultivar, models, held_out, no_roi, counts, errors)
            ctx = {
                "nav": index.trip_nav(pages, cultivar, trend=True, split=split),
                "sites": by_site,
                "trip": trip,
                "cultivar": cultivar,
                "title": text.page_title(cultivar),
                "split": split,
                "cultivars": cultivars,
                "summary": summary_text,
                "changes": changes,
                "headline": tables.headline_rows(models),
                "estimates": tables.estimate_rows(models, figures),
                "pepper": pepper,
                "fruit_iou": cfg.evaluation.fruit_match_iou,
                "hardness": rules,
                "best_filtered": figures.get(best["model"], {}).get("f1_filtered"),
                "comparisons": tables.comparison_lines(comparisons),
                "depth": depth,
                "unvalidated": [m["model"] for m in models if not text.validated(m)],
                "pr_plot": plots.pr_plot(models),
                "sizes": sizes,
                "size_plot": plots.size_plot(sizes) if sizes else None,
                "examples": example_frames(
                    storage, trip, split, cultivar, models, best, errors, cfg.evaluation.examples
                ),
                "n_examples": cfg.evaluation.examples,
                "losses": losses,
                "loss_plot": plots.loss_plot(losses) if losses else None,
                "poses": poses,
                "cut_plot": plots.cut_plot(models),
                "versions": tables.versions(models),
                "detect_configs": tables.detect_configs(models, mine),
                "recordings": sorted({d["recording"] for d in mine}),
                "config_json": config_json,
                "storage_root": root_location(storage),
                "blade_mm": 1000.0 * cfg.evaluation.blade_width_m,
                "min_cut_angle": cfg.evaluation.min_cut_angle_deg,
                "travel_mm": 1000.0 * cfg.evaluation.blade_travel_m,
            }
            path = storage.report_path(trip, f"{cultivar}.html")
            storage.write_bytes(path, template.render(**ctx).encode())
            html_paths.append(path)
            summary["cultivars"][cultivar] = {
                "report": f"{cultivar}.html",
                "best_model": best["model"],
                # which RoIs had depth: a colour-only page has pixel-wise figures only
                "depth": depth,
                "heuristic_cut_success_rate": poses[-1]["success"],
                "models": {
                    m["model"]: {
                        **tables.model_summary(m),
                        **figures.get(m["model"], {}),
                        # the best over the threshold grid: chosen on the test data itself
                        "oracle_f1_filtered": m["filtered_best_f1"],
                        "oracle_f1_pixel": m.get("pixel_best_f1"),
                        # what chose the best model (the validation split)
                        "validation_f1": m.get("validation_f1"),
                        "validation_filtered_f1": m.get("validation_filtered_f1"),
                        # figures pooling detections of several versions: which, of which
                        # cultivars (`model_version` names one of them)
                        **({"mixed_versions": pooled[m["model"]]} if m["model"] in pooled else {}),
                    }
                    for m in models
                },
                "comparisons": comparisons,
                "by_site": {
                    r["site"]: {
                        **{k: r[k] for k in ("frames", "rois", "targets")},
                        "models": {
                            m["model"]: {k: v for k, v in m.items() if k not in ("model", "system")}
                            for m in r["models"]
                        },
                    }
                    for r in by_site
                },
                "pepper_detector": pepper,
                "single_cue_rules": rules,
                "since_previous": {
                    p["model"]: {
                        "filtered_f1_at_operating": p["filtered_f1_at_operating"],
                        "filtered_best_f1": p["filtered_best_f1"],
                        "pose_cut_success_rate": p["pose_cut_success_rate"],
                        "pixel_f1_at_operating": p.get("pixel_f1_at_operating"),
                    }
                    for p in previous_rows
                    if p["cultivar"] == cultivar
                },
            }
            csv_rows += [
                {
                    "trip": trip,
                    **tables.headline_values(m),
                    "mixed_versions": tables.versions_cell(pooled.get(m["model"], {})) or None,
                    "not_held_out": "yes"
                    if m["model"] in learnt
                    else "unknown"
                    if m["model"] in unknown
                    else None,
                }
                for m in models
            ]
    summary_path = storage.report_path(trip, "summary.json")
    replaced = _replaced_split(storage, trip, split)
    data = json.dumps(clean(summary), indent=2, sort_keys=True, allow_nan=False) + "\n"
    storage.write_bytes(summary_path, data.encode())
    csv_path = storage.report_path(trip, "headline.csv")
    storage.write_bytes(csv_path, tables.csv_bytes(csv_rows))
    _drop_stale(storage, storage.report_path(trip), html_paths)
    # after this trip's summary: the trends take its intervals, the index lists it
    trend_paths = _write_trends(
        storage, split, reported_trips(storage), evaluation.evaluation_hash(cfg)
    )
    # as the user names them: URLs on a URL root (`Storage`'s methods take them back)
    return ReportPaths(
        html=[storage.location(p) for p in html_paths],
        summary_json=storage.location(summary_path),
        csv=storage.location(csv_path),
        index=storage.location(_write_index(storage)),
        trends=[storage.location(p) for p in trend_paths],
        warnings=stale + not_held_out + replaced,
    )


def _replaced_split(storage: Storage, trip: str, split: str) -> list[str]:
    """A sentence when this report replaces the trip's report of another split (a trip's
    folder holds one: a training split's report once replaced the held-out one unsaid, sweep
    23, E4); the index names a report's split when it is not test."""
    path = storage.report_path(trip, "summary.json")
    try:
        old = json.loads(storage.read_bytes(path)).get("split") if storage.is_file(path) else None
    except ValueError:  # a damaged summary: replaced, nothing to say of its split
        old = None
    if old is None or old == split:
        return []
    return [
        f"this report of the {split} split replaces trip {trip}'s report of the {old} split "
        f"(reports/{trip}/ holds one): report again with --set evaluation.split={old} to "
        "bring that one back"
    ]


# ------------------------------------------------------------------------ trips without labels


def is_unlabelled(storage: Storage, trip: str) -> bool:
    """Whether a trip has RoIs but none of them carries an annotation (its labels have not
    arrived): it gets the detections-only report."""
    if not storage.keys(ROIS):
        return False
    t = storage.read(ROIS, columns=["labels_crop"], filter=pc.field("trip") == trip)
    return t.num_rows > 0 and t.column(0).null_count == t.num_rows


def write_unlabelled_reports(storage: Storage, trip: str) -> ReportPaths:
    """The report of a trip whose frames have no annotations yet: per cultivar (and all), each
    model's RoIs and how many got a cutting pose; `summary.json` says ``"labelled": false``.
    The next run after the labels arrive replaces it with the full report."""
    try:
        trip = check_partition_value("trip", trip)
        require(storage, DETECTIONS, trip)
        dets = storage.read(
            DETECTIONS,
            columns=["cultivar", "model", "recording", "stamp_ns", "is_target", "cluster_size"]
            + ["pose_position"],
            filter=pc.field("trip") == trip,
        ).to_pylist()
        rois = trip_rois(storage, trip)
        dates = trip_dates(storage, trip)
    except (ValueError, DatasetError, SchemaError, OSError) as exc:
        raise ReportError(f"report for trip {trip!r} in {storage.root}: {exc}") from exc
    cultivars = sorted({d["cultivar"] for d in dets})
    pages = [*cultivars, ALL_CULTIVARS]
    template = _environment().get_template("unlabelled.html.j2")
    sites = tables.site_of(rois)
    summary: dict[str, Any] = {
        "trip": trip,
        "labelled": False,
        "storage": root_location(storage),
        "sites": sorted(set(sites.values())),
        "dates": dates,
        "cultivars": {},
    }
    html_paths = []
    for cultivar in pages:
        mine = [d for d in dets if _on_page(d, cultivar)]
        rows = []
        for model in sorted({d["model"] for d in mine}):
            of = [d for d in mine if d["model"] == model]
            targets = [d for d in of if d["is_target"]]
            posed = [d for d in targets if d["pose_position"] is not None]
            sizes = sorted(d["cluster_size"] for d in posed)
            rows.append(
                {
                    "model": model,
                    "rois": len(of),
                    "targets": len(targets),
                    "with_pose": len(posed),
                    "share": len(posed) / len(targets) if targets else None,
                    "median_cluster": sizes[len(sizes) // 2] if sizes else None,
                }
            )
        posed = [d for d in mine if d["is_target"] and d["pose_position"] is not None]
        by_site = [
            {
                **c,
                "with_pose": {
                    r["model"]: sum(
                        d["model"] == r["model"] and tables.frame_site(d, sites) == c["site"]
                        for d in posed
                    )
                    for r in rows
                },
            }
            for c in tables.site_counts(rois, cultivar)
        ]
        ctx = {
            "nav": index.trip_nav(pages, cultivar, trend=False),
            "trip": trip,
            "title": text.page_title(cultivar),
            "rows": rows,
            "sites": by_site,
            "frames": len({(d["cultivar"], d["recording"], d["stamp_ns"]) for d in mine}),
            "recordings": sorted({d["recording"] for d in mine}),
            "storage_root": root_location(storage),
        }
        path = storage.report_path(trip, f"{cultivar}.html")
        storage.write_bytes(path, template.render(**ctx).encode())
        html_paths.append(path)
        summary["cultivars"][cultivar] = {
            "report": f"{cultivar}.html",
            "models": {r["model"]: {k: v for k, v in r.items() if k != "model"} for r in rows},
            "by_site": {c["site"]: {k: v for k, v in c.items() if k != "site"} for c in by_site},
        }
    summary_path = storage.report_path(trip, "summary.json")
    data = json.dumps(clean(summary), indent=2, sort_keys=True, allow_nan=False) + "\n"
    storage.write_bytes(summary_path, data.encode())
    csv_path = storage.report_path(trip, "headline.csv")
    if storage.is_file(csv_path):  # a headline from before the labels were removed is stale
        storage.delete_file(csv_path)
    _drop_stale(storage, storage.report_path(trip), html_paths)
    # the trends need labelled trips' metrics: unchanged by this one, listed as they are
    trend_paths = [index.trend_path(storage, c) for c in index.trend_cultivars(storage)]
    return ReportPaths(
        html=[storage.location(p) for p in html_paths],
        summary_json=storage.location(summary_path),
        csv="",
        index=storage.location(_write_index(storage)),
        trends=[storage.location(p) for p in trend_paths],
    )


def remove_reports(storage: Storage, cfg: PipelineConfig, trip: str) -> ReportPaths:
    """Delete the reports of a trip that has nothing left to report (its recordings moved to
    other trips, its metrics dropped), then rewrite the trend pages and the index without it.
    `html` lists the files removed."""
    try:
        trip = check_partition_value("trip", trip)
        folder = storage.report_path(trip)
        removed = [i.path for i in storage.list_dir(folder) if i.type == pafs.FileType.File]
        for path in removed:
            storage.delete_file(path)
        trend_paths = _write_trends(
            storage, cfg.evaluation.split, reported_trips(storage), evaluation.evaluation_hash(cfg)
        )
        return ReportPaths(
            html=[storage.location(p) for p in removed],
            summary_json="",
            csv="",
            index=storage.location(_write_index(storage)),
            trends=[storage.location(p) for p in trend_paths],
        )
    except (DatasetError, SchemaError, OSError, ValueError) as exc:
        raise ReportError(
            f"removing the reports of trip {trip!r} in {storage.root}: {exc}"
        ) from exc
