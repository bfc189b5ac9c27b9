"""The rows of the page's tables (the breakdown by site among them), of ``summary.json``'s model
entries and of ``headline.csv``; and which of a page's RoIs have depth (`depth_coverage`): a
colour-only page is measured pixel-wise only."""

from __future__ import annotations

import csv
import io

from ..detectors import ALL_CULTIVARS, ModelName, display_name, model_name
from ..method import PUBLISHED, STEPS

OLD_RULE = "old rule: straight above the pepper's estimated top"
STEP_LABELS = {
    "scored": "points scored",
    "threshold": "score >= threshold",
    "depth": "has depth",
    "not_pepper": "not pepper",
    "in_box": "inside 3D box",
    "cluster": "largest cluster",
}
HEADLINE_COLUMNS = [
    "trip",
    "cultivar",
    "model",
    "model_kind",
    "model_version",
    "split",
    "train_frames",
    "frames",
    "fruit_seen",
    "targets",
    "peduncles_found",
    # at the operating thresholds, chosen on validation: the figures to decide on
    "operating_threshold",
    "raw_f1_at_operating",
    "raw_precision_at_operating",
    "raw_recall_at_operating",
    "filtered_operating_threshold",
    "filtered_f1_at_operating",
    "filtered_precision_at_operating",
    "filtered_recall_at_operating",
    # the best over the grid: the threshold chosen on this data, an optimistic bound
    "raw_best_f1",
    "filtered_best_f1",
    "raw_ap",
    "filtered_ap",
    # colour-only RoIs (no depth): pixel-wise, at the raw operating threshold; no filter
    "pixel_f1_at_operating",
    "pixel_precision_at_operating",
    "pixel_recall_at_operating",
    "pixel_best_f1",
    "pixel_ap",
    "point_rois",
    "pixel_rois",
    "points_per_s",
    "pose_cut_success_rate",
    "heuristic_cut_success_rate",
    "pose_cut_point_error_mm_median",
    "heuristic_cut_point_error_mm_median",
    "pose_axis_error_deg_median",
    "heuristic_axis_error_deg_median",
    "truth_targets",
    "frames_without_truth",
    "pepper_precision",
    "pepper_recall",
]


def headline_rows(models: list[dict]) -> list[dict]:
    """Our models beside the published study's figures, both the best over the threshold grid
    (the study chose its thresholds on its test data: the only like-for-like comparison)."""
    ours = [
        {
            "system": f"{display_name(m['model_kind'])} — {m['model']}",
            "source": "this trip",
            "train_frames": m["train_frames"],
            "raw_f1": m["raw_best_f1"],
            "filtered_f1": m["filtered_best_f1"],
            # no point scored (colour-only RoIs): no throughput in points/s, not 0
            "points_per_s": headline_values(m)["points_per_s"],
            "pixel_f1": m["pixel_best_f1"],
        }
        for m in models
    ]
    published = [
        {**p, "source": "published (real greenhouse)", "pixel_f1": None} for p in PUBLISHED
    ]
    return ours + published


def estimate_rows(models: list[dict], figures: dict[str, dict]) -> list[dict]:
    """Each model's figures at its operating thresholds (chosen on validation), with intervals,
    precision and recall beside F1 (point-wise over the RoIs with depth, pixel-wise over the
    colour-only ones); then the old rule's cut success (it has no F1)."""
    rows = [
        {
            "system": f"{display_name(m['model_kind'])} — {m['model']}",
            **{k: m.get(k) for k in HEADLINE_COLUMNS if k.endswith("_at_operating")},
            **figures[m["model"]],
        }
        for m in models
        if m["model"] in figures
    ]
    ref = heuristic_reference([m for m in models if m["model"] in figures] or models)
    old = figures.get(ref["model"], {})
    if old.get("heuristic_cut_success") is not None:
        rows.append(
            {
                **dict.fromkeys(rows[0]),  # no F1: it picks no points
                "system": OLD_RULE,
                "bootstrap_frames": old["bootstrap_frames"],
                "cut_success": old["heuristic_cut_success"],
                "cut_success_ci95": old["heuristic_cut_success_ci95"],
            }
        )
    return rows


def pepper_row(models: list[dict]) -> dict | None:
    """The pepper detector against the visible true fruit (the same in every model's row), and
    the target fruit it gave a RoI; None without truth."""
    m = heuristic_reference(models)
    if m.get("pepper_tp") is None:
        return None
    return {
        "found": m["pepper_tp"],
        "visible": m["pepper_tp"] + m["pepper_fn"],
        "detections": m["pepper_tp"] + m["pepper_fp"],
        "precision": m["pepper_precision"],
        "recall": m["pepper_recall"],
        "targets_with_roi": m.get("targets_with_roi", m["targets"]),
        "truth_targets": m["truth_targets"],
    }


