"""Reports for agronomists: per trip, one self-contained HTML page per cultivar and one across
cultivars, a machine-readable ``summary.json`` and a ``headline.csv``.

Everything comes from the datasets (``metrics``, ``pose_errors``, ``detections``, ``rois``,
``points``) of one storage root, on the held-out split (``evaluation.split``). Files go to
``<storage>/reports/<trip>/`` and are byte-identical for the same datasets (no timestamps; plots
are PNG with fixed metadata; example frames are chosen without randomness), so rerunning a flow
rewrites the same bytes. Each file is written to a temporary file beside it and renamed into
place.
"""

from __future__ import annotations

import base64
import csv
import io
import json
import math
import re
import uuid
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Any

import cv2
import jinja2
import matplotlib
import numpy as np
import pyarrow.compute as pc
import pyarrow.fs as pafs
from matplotlib.figure import Figure

from .config import PipelineConfig
from .storage import DatasetError, SchemaError, Storage, atomic_file, check_partition_value

ALL = "all"  # the metrics' cultivar for every cultivar together (evaluation.ALL)
# the filter's steps, in order (filtering.STEPS; not imported: that module pulls in Open3D)
STEPS = ("threshold", "depth", "not_pepper", "in_box", "cluster")
STEP_LABELS = {
    "scored": "points scored",
    "threshold": "score >= threshold",
    "depth": "has depth",
    "not_pepper": "not pepper",
    "in_box": "inside 3D box",
    "cluster": "largest cluster",
}
KIND_NAMES = {"miniinception": "MiniInception", "pfh-svm": "PFH-SVM"}
SIZE_VARIANT = re.compile(r"^(?P<kind>miniinception|pfh-svm)-(?P<cultivar>.+)-(?P<frames>\d+)f$")
ARROW_M = 0.03  # cutting-pose arrows are drawn this long along the axis
EXAMPLE_HEIGHT_PX = 240  # example crops are scaled to this height
PUBLISHED = [  # the study's figures (real greenhouse data), the yardstick
    {
        "system": "PFH-SVM",
        "kind": "pfh-svm",
        "train_frames": None,
        "raw_f1": 0.132,
        "filtered_f1": 0.302,
        "points_per_s": 1248.0,
    },
    {
        "system": "MiniInception (41 training images)",
        "kind": "miniinception",
        "train_frames": 41,
        "raw_f1": 0.313,
        "filtered_f1": 0.564,
        "points_per_s": 1704.0,
    },
    {
        "system": "MiniInception-Extended (74 training images)",
        "kind": "miniinception",
        "train_frames": 74,
        "raw_f1": 0.452,
        "filtered_f1": 0.631,
        "points_per_s": None,
    },
]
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
    "raw_best_f1",
    "filtered_best_f1",
    "raw_ap",
    "filtered_ap",
    "pixel_best_f1",
    "points_per_s",
    "pose_cut_success_rate",
    "heuristic_cut_success_rate",
    "pose_cut_point_error_mm_median",
    "heuristic_cut_point_error_mm_median",
    "pose_axis_error_deg_median",
    "heuristic_axis_error_deg_median",
    "truth_targets",
]
PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf"]
# example drawing colours (BGR): chosen to stand out from green plants and red/yellow fruit
POINT_BGR = (255, 0, 255)
POSE_BGR = (255, 255, 0)
HEURISTIC_BGR = (0, 140, 255)
TRUTH_BGR = (255, 255, 255)


class ReportError(RuntimeError):
    """A report cannot be made (no metrics for the trip, a dataset missing or damaged)."""


@dataclass(frozen=True)
class ReportPaths:
    html: list[str]  # one per cultivar, then all.html
    summary_json: str
    csv: str


# ---------------------------------------------------------------------------- small helpers


