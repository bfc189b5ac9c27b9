"""The report's figures (matplotlib), each as a PNG data URI the page embeds. The same figure
gives the same bytes: no Software or date metadata, and `pinned_style` pins matplotlib's settings."""

from __future__ import annotations

import base64
import contextlib
import io
import math

import matplotlib
import numpy as np
from matplotlib.figure import Figure

from ..detectors import display_name
from ..method import PUBLISHED
from .tables import heuristic_reference

PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf"]


def pinned_style() -> contextlib.AbstractContextManager:
    """matplotlib's global settings, pinned for these plots only (fonts, no SVG salt needed)."""
    return matplotlib.rc_context(
        {"font.size": 9, "svg.hashsalt": "peduncle", "path.simplify": True}
    )


def png_uri(data: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def figure_uri(fig: Figure) -> str:
    buf = io.BytesIO()
    # no Software/date metadata: the same figure gives the same bytes
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
    return png_uri(buf.getvalue())


CURVES = (  # (stage, line style, colour, legend): the pixel-wise curve of colour-only RoIs last
    ("raw", "--", PALETTE[0], "before filtering"),
    ("filtered", "-", PALETTE[1], "after filtering"),
    ("pixel", "-.", PALETTE[2], "pixel-wise, colour-only RoIs"),
)


def pr_plot(models: list[dict]) -> str:
    """Precision-recall curves, one panel per model: point-wise before and after filtering
    (RoIs with depth), pixel-wise (colour-only RoIs: no filter), each where it exists; a
    curve with nothing labelled peduncle (no recall) is not drawn, and a panel with no curve
    says so."""
    n = len(models)
    cols = min(n, 2)
    rows = math.ceil(n / cols)
    fig = Figure(figsize=(4.6 * cols, 3.8 * rows), layout="constrained")
    for i, m in enumerate(models):
        ax = fig.add_subplot(rows, cols, i + 1)
        drawn = 0
        for stage, style, colour, name in CURVES:
            p, r, f1 = (m.get(f"{stage}_{c}") for c in ("precision", "recall", "f1"))
            if p is None or r is None or f1 is None or m.get(f"{stage}_best_f1") is None:
                continue
            ax.plot(
                r,
                p,
                style,
                color=colour,
                lw=1.6,
                label=f"{name} (best F1 {m[f'{stage}_best_f1']:.2f})",
            )
            j = int(np.argmax(np.asarray(f1, np.float64)))
            ax.plot([r[j]], [p[j]], "o", color=colour, ms=5)
            drawn += 1
        for level in (0.2, 0.4, 0.6, 0.8):  # iso-F1 lines help read the curves
            rr = np.linspace(level / (2 - level) + 1e-6, 1, 100)
            ax.plot(rr, level * rr / (2 * rr - level), ":", color="#bbbbbb", lw=0.8)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("recall")
        ax.set_ylabel("precision")
        ax.set_title(f"{display_name(m['model_kind'])} — {m['model']}", fontsize=10)
        ax.grid(alpha=0.3)
        if drawn:
            ax.legend(loc="lower left", fontsize=8)
        else:
            ax.text(
                0.5,
                0.5,
                "nothing labelled peduncle:\nno curve",
                ha="center",
                va="center",
                transform=ax.transAxes,
                color="#777777",
            )
    return figure_uri(fig)


SIZE_SERIES = (  # (size_variants' column, style, legend)
    ("filtered_f1", "-o", "after filtering"),
    ("raw_f1", "--s", "before filtering"),
    ("pixel_f1", "-.^", "pixel-wise, colour-only RoIs"),
)


def size_plot(sizes: list[dict]) -> str:
    """F1 against training frames (`tables.size_variants`: ours at the thresholds chosen on
    validation), beside the study's (at its best thresholds)."""
    fig = Figure(figsize=(6.0, 3.6), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    groups = sorted({s["group"] for s in sizes})
    for i, g in enumerate(groups):
        pts = [s for s in sizes if s["group"] == g]
        x = [s["train_frames"] for s in pts]
        for stage, style, what in SIZE_SERIES:
            y = [np.nan if s.get(stage) is None else s[stage] for s in pts]
            if all(np.isnan(y)):  # a colour-only page has no point-wise F1, a depth one no pixel
                continue
            ax.plot(x, y, style, color=PALETTE[i % len(PALETTE)], label=f"{g}, {what}", ms=5)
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
    ax.set_ylabel("F1 (ours: validation threshold)")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    return figure_uri(fig)


def loss_plot(losses: list[dict]) -> str:
    """Points left after each filter step (`tables.loss_table`), one bar per model."""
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
    return figure_uri(fig)


def cut_plot(models: list[dict]) -> str | None:
    """Estimated cut success per model and for the old rule (None when nothing was estimated)."""
    names = [m["model"] for m in models if m["pose_cut_success_rate"] is not None]
    if not names:
        return None
    rates = [m["pose_cut_success_rate"] for m in models if m["pose_cut_success_rate"] is not None]
    names.append("old rule")
    rates.append(heuristic_reference(models)["heuristic_cut_success_rate"] or 0.0)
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
    return figure_uri(fig)


TREND_PANELS = (  # ((column, label, style) per series, the panel's y label)
    (
        (
            ("raw_f1_at_operating", "F1 before filtering", "--s"),
            ("filtered_f1_at_operating", "F1 after filtering", "-o"),
            ("pixel_f1_at_operating", "pixel F1 (colour-only RoIs)", "-.^"),
        ),
        "F1 (validation threshold)",
    ),
    (
        (
            ("pose_cut_success_rate", "cut success", "-o"),
            ("heuristic_cut_success_rate", "old rule", ":^"),
        ),
        "estimated cut success",
    ),
)


def trend_plot(rows: list[dict]) -> str:
    """A model's headline figures over trips (`trends.trend_rows`, in date order): F1 before
    and after the filter and pixel-wise (colour-only RoIs), and cut success beside the old
    rule's, each with the 95% interval of its trip's report as a bar where there is one; a
    series with no figure on any trip is left out (a panel with none says so)."""
    fig = Figure(figsize=(8.0, 3.2), layout="constrained")
    x = np.arange(len(rows), dtype=np.float64)
    for i, (series, ylabel) in enumerate(TREND_PANELS):
        ax = fig.add_subplot(1, 2, i + 1)
        drawn = 0
        for j, (column, label, style) in enumerate(series):
            colour = PALETTE[2 * i + j]
            xs = x + (j - 0.5) * 0.08  # side by side: the intervals must not hide each other
            y = [np.nan if r.get(column) is None else r[column] for r in rows]
            if all(np.isnan(y)):
                continue
            ax.plot(xs, y, style, color=colour, label=label, ms=4, lw=1.4)
            drawn += 1
            for xi, r in zip(xs, rows, strict=True):
                ci = r.get(f"{column}_ci95")
                if ci and None not in ci:
                    ax.vlines(xi, ci[0], ci[1], color=colour, lw=1.0, alpha=0.7)
        ax.set_xticks(x, [r["trip"] for r in rows], rotation=30, ha="right", fontsize=7)
        ax.set_xlim(-0.5, len(rows) - 0.5)
        ax.set_ylim(0, 1.02)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if drawn:
            ax.legend(fontsize=7, loc="lower left")
        else:
            ax.text(
                0.5,
                0.5,
                "not measured on these trips",
                ha="center",
                va="center",
                transform=ax.transAxes,
                color="#777777",
            )
    return figure_uri(fig)