def hardness_rows(hardness: dict | None, cultivar: str) -> list[dict]:
    """The single-cue rules of ``sim-hardness``'s JSON (their F1 on simulated frames), best
    first; the cultivars' mean when the page covers every cultivar."""
    results = (hardness or {}).get("results", {})
    cultivars = [c for c in results if cultivar in (ALL_CULTIVARS, c)]
    f1s: dict[str, list[float]] = {}
    for c in cultivars:
        for rule, v in results[c].items():
            if v.get("f1") is not None:
                f1s.setdefault(rule, []).append(float(v["f1"]))
    rows = [{"rule": r, "f1": sum(v) / len(v)} for r, v in f1s.items()]
    return sorted(rows, key=lambda r: (-r["f1"], r["rule"]))


FIGURE_NAMES = {  # `evaluation.estimates`' figures as the page names them
    "f1_raw": "F1 raw",
    "f1_filtered": "F1 filtered",
    "f1_pixel": "pixel F1 (colour-only RoIs)",
    "cut_success": "cut success",
}


def comparison_lines(comparisons: dict[str, dict]) -> list[dict]:
    """The paired differences between models, one line per pair and figure (only the figures
    both models have: pixel F1 alone on a colour-only page)."""
    return [
        {"pair": pair, "figure": FIGURE_NAMES.get(name, name.replace("_", " ")), **c}
        for pair, figures in comparisons.items()
        for name, c in figures.items()
    ]


def size_variants(models: list[dict]) -> list[dict]:
    """Models that differ only in their training-set size (`<kind>-<cultivar>-<N>f`, with the
    plain `<kind>-<cultivar>` model beside them), sorted by kind and frames."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for m in models:
        try:
            name = ModelName.parse(m["model"])
        except ValueError:
            continue
        if name.train_frames is not None:
            frames = m["train_frames"] or name.train_frames
            groups.setdefault((name.kind, name.cultivar), []).append({**m, "_n": frames})
    by_name = {m["model"]: m for m in models}
    out = []
    for (kind, cult), variants in sorted(groups.items()):
        base = by_name.get(model_name(kind, cult))
        if base is not None and base["train_frames"] is not None:
            variants.append({**base, "_n": base["train_frames"]})
        for v in sorted(variants, key=lambda v: (v["_n"], v["model"])):
            out.append(
                {
                    "group": f"{display_name(kind)} ({cult})",
                    "kind": kind,
                    "model": v["model"],
                    "train_frames": v["_n"],
                    "raw_f1": v["raw_f1_at_operating"],
                    "filtered_f1": v["filtered_f1_at_operating"],
                    "oracle_filtered_f1": v["filtered_best_f1"],
                    "pixel_f1": v.get("pixel_f1_at_operating"),
                    "cut_success": v["pose_cut_success_rate"],
                }
            )
    return out


def loss_table(dets: list[dict], models: list[dict]) -> list[dict]:
    """Points left after each filter step at the operating threshold, summed over RoIs with
    depth, per model that scored one (a pixel detector on colour-only RoIs put nothing through
    the filter, and a column of zeros would say otherwise): none on a colour-only page."""
    out = []
    for m in models:
        mine = [d for d in dets if d["model"] == m["model"] and d["n_points"] > 0]
        counts = {"scored": sum(d["n_points"] for d in mine)}
        for s in STEPS:
            counts[s] = sum(d["survivors"][s] for d in mine)
        steps, prev = [], None
        for k, v in counts.items():
            kept = None if prev in (None, 0) else v / prev
            steps.append({"step": STEP_LABELS[k], "points": v, "kept": kept})
            prev = v
        out.append({"model": m["model"], "rois": len(mine), "steps": steps})
    return [r for r in out if r["rois"]]


def heuristic_reference(models: list[dict]) -> dict:
    """The model row whose heuristic figures to show. The heuristic pose depends on the RoIs
    only: every model's row holds the same figures (over the targets that model scored); this
    is the one over the most targets."""
    return max(models, key=lambda m: (m["truth_targets"], m["model"]))


def pose_table(models: list[dict]) -> list[dict]:
    """Cut success and pose errors (median, 90th percentile) per model that scored a RoI with
    depth, then the old rule."""

    def row(name: str, m: dict, who: str) -> dict:
        out = {"who": name, "success": m[f"{who}_cut_success_rate"]}
        for q in ("centreline_error_mm", "cut_point_error_mm", "axis_error_deg"):
            out[q] = (m[f"{who}_{q}_median"], m[f"{who}_{q}_p90"])
        return out

    # a model that scored no RoI with depth (colour-only ones only) has no pose to show
    with_points = [m for m in models if m.get("point_rois") != 0]
    rows = [row(f"{display_name(m['model_kind'])} — {m['model']}", m, "pose") for m in with_points]
    rows.append(row(OLD_RULE, heuristic_reference(models), "heuristic"))
    return rows


def detect_configs(models: list[dict], dets: list[dict]) -> list[dict]:
    """Each distinct detection configuration (filter and pose JSON) and the models using it."""
    names = {m["model"] for m in models}
    users: dict[str, set[str]] = {}
    for d in dets:
        if d["model"] in names:
            users.setdefault(d["config"], set()).add(d["model"])
    return [{"config": c, "models": sorted(users[c])} for c in sorted(users)]


def versions(models: list[dict]) -> list[dict]:
    """What produced each model's figures: its version, threshold and detection runs."""
    out = []
    for m in models:
        out.append(
            {
                "model": m["model"],
                "kind": display_name(m["model_kind"]),
                "version": m["model_version"],
                "train_frames": m["train_frames"],
                "threshold": m["operating_threshold"],
                "detect_hashes": m["detect_hashes"],
            }
        )
    return out