def _clean(value: Any) -> Any:
    """Floats that JSON and the template can hold (NaN/inf: None), recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def _num(value: Any, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    if isinstance(value, int):
        return f"{value:,}"
    return f"{value:.{digits}f}"


def _pct(value: Any) -> str:
    return "–" if value is None else f"{100.0 * value:.0f}%"


def _thousands(value: Any) -> str:
    return "–" if value is None else f"{value:,.0f}"


def _kind_name(kind: str) -> str:
    return KIND_NAMES.get(kind, kind)


def _eq(col: str, value: Any) -> Any:
    return pc.field(col) == value


def _png_uri(data: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def _figure_uri(fig: Figure) -> str:
    buf = io.BytesIO()
    # no Software/date metadata: the same figure gives the same bytes
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
    return _png_uri(buf.getvalue())


def _write_atomic(storage: Storage, path: str, data: bytes) -> None:
    directory, name = path.rsplit("/", 1)
    tmp = f"{directory}/.{name}.{uuid.uuid4().hex[:8]}.tmp"
    if isinstance(storage.fs, pafs.LocalFileSystem):
        with atomic_file(path) as fh:  # also deletes the temporaries of killed writers
            fh.write(data)
        return
    storage.fs.create_dir(directory, recursive=True)  # URL roots: write, then move into place
    with storage.fs.open_output_stream(tmp) as fh:
        fh.write(data)
    storage.fs.move(tmp, path)


def _drop_stale(storage: Storage, directory: str, keep: list[str]) -> None:
    """Delete pages of cultivars no longer in the trip's metrics, so the folder holds exactly
    what this run wrote (a rerun after re-evaluation then matches a fresh run)."""
    sel = pafs.FileSelector(directory, allow_not_found=True)
    for info in storage.fs.get_file_info(sel):
        if info.base_name.endswith(".html") and info.path not in keep:
            storage.fs.delete_file(info.path)


def _require(storage: Storage, name: str, trip: str) -> None:
    if not storage.keys(name):
        raise ReportError(
            f"report for trip {trip!r}: dataset {name!r} is missing in {storage.root} "
            "(run the steps before the report: ingest, build, detect, evaluate)"
        )


# ---------------------------------------------------------------------------- reading


def _metrics(storage: Storage, trip: str, split: str) -> list[dict]:
    _require(storage, "metrics", trip)
    rows = storage.read("metrics", filter=_eq("trip", trip) & _eq("split", split)).to_pylist()
    if not rows:
        trips = sorted(set(storage.read("metrics", columns=["trip"]).column("trip").to_pylist()))
        raise ReportError(
            f"report: no metrics for trip {trip!r} (split {split!r}) in {storage.root}; "
            f"trips with metrics: {', '.join(trips) or 'none'} (run evaluate for this trip)"
        )
    return [_clean(r) for r in sorted(rows, key=lambda r: (r["cultivar"], r["model"]))]


def _previous(storage: Storage, trip: str, split: str) -> tuple[str | None, list[dict]]:
    """The latest trip before this one (trip names sort by date) and its metrics rows."""
    cols = ["trip", "model", "cultivar", "split", "filtered_best_f1", "pose_cut_success_rate"]
    rows = storage.read("metrics", columns=cols, filter=_eq("split", split)).to_pylist()
    earlier = sorted({r["trip"] for r in rows if r["trip"] < trip})
    if not earlier:
        return None, []
    return earlier[-1], [_clean(r) for r in rows if r["trip"] == earlier[-1]]


def _survivors(storage: Storage, trip: str, split: str) -> list[dict]:
    cols = ["cultivar", "model", "recording", "n_points", "survivors", "config", "detect_hash"]
    rows = storage.read("detections", columns=cols, filter=_eq("trip", trip) & _eq("split", split))
    return rows.to_pylist()


# ---------------------------------------------------------------------------- the content


def _best(models: list[dict]) -> dict:
    """The model a grower would use: highest estimated cut success, then filtered F1."""

    def key(m: dict) -> tuple:
        cut = m["pose_cut_success_rate"]
        f1 = m["filtered_best_f1"]
        return (-1.0 if cut is None else cut, -1.0 if f1 is None else f1, m["model"])

    return max(models, key=key)


def _summary_sentences(
    cultivar: str,
    trip: str,
    split: str,
    models: list[dict],
    previous: str | None,
    previous_rows: list[dict],
) -> tuple[list[str], list[str]]:
    """The plain-language summary and the 'since the previous trip' sentences."""
    best = _best(models)
    who = "all cultivars together" if cultivar == ALL else f"cultivar {cultivar}"
    name = f"{_kind_name(best['model_kind'])} ({best['model']})"
    out = [
        f"This report covers {who} on trip {trip}, using the frames held out from training "
        f"(the {split} split): {best['frames']} camera close-ups in which the robot saw "
        f"{best['fruit_seen']} fruit, {best['targets']} of them the fruit it was sent to pick.",
        f"The best detector here, {name}, located a peduncle (the stalk to cut) on "
        f"{best['peduncles_found']} of those {best['targets']} fruit.",
    ]
    cut, old = best["pose_cut_success_rate"], best["heuristic_cut_success_rate"]
    if cut is None or not best["truth_targets"]:
        out.append(
            "No ground truth of the peduncles' true positions was available for these frames, "
            "so the chance that a cut would succeed could not be estimated."
        )
    else:
        n = best["truth_targets"]
        compare = "better than" if cut > old else ("the same as" if cut == old else "worse than")
        out.append(
            f"Checked against the true peduncle positions, a cut at the place and angle it "
            f"estimates would succeed on about {_pct(cut)} of the target fruit "
            f"({round(cut * n)} of {n}), {compare} the robot's old rule of cutting straight "
            f"above the top of the pepper ({_pct(old)})."
        )
        err, old_err = (
            best["pose_cut_point_error_mm_median"],
            best["heuristic_cut_point_error_mm_median"],
        )
        if err is not None and old_err is not None:
            out.append(
                f"Typically its cut point lies {err:.0f} mm from the true one "
                f"(the old rule: {old_err:.0f} mm)."
            )
    f1 = best["filtered_best_f1"]
    if f1 is not None:
        out.append(
            f"How well it picks out the peduncle's points (F1, where 1 is perfect) is "
            f"{f1:.2f} after filtering; the published study measured 0.30 to 0.63 on real "
            "greenhouse data. Our figures come from this trip's own recordings."
        )
    if previous is None:
        changes = ["This is the first trip with results in this storage: nothing to compare with."]
    else:
        before = {r["model"]: r for r in previous_rows if r["cultivar"] == cultivar}
        changes = []
        for m in models:
            p = before.get(m["model"])
            if p is None:
                changes.append(f"{m['model']} has no results for trip {previous} to compare with.")
                continue
            parts = []
            if m["filtered_best_f1"] is not None and p["filtered_best_f1"] is not None:
                d = m["filtered_best_f1"] - p["filtered_best_f1"]
                parts.append(
                    f"filtered F1 {p['filtered_best_f1']:.2f} → {m['filtered_best_f1']:.2f} "
                    f"({d:+.2f})"
                )
            if m["pose_cut_success_rate"] is not None and p["pose_cut_success_rate"] is not None:
                d = 100.0 * (m["pose_cut_success_rate"] - p["pose_cut_success_rate"])
                parts.append(
                    f"estimated cut success {_pct(p['pose_cut_success_rate'])} → "
                    f"{_pct(m['pose_cut_success_rate'])} ({d:+.0f} points)"
                )
            changes.append(
                f"{m['model']}: " + ("; ".join(parts) if parts else "no comparable figures") + "."
            )
        if not before:
            changes = [f"The previous trip ({previous}) has no results for {who}."]
        else:
            changes.insert(0, f"Since the previous trip ({previous}):")
    return out, changes


def _headline_rows(models: list[dict]) -> list[dict]:
    ours = [
        {
            "system": f"{_kind_name(m['model_kind'])} — {m['model']}",
            "source": "this trip",
            "train_frames": m["train_frames"],
            "raw_f1": m["raw_best_f1"],
            "filtered_f1": m["filtered_best_f1"],
            "points_per_s": m["points_per_s"],
            "pixel_f1": m["pixel_best_f1"],
        }
        for m in models
    ]
    published = [
        {**p, "source": "published (real greenhouse)", "pixel_f1": None} for p in PUBLISHED
    ]
    return ours + published


def _pr_plot(models: list[dict]) -> str:
    n = len(models)
    cols = min(n, 2)
    rows = math.ceil(n / cols)
    fig = Figure(figsize=(4.6 * cols, 3.8 * rows), layout="constrained")
    for i, m in enumerate(models):
        ax = fig.add_subplot(rows, cols, i + 1)
        for stage, style in (("raw", "--"), ("filtered", "-")):
            p, r = m[f"{stage}_precision"], m[f"{stage}_recall"]
            if p is None:
                continue
            ax.plot(
                r,
                p,
                style,
                color=PALETTE[0 if stage == "raw" else 1],
                lw=1.6,
                label=f"{'before' if stage == 'raw' else 'after'} filtering "
                f"(best F1 {m[f'{stage}_best_f1']:.2f})",
            )
            f1 = np.asarray(m[f"{stage}_f1"], np.float64)
            j = int(np.argmax(f1))
            ax.plot([r[j]], [p[j]], "o", color=PALETTE[0 if stage == "raw" else 1], ms=5)
        for level in (0.2, 0.4, 0.6, 0.8):  # iso-F1 lines help read the curves
            rr = np.linspace(level / (2 - level) + 1e-6, 1, 100)
            ax.plot(rr, level * rr / (2 * rr - level), ":", color="#bbbbbb", lw=0.8)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("recall")
        ax.set_ylabel("precision")
        ax.set_title(f"{_kind_name(m['model_kind'])} — {m['model']}", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left", fontsize=8)
    return _figure_uri(fig)


def _size_variants(models: list[dict]) -> list[dict]:
    """Models that differ only in their training-set size (`<kind>-<cultivar>-<N>f`, with the
    plain `<kind>-<cultivar>` model beside them), sorted by kind and frames."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for m in models:
        match = SIZE_VARIANT.match(m["model"])
        if match:
            frames = m["train_frames"] or int(match["frames"])
            groups.setdefault((match["kind"], match["cultivar"]), []).append({**m, "_n": frames})
    by_name = {m["model"]: m for m in models}
    out = []
    for (kind, cult), variants in sorted(groups.items()):
        base = by_name.get(f"{kind}-{cult}")
        if base is not None and base["train_frames"] is not None:
            variants.append({**base, "_n": base["train_frames"]})
        for v in sorted(variants, key=lambda v: (v["_n"], v["model"])):
            out.append(
                {
                    "group": f"{_kind_name(kind)} ({cult})",
                    "kind": kind,
                    "model": v["model"],
                    "train_frames": v["_n"],
                    "raw_f1": v["raw_best_f1"],
                    "filtered_f1": v["filtered_best_f1"],
                    "cut_success": v["pose_cut_success_rate"],
                }
            )
    return out