def headline_values(m: dict) -> dict:
    """A metrics row as ``summary.json`` and ``headline.csv`` give it: no throughput where no
    point was scored (colour-only RoIs: evaluation stores 0 points/s), rather than a 0."""
    return {**m, "points_per_s": None} if m.get("point_rois") == 0 else m


WITH_ROI = ("frames_with_roi", "targets_with_roi")  # `full_counts`


def model_summary(m: dict) -> dict:
    """A model's entry in ``summary.json``: the headline columns and every pose error."""
    keep = [c for c in HEADLINE_COLUMNS if c not in ("trip", "cultivar", "model")]
    out = {c: headline_values(m).get(c) for c in keep}
    # the metrics' own counts, of the RoIs (`frames`, `targets`: every frame and target fruit)
    out.update({c: m.get(c, m[c.removesuffix("_with_roi")]) for c in WITH_ROI})
    out.update(
        {
            f"{who}_{q}_{s}": m[f"{who}_{q}_{s}"]
            for who in ("pose", "heuristic")
            for q in ("centreline_error_mm", "cut_point_error_mm", "axis_error_deg")
            for s in ("median", "p90")
        }
    )
    return out


# headline.csv's cells to what the figures mean (a spreadsheet shows what the page shows)
COUNT_COLUMNS = {"train_frames", "frames", "fruit_seen", "targets", "peduncles_found"}
COUNT_COLUMNS |= {"truth_targets", "points_per_s"}  # throughput: whole points per second
COUNT_COLUMNS |= {"point_rois", "pixel_rois", "frames_without_truth"}
MEASURE_SUFFIXES = ("_mm_median", "_deg_median")  # millimetres and degrees: one decimal


def csv_cell(column: str, value: object) -> str:
    """One ``headline.csv`` cell: counts as integers, millimetres and degrees to 0.1, the
    rest (F1, precision, recall, AP, rates, thresholds) to 3 decimals; empty when missing."""
    if value is None:
        return ""
    if isinstance(value, str):
        return value
    if column in COUNT_COLUMNS:
        return str(round(value))
    digits = 1 if column.endswith(MEASURE_SUFFIXES) else 3
    return f"{value:.{digits}f}"


# a row whose figures pool detections of several versions of its model says which, of which
# cultivars ("v1: ducati; v2: mercuno"), as the page and summary.json do; empty otherwise; and
# "yes" under `not_held_out` when the model learnt from some of the test recordings
CSV_COLUMNS = [*HEADLINE_COLUMNS, "mixed_versions", "not_held_out"]


def versions_cell(versions: dict[str, list[str]]) -> str:
    """``headline.csv``'s `mixed_versions` and an export's `model_version`: version -> cultivars
    (`text.detection_versions`)."""
    return "; ".join(f"{v}: {', '.join(c)}" for v, c in versions.items())