def _size_plot(sizes: list[dict]) -> str:
    fig = Figure(figsize=(6.0, 3.6), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    groups = sorted({s["group"] for s in sizes})
    for i, g in enumerate(groups):
        pts = [s for s in sizes if s["group"] == g]
        x = [s["train_frames"] for s in pts]
        for stage, style in (("filtered_f1", "-o"), ("raw_f1", "--s")):
            y = [np.nan if s[stage] is None else s[stage] for s in pts]
            label = f"{g}, {'after' if stage == 'filtered_f1' else 'before'} filtering"
            ax.plot(x, y, style, color=PALETTE[i % len(PALETTE)], label=label, ms=5)
    pub = [p for p in PUBLISHED if p["train_frames"]]
    ax.plot(
        [p["train_frames"] for p in pub],
        [p["filtered_f1"] for p in pub],
        "o",
        mfc="none",
        color="#777777",
        label="published MiniInception, after filtering",
    )
    ax.plot(
        [p["train_frames"] for p in pub],
        [p["raw_f1"] for p in pub],
        "s",
        mfc="none",
        color="#aaaaaa",
        label="published MiniInception, before filtering",
    )
    ax.set_xlabel("training frames")
    ax.set_ylabel("best F1")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    return _figure_uri(fig)


def _loss_table(dets: list[dict], models: list[dict]) -> list[dict]:
    """Points left after each filter step at the operating threshold, summed over RoIs with
    depth, per model."""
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
    return out


def _loss_plot(losses: list[dict]) -> str:
    fig = Figure(figsize=(7.5, 3.6), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    labels = [s["step"] for s in losses[0]["steps"]]
    width = 0.8 / len(losses)
    x = np.arange(len(labels))
    for i, loss in enumerate(losses):
        y = [max(s["points"], 0.8) for s in loss["steps"]]  # log axis: draw 0 as a stub
        ax.bar(
            x + (i - (len(losses) - 1) / 2) * width,
            y,
            width,
            label=loss["model"],
            color=PALETTE[i % len(PALETTE)],
        )
    ax.set_yscale("log")
    ax.set_xticks(x, labels, rotation=15, fontsize=8)
    ax.set_ylabel("points left (log scale)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    return _figure_uri(fig)


def _pose_table(models: list[dict]) -> list[dict]:
    def row(name: str, m: dict, who: str) -> dict:
        out = {"who": name, "success": m[f"{who}_cut_success_rate"]}
        for q in ("centreline_error_mm", "cut_point_error_mm", "axis_error_deg"):
            out[q] = (m[f"{who}_{q}_median"], m[f"{who}_{q}_p90"])
        return out

    rows = [row(f"{_kind_name(m['model_kind'])} — {m['model']}", m, "pose") for m in models]
    # the heuristic pose depends on the RoIs only: every model's row holds the same figures
    # (over the targets that model scored); show the one over the most targets
    ref = max(models, key=lambda m: (m["truth_targets"], m["model"]))
    rows.append(row("old rule: straight above the pepper's top", ref, "heuristic"))
    return rows


def _cut_plot(models: list[dict]) -> str | None:
    names = [m["model"] for m in models if m["pose_cut_success_rate"] is not None]
    if not names:
        return None
    rates = [m["pose_cut_success_rate"] for m in models if m["pose_cut_success_rate"] is not None]
    ref = max(models, key=lambda m: (m["truth_targets"], m["model"]))
    names.append("old rule")
    rates.append(ref["heuristic_cut_success_rate"] or 0.0)
    fig = Figure(figsize=(5.5, 0.6 + 0.45 * len(names)), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    colours = [PALETTE[i % len(PALETTE)] for i in range(len(names) - 1)] + ["#999999"]
    y = np.arange(len(names))[::-1]
    ax.barh(y, [100 * r for r in rates], color=colours)
    for yi, r in zip(y, rates, strict=True):
        ax.text(100 * r + 1, yi, f"{100 * r:.0f}%", va="center", fontsize=8)
    ax.set_yticks(y, names, fontsize=8)
    ax.set_xlim(0, 110)
    ax.set_xlabel("estimated cut success (% of target fruit)")
    ax.grid(axis="x", alpha=0.3)
    return _figure_uri(fig)


# ---------------------------------------------------------------------------- example frames


def _spread(items: list, k: int) -> list:
    """k items evenly spaced through a sorted list (deterministic, distinct when k <= len)."""
    n = len(items)
    return [items[(2 * i + 1) * n // (2 * k)] for i in range(k)] if k else []


def _pick_examples(keys: list[tuple], success: dict[tuple, bool], n: int) -> list[tuple]:
    """A mix of cuts that succeed and fail (half each where there are enough)."""
    good = [k for k in keys if success.get(k)]
    bad = [k for k in keys if not success.get(k)]
    n_good = min(len(good), (n + 1) // 2)
    n_bad = min(len(bad), n - n_good)
    n_good = min(len(good), n - n_bad)
    return sorted(_spread(good, n_good) + _spread(bad, n_bad))


def _when(stamp_ns: int) -> str:
    """A frame's stamp for people: UTC date and time to the millisecond."""
    t = datetime.fromtimestamp(stamp_ns // 1_000_000 / 1000.0, tz=timezone.utc)
    return t.strftime("%Y-%m-%d %H:%M:%S.%f")[:-3] + " UTC"


def _project(p: Any, k: dict, scale: float) -> tuple[int, int] | None:
    x, y, z = (float(v) for v in p)
    if z <= 1e-6:
        return None
    u = (k["fx"] * x / z + k["cx"]) * scale
    v = (k["fy"] * y / z + k["cy"]) * scale
    if not (abs(u) < 1e5 and abs(v) < 1e5):
        return None
    return round(u), round(v)


def _arrow(img: np.ndarray, pos: Any, axis: Any, k: dict, scale: float, bgr: tuple) -> bool:
    if pos is None or axis is None:
        return False
    a = _project(pos, k, scale)
    b = _project(np.asarray(pos) + ARROW_M * np.asarray(axis), k, scale)
    if a is None or b is None:
        return False
    cv2.arrowedLine(img, a, b, (0, 0, 0), 5, cv2.LINE_AA, tipLength=0.3)  # dark outline
    cv2.arrowedLine(img, a, b, bgr, 2, cv2.LINE_AA, tipLength=0.3)
    cv2.circle(img, a, 4, (0, 0, 0), -1, cv2.LINE_AA)
    cv2.circle(img, a, 3, bgr, -1, cv2.LINE_AA)
    return True


def _draw_example(roi: dict, points: dict | None, det: dict) -> str:
    colour = cv2.imdecode(np.frombuffer(roi["colour_crop"], np.uint8), cv2.IMREAD_COLOR)
    if colour is None:
        raise ReportError(f"rois: colour crop of {roi['recording']} does not decode")
    h, w = colour.shape[:2]
    scale = EXAMPLE_HEIGHT_PX / max(h, 1)
    img = cv2.resize(colour, (max(1, round(w * scale)), EXAMPLE_HEIGHT_PX), cv2.INTER_LINEAR)
    box = roi["roi_box"]
    if roi["labels_crop"] is not None:  # the annotated peduncle, as a thin outline
        labels = cv2.imdecode(np.frombuffer(roi["labels_crop"], np.uint8), cv2.IMREAD_UNCHANGED)
        if labels is not None and labels.ndim == 2:
            mask = cv2.resize((labels == 1).astype(np.uint8), img.shape[1::-1], cv2.INTER_NEAREST)
            contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            cv2.drawContours(img, contours, -1, (0, 0, 0), 3, cv2.LINE_AA)  # visible on white
            cv2.drawContours(img, contours, -1, TRUTH_BGR, 1, cv2.LINE_AA)
    stage = det["point_stage"]
    if points is not None and stage is not None:
        final = np.flatnonzero(np.asarray(stage, np.uint8) >= len(STEPS))
        cols = np.asarray(points["pixel_col"], np.float64)[final] - box["x0"]
        rows = np.asarray(points["pixel_row"], np.float64)[final] - box["y0"]
        radius = max(1, round(scale / 2))
        for c, r in zip(cols, rows, strict=True):
            cv2.circle(
                img, (round((c + 0.5) * scale), round((r + 0.5) * scale)), radius, POINT_BGR, -1
            )
    k = None
    if None not in (roi["fx"], roi["fy"], roi["cx"], roi["cy"]):
        # the crop's intrinsics: the principal point moves with the crop's origin
        k = {
            "fx": roi["fx"],
            "fy": roi["fy"],
            "cx": roi["cx"] - box["x0"] + 0.5,
            "cy": roi["cy"] - box["y0"] + 0.5,
        }
    if k is not None:
        _arrow(img, det["heuristic_position"], det["heuristic_axis"], k, scale, HEURISTIC_BGR)
        _arrow(img, det["pose_position"], det["pose_axis"], k, scale, POSE_BGR)
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 6])
    if not ok:
        raise ReportError("example frame: PNG encoding failed")
    return _png_uri(buf.tobytes())


def _examples(
    storage: Storage,
    trip: str,
    split: str,
    cultivar: str,
    models: list[dict],
    best: dict,
    errors: list[dict],
    n: int,
) -> list[dict]:
    if n <= 0:
        return []
    flt = _eq("trip", trip) & _eq("split", split) & _eq("is_target", True)
    if cultivar != ALL:
        flt = flt & _eq("cultivar", cultivar)
    key_cols = ["recording", "stamp_ns", "pepper_index"]
    cands = storage.read("detections", columns=key_cols, filter=flt & _eq("model", best["model"]))
    keys = sorted({tuple(r.values()) for r in cands.to_pylist()})
    err = {
        (e["model"], e["recording"], e["stamp_ns"], e["pepper_index"]): e
        for e in errors
        if cultivar in (ALL, e["cultivar"])
    }
    success = {
        k: err[(best["model"], *k)]["cut_success"] for k in keys if (best["model"], *k) in err
    }
    chosen = _pick_examples(keys, success, n)
    if not chosen:
        return []
    recs = sorted({k[0] for k in chosen})
    near = _eq("trip", trip) & pc.field("recording").isin(recs)
    det_cols = [
        "model",
        *key_cols,
        "cultivar",
        "point_stage",
        "cluster_size",
        "pose_position",
        "pose_axis",
        "heuristic_position",
        "heuristic_axis",
    ]
    dets = storage.read("detections", columns=det_cols, filter=near & _eq("is_target", True))
    det = {
        (d["model"], d["recording"], d["stamp_ns"], d["pepper_index"]): d for d in dets.to_pylist()
    }
    roi_cols = [*key_cols, "roi_box", "fx", "fy", "cx", "cy", "colour_crop", "labels_crop"]
    rois = {
        (r["recording"], r["stamp_ns"], r["pepper_index"]): r
        for r in storage.read("rois", columns=roi_cols, filter=near).to_pylist()
    }
    pts: dict[tuple, dict] = {}
    if storage.keys("points"):
        table = storage.read("points", columns=[*key_cols, "pixel_row", "pixel_col"], filter=near)
        pts = {(r["recording"], r["stamp_ns"], r["pepper_index"]): r for r in table.to_pylist()}
    out = []
    for i, k in enumerate(chosen):
        roi = rois.get(k)
        if roi is None:
            continue
        panels = []
        for m in models:
            d = det.get((m["model"], *k))
            if d is None:
                continue
            e = err.get((m["model"], *k))
            panels.append(
                {
                    "model": m["model"],
                    "image": _draw_example(roi, pts.get(k), d),
                    "cluster": d["cluster_size"],
                    "has_pose": d["pose_position"] is not None,
                    "success": None if e is None else e["cut_success"],
                    "heuristic_success": None if e is None else e["heuristic_cut_success"],
                    "cut_error": None if e is None else e["cut_point_error_mm"],
                    "axis_error": None if e is None else e["axis_error_deg"],
                }
            )
        first = det.get((best["model"], *k), {})
        out.append(
            {
                "index": i + 1,
                "cultivar": first.get("cultivar", cultivar),
                "recording": k[0],
                "when": _when(k[1]),
                "pepper_index": k[2],
                "best_success": success.get(k),
                "panels": panels,
            }
        )
    return out


# ---------------------------------------------------------------------------- writing


def _environment() -> jinja2.Environment:
    env = jinja2.Environment(
        loader=jinja2.PackageLoader("peduncle", "templates"),
        autoescape=True,  # cultivar, trip, recording and model names are untrusted text
        undefined=jinja2.StrictUndefined,
        keep_trailing_newline=True,
        trim_blocks=True,
        lstrip_blocks=True,
    )
    env.filters.update(num=_num, pct=_pct, thousands=_thousands, kind=_kind_name)
    return env


def _detect_configs(models: list[dict], dets: list[dict]) -> list[dict]:
    """Each distinct detection configuration (filter and pose JSON) and the models using it."""
    names = {m["model"] for m in models}
    users: dict[str, set[str]] = {}
    for d in dets:
        if d["model"] in names:
            users.setdefault(d["config"], set()).add(d["model"])
    return [{"config": c, "models": sorted(users[c])} for c in sorted(users)]


def _versions(models: list[dict]) -> list[dict]:
    out = []
    for m in models:
        out.append(
            {
                "model": m["model"],
                "kind": _kind_name(m["model_kind"]),
                "version": m["model_version"],
                "train_frames": m["train_frames"],
                "threshold": m["operating_threshold"],
                "detect_hashes": m["detect_hashes"],
            }
        )
    return out


def _model_summary(m: dict) -> dict:
    keep = [c for c in HEADLINE_COLUMNS if c not in ("trip", "cultivar", "model")]
    out = {c: m.get(c) for c in keep}
    out.update(
        {
            f"{who}_{q}_{s}": m[f"{who}_{q}_{s}"]
            for who in ("pose", "heuristic")
            for q in ("centreline_error_mm", "cut_point_error_mm", "axis_error_deg")
            for s in ("median", "p90")
        }
    )
    return out


def _csv_bytes(rows: list[dict]) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(HEADLINE_COLUMNS)
    for r in rows:
        w.writerow(["" if r.get(c) is None else r.get(c) for c in HEADLINE_COLUMNS])
    return buf.getvalue().encode()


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


def _write_reports(storage: Storage, cfg: PipelineConfig, trip: str) -> ReportPaths:
    split = cfg.evaluation.split
    rows = _metrics(storage, trip, split)
    for name in ("detections", "rois"):
        _require(storage, name, trip)
    previous, previous_rows = _previous(storage, trip, split)
    dets = _survivors(storage, trip, split)
    errors: list[dict] = []
    if storage.keys("pose_errors"):
        errors = storage.read("pose_errors", filter=_eq("trip", trip) & _eq("split", split))
        errors = _clean(errors.to_pylist())
    cultivars = sorted({r["cultivar"] for r in rows} - {ALL})
    directory = f"{storage.base.rstrip('/')}/reports/{trip}"
    env = _environment()
    template = env.get_template("report.html.j2")
    config_json = json.dumps(cfg.to_dict(), indent=2, sort_keys=True)
    summary: dict[str, Any] = {
        "trip": trip,
        "split": split,
        "storage": storage.root,
        "previous_trip": previous,
        "published": PUBLISHED,
        "cultivars": {},
    }
    html_paths, csv_rows = [], []
    # matplotlib's global settings, pinned for these plots only (fonts, no SVG salt needed)
    with matplotlib.rc_context({"font.size": 9, "svg.hashsalt": "peduncle", "path.simplify": True}):
        for cultivar in [*cultivars, ALL]:
            models = [r for r in rows if r["cultivar"] == cultivar]
            if not models:
                continue
            mine = dets if cultivar == ALL else [d for d in dets if d["cultivar"] == cultivar]
            best = _best(models)
            summary_text, changes = _summary_sentences(
                cultivar, trip, split, models, previous, previous_rows
            )
            sizes = _size_variants(models)
            losses = _loss_table(mine, models)
            ctx = {
                "trip": trip,
                "cultivar": cultivar,
                "title": "all cultivars" if cultivar == ALL else cultivar,
                "split": split,
                "cultivars": cultivars,
                "summary": summary_text,
                "changes": changes,
                "headline": _headline_rows(models),
                "has_pixel": any(m["pixel_best_f1"] is not None for m in models),
                "pr_plot": _pr_plot(models),
                "sizes": sizes,
                "size_plot": _size_plot(sizes) if sizes else None,
                "examples": _examples(
                    storage, trip, split, cultivar, models, best, errors, cfg.evaluation.examples
                ),
                "n_examples": cfg.evaluation.examples,
                "losses": losses,
                "loss_plot": _loss_plot(losses) if losses else None,
                "poses": _pose_table(models),
                "cut_plot": _cut_plot(models),
                "versions": _versions(models),
                "detect_configs": _detect_configs(models, mine),
                "recordings": sorted({d["recording"] for d in mine}),
                "config_json": config_json,
                "storage_root": storage.root,
                "blade_mm": 1000.0 * cfg.evaluation.blade_width_m,
            }
            path = f"{directory}/{cultivar}.html"
            _write_atomic(storage, path, template.render(**ctx).encode())
            html_paths.append(path)
            summary["cultivars"][cultivar] = {
                "report": f"{cultivar}.html",
                "best_model": best["model"],
                "heuristic_cut_success_rate": _pose_table(models)[-1]["success"],
                "models": {m["model"]: _model_summary(m) for m in models},
                "since_previous": {
                    p["model"]: {
                        "filtered_best_f1": p["filtered_best_f1"],
                        "pose_cut_success_rate": p["pose_cut_success_rate"],
                    }
                    for p in previous_rows
                    if p["cultivar"] == cultivar
                },
            }
            csv_rows += [{"trip": trip, **m} for m in models]
    summary_path = f"{directory}/summary.json"
    data = json.dumps(_clean(summary), indent=2, sort_keys=True, allow_nan=False) + "\n"
    _write_atomic(storage, summary_path, data.encode())
    csv_path = f"{directory}/headline.csv"
    _write_atomic(storage, csv_path, _csv_bytes(csv_rows))
    _drop_stale(storage, directory, html_paths)
    return ReportPaths(html=html_paths, summary_json=summary_path, csv=csv_path)