def csv_bytes(rows: list[dict]) -> bytes:
    """``headline.csv``: the headline columns, one line per row (empty cells: missing)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for r in rows:
        w.writerow([csv_cell(c, r.get(c)) for c in CSV_COLUMNS])
    return buf.getvalue().encode()


# ------------------------------------------------------------------------------ by site

NO_SITE = "no site recorded"  # RoIs of recordings whose metadata named no site


FRAME_KEY = ("cultivar", "recording", "stamp_ns")


def _frame(r: dict) -> tuple:
    return (r["cultivar"], r["recording"], r["stamp_ns"])


def missed_targets(errors: list[dict]) -> list[dict]:
    """The pose-error rows of target fruit the pepper detector gave no RoI (evaluation counts
    each as a failed cut, its labelled peduncle pixels as false negatives)."""
    return [e for e in errors if e["pepper_index"] is None]


def frames_without_rois(
    frames: list[dict], rois: list[dict], errors: list[dict], detections: list[dict] = ()
) -> list[dict]:
    """The frames of the split without any RoI, which the metrics' counts (made from the RoIs'
    detections) leave out: those of `frames` (`data.split_frames`) and those of missed targets'
    pose errors (their site unknown when the frames dataset does not name it), one row each,
    with cultivar, recording, stamp_ns and site. A frame with `detections` (rows with its key)
    is counted by the metrics though its RoIs be lost (a rois part deleted: once counted twice,
    sweep 18, Z3)."""
    with_roi = {_frame(r) for r in [*rois, *detections]}
    out: dict[tuple, dict] = {}
    for f in [*frames, *({**e, "site": None} for e in missed_targets(errors))]:
        if _frame(f) not in with_roi:
            out.setdefault(_frame(f), {**{c: f[c] for c in FRAME_KEY}, "site": f["site"]})
    return [out[k] for k in sorted(out)]


def _covered(m: dict, rows: list[dict]) -> set[str] | None:
    """The cultivars a metrics row covers (None: every one), as evaluation counts a model's
    recordings without RoIs: a cultivar's row its own; the row across cultivars those the
    model has rows of, and its own cultivar (every one for a model of every cultivar)."""
    if m["cultivar"] != ALL_CULTIVARS:
        return {m["cultivar"]}
    try:
        own = ModelName.parse(m["model"]).cultivar
    except ValueError:
        own = None
    if own == ALL_CULTIVARS:
        return None
    theirs = {r["cultivar"] for r in rows if r["model"] == m["model"]} - {ALL_CULTIVARS}
    return theirs | ({own} if own else set())


def full_counts(rows: list[dict], no_roi: list[dict], errors: list[dict]) -> list[dict]:
    """The metrics rows (of one trip and split) with `frames` and `targets` counting every
    frame of the split and every target fruit: the metrics' own counts, which are of the RoIs,
    plus the frames without any RoI (`frames_without_rois`) of the cultivars a row covers and
    the target fruit the pepper detector missed (`missed_targets` of the pose errors, of the
    row's model and cultivars). Those the metrics count stay in `frames_with_roi` and
    `targets_with_roi`. A frame without fruit once dropped out of the counts (sweep 15, W5)."""
    missed = missed_targets(errors)
    out = []
    for m in rows:
        covered = _covered(m, rows)

        def mine(r: dict, covered: set[str] | None = covered) -> bool:
            return covered is None or r["cultivar"] in covered

        out.append(
            {
                **m,
                "frames_with_roi": m["frames"],
                "targets_with_roi": m.get("targets_with_roi", m["targets"]),
                "frames": m["frames"] + sum(mine(f) for f in no_roi),
                "targets": m["targets"] + sum(e["model"] == m["model"] and mine(e) for e in missed),
            }
        )
    return out


def site_of(rois: list[dict], frames: list[dict] = ()) -> dict[tuple, str]:
    """Each frame's site, by (cultivar, recording, stamp_ns): how detections and pose errors
    (which do not store the site) find theirs. `frames`: the frames without a RoI too
    (`frames_without_rois`; a RoI's site wins), whose missed targets are counted at their site."""
    out = {_frame(f): f["site"] or NO_SITE for f in frames}
    out.update({_frame(r): r["site"] or NO_SITE for r in rois})
    return out


def frame_site(row: dict, sites: dict[tuple, str]) -> str:
    return sites.get((row["cultivar"], row["recording"], row["stamp_ns"]), NO_SITE)


def site_counts(
    rois: list[dict], cultivar: str, frames: list[dict] = (), errors: list[dict] = ()
) -> list[dict]:
    """Per site of the page's frames, by name: frames, RoIs, target fruit. `frames`: the frames
    without a RoI (`frames_without_rois`), counted too; `errors`: the pose errors, whose missed
    targets (`missed_targets`) are target fruit too. A frame or target the pepper detector found
    no fruit in once dropped out of its site (sweep 15, W5)."""

    def on_page(r: dict) -> bool:
        return cultivar in (ALL_CULTIVARS, r["cultivar"])

    mine = [r for r in rois if on_page(r)]
    sites = site_of(mine, [f for f in frames if on_page(f)])
    missed = {_frame(e) for e in missed_targets(list(errors)) if on_page(e)}
    site_at = {k: sites.get(k, NO_SITE) for k in set(sites) | missed}
    out = []
    for site in sorted(set(site_at.values())):
        at = [r for r in mine if (r["site"] or NO_SITE) == site]
        here = {k for k, s in site_at.items() if s == site}
        out.append(
            {
                "site": site,
                "frames": len(here),
                "rois": len(at),
                "targets": sum(bool(r["is_target"]) for r in at) + len(missed & here),
            }
        )
    return out


SITE_FIGURES = ["bootstrap_frames", "f1_raw", "f1_raw_ci95", "f1_filtered", "f1_filtered_ci95"]
SITE_FIGURES += ["f1_pixel", "f1_pixel_ci95", "cut_success", "cut_success_ci95"]


def site_rows(
    counts: list[dict], figures: dict[str, dict[str, dict]], models: list[dict]
) -> list[dict]:
    """The breakdown by site: each site's counts (`site_counts`) and, per model, the figures at
    the operating thresholds with their intervals (`figures`: site -> model ->
    `evaluation.estimates`' figures; missing where the site has no detections of the model)."""
    return [
        {
            **c,
            "models": [
                {
                    "model": m["model"],
                    "system": f"{display_name(m['model_kind'])} — {m['model']}",
                    **dict.fromkeys(SITE_FIGURES),
                    **{
                        k: v
                        for k, v in figures.get(c["site"], {}).get(m["model"], {}).items()
                        if k in SITE_FIGURES
                    },
                }
                for m in models
            ],
        }
        for c in counts
    ]


# ------------------------------------------------------------------------------ depth

COLOUR_ONLY, MIXED, WITH_DEPTH = "colour-only", "mixed", "with depth"


def depth_coverage(dets: list[dict], models: list[dict]) -> dict:
    """Which of a page's RoIs have depth, from its detections of every model (`dets`: rows
    with cultivar, recording, stamp_ns, pepper_index, is_target, n_points, filtered_tp): a RoI
    with points was scored point-wise (filter, pose); a colour-only one (no points, no filtered
    counts) pixel-wise only. ``kind``: `COLOUR_ONLY` (no RoI with depth), `MIXED` or
    `WITH_DEPTH`. Without detections (metrics kept, detections gone), the metrics' counts of
    point and pixel RoIs decide and the counts are the largest over the models.
    ``unlabelled_frames``: the frames with RoIs none of whose detections carries labels (raw
    counts), which no F1 covers (a frame's labels are every model's; sweep 16, M1)."""

    def key(d: dict) -> tuple:
        return (d["cultivar"], d["recording"], d["stamp_ns"], d["pepper_index"])

    labelled: dict[tuple, bool] = {}
    for d in dets:
        labelled[key(d)[:3]] = labelled.get(key(d)[:3], False) or d["raw_tp"] is not None

    if dets:
        depth = {key(d): bool(d["is_target"]) for d in dets if d["n_points"] > 0}
        colour = {
            key(d): bool(d["is_target"])
            for d in dets
            if d["n_points"] == 0 and d["filtered_tp"] is None
        }
        with_depth, without = len(depth), len(colour)
        targets_without = sum(colour.values())
    else:
        with_depth = max((m.get("point_rois") or 0 for m in models), default=0)
        without = max((m.get("pixel_rois") or 0 for m in models), default=0)
        targets_without = None
    kind = COLOUR_ONLY if without and not with_depth else MIXED if without else WITH_DEPTH
    return {
        "kind": kind,
        "colour_only": kind == COLOUR_ONLY,
        "points": kind != COLOUR_ONLY,  # point-wise figures, filter and poses to show
        "pixels": kind != WITH_DEPTH,  # pixel-wise figures to show
        "rois_with_depth": with_depth,
        "rois_without_depth": without,
        "targets_without_depth": targets_without,
        "unlabelled_frames": sum(not v for v in labelled.values()),
    }
