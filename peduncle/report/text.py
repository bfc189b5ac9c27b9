"""Words for people: numbers as the page shows them (the template's filters) and the summary's
plain-language sentences."""

from __future__ import annotations

import math
from typing import Any

from ..detectors import ALL_CULTIVARS, display_name, model_cultivar


def num(value: Any, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    if isinstance(value, int):
        return f"{value:,}"
    return f"{value:.{digits}f}"


def pct(value: Any) -> str:
    return "–" if value is None else f"{100.0 * value:.0f}%"


def interval(value: Any, pct: bool = False) -> str:
    """A 95% interval as "[lo, hi]" (percentages when `pct`); nothing when there is none."""
    if not value or any(v is None for v in value):
        return ""
    lo, hi = value
    return f"[{100 * lo:.0f}-{100 * hi:.0f}%]" if pct else f"[{lo:.3f}, {hi:.3f}]"


def thousands(value: Any) -> str:
    return "–" if value is None else f"{value:,.0f}"


def page_title(cultivar: str) -> str:
    """What a page (or a link to it) calls its cultivar."""
    return "all cultivars" if cultivar == ALL_CULTIVARS else cultivar


def best_model(models: list[dict]) -> dict:
    """The model a grower would use, chosen on the validation split (never on the figures the
    report shows): the highest validation F1 after the filter, then the raw one, then by name;
    models without validation figures (trained before they were stored) come last. On the
    all-cultivars page, a model of every cultivar where there is one: a cultivar model's figures
    there are of its cultivar alone (once the index's best for all cultivars: sweep 24, F3)."""

    def key(m: dict) -> tuple:
        vf, v = m.get("validation_filtered_f1"), m.get("validation_f1")
        return (-1.0 if vf is None else vf, -1.0 if v is None else v, m["model"])

    every = [
        m for m in models if m.get("cultivar") != ALL_CULTIVARS or not model_cultivar(m["model"])
    ]
    return max(every or models, key=key)


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def validated(m: dict) -> bool:
    """Whether a model has validation figures (its thresholds were chosen on validation)."""
    return m.get("validation_filtered_f1") is not None or m.get("validation_f1") is not None


def _chosen(best: dict) -> str:
    """How the summary names the best model: chosen on validation, or on nothing (no model
    had validation figures: then the last by name, and the page says so)."""
    name = f"{display_name(best['model_kind'])} ({best['model']})"
    if not validated(best):
        return f"The detector {name} (no model has validation figures to choose by)"
    return f"The detector that did best on the validation recordings, {name},"


def split_note(split: str) -> str:
    """What the evaluated split's frames are, for the pages' headers."""
    if split == "test":
        return "frames held out from training"
    if split == "all":
        return "every frame, the training ones included: optimistic"
    return f"frames the models were {'trained' if split == 'train' else 'tuned'} on: optimistic"


def _frames_of(split: str, noun: str) -> str:
    """'the images held out from training (the test split)', or what another split holds."""
    if split == "test":
        return f"the {noun} held out from training (the test split)"
    return f"the {noun} of the {split} split ({split_note(split)})"


def _unlabelled(coverage: dict, noun: str) -> list[str]:
    """What the F1 figures leave out: the page's frames with RoIs but no labels (sweep 16, M1:
    the count of frames included them unsaid)."""
    n = coverage.get("unlabelled_frames") or 0
    if not n:
        return []
    return [f"{n} of these {noun} carry no peduncle labels, so no F1 figure covers them."]


def _colour_only_sentences(
    who: str, trip: str, split: str, best: dict, coverage: dict
) -> list[str]:
    """The summary of a colour-only page: what was measured (pixels inside the RoIs), nothing
    about points, poses or cuts."""
    out = [
        f"This report covers {who} on trip {trip}, using {_frames_of(split, 'images')}: "
        f"{_count(best['frames'], 'colour image')} without depth "
        f"(colour-only), with {_count(best['fruit_seen'], 'fruit region')} of interest, "
        f"{best.get('targets_with_roi', best['targets'])} of them target fruit.",
        "Without depth there are no 3D points: no peduncle was located in 3D, no cutting pose "
        'was estimated and no cut could be checked (see "What cannot be measured without '
        'depth" above).',
    ]
    out += _unlabelled(coverage, "images")
    f1, oracle = best.get("pixel_f1_at_operating"), best.get("pixel_best_f1")
    p, r = best.get("pixel_precision_at_operating"), best.get("pixel_recall_at_operating")
    if f1 is None:
        out.append(
            f"{_chosen(best)} was run on these regions of interest, but none of their pixels is "
            "labelled peduncle, so pixel-wise F1 and recall are undefined here."
        )
    else:
        chosen = " (chosen on the validation recordings)" if validated(best) else ""
        bound = (
            ""
            if oracle is None
            else f"; {oracle:.2f} at the best threshold for this trip, an optimistic bound"
        )
        out.append(
            f"{_chosen(best)} picks out the peduncle's pixels inside the fruit's regions of "
            f"interest with a pixel-wise F1 (1 is perfect) of {f1:.2f} at its operating "
            f"threshold{chosen}, precision {num(p, 2)} and recall {num(r, 2)}{bound}. "
            "Pixel-wise figures are not comparable with the published study's (0.30 to 0.63), "
            "which are point-wise after its 3D filter."
        )
    return out


def partial_models(models: list[dict], rows: list[dict], cultivars: list[str]) -> list[str]:
    """A sentence per model of the all-cultivars page that has results for some of the trip's
    cultivars only (one trained on one cultivar): its figures there are of those alone."""
    out = []
    for m in models:
        covered = sorted(
            {r["cultivar"] for r in rows if r["model"] == m["model"]} - {ALL_CULTIVARS}
        )
        missing = [c for c in cultivars if c not in covered]
        if covered and missing:
            out.append(
                f"{m['model']} has results for {', '.join(covered)} only, not "
                f"{', '.join(missing)}: its figures on this page are of "
                f"{'that cultivar' if len(covered) == 1 else 'those cultivars'} alone, not of "
                "all cultivars together."
            )
    return out


def other_cultivar_models(models: list[dict], rows: list[dict]) -> list[str]:
    """A sentence per cultivar model scored on recordings of another cultivar (detect asked
    for it: `--cultivar`, or a trip without its own): its figures there are of a model that
    never saw that cultivar, and its all-cultivars row mixes them (once unsaid: sweep 23, E5)."""
    out = []
    for m in models:  # the page's rows: on its own cultivar's page a model is in its place
        own = model_cultivar(m["model"])
        others = sorted(
            {r["cultivar"] for r in rows if r["model"] == m["model"]} - {ALL_CULTIVARS, own}
        )
        if own and others and m["cultivar"] != own:
            out.append(
                f"{m['model']} was trained on {own} only: its figures on {', '.join(others)} "
                "are of a model that never saw that cultivar."
            )
    return out


def retrain_models(models: list[dict], changed: dict[tuple[str, str], int]) -> list[str]:
    """A sentence per model whose training or validation rows changed since it was trained
    (`changed`: (model, version) -> how many recordings): its validation figures, and the
    choice of the best model made on them, are of data no longer stored."""
    return [
        f"{m['model']} learnt from {n} recording(s) whose rows have changed since (labels "
        "corrected, rebuilt): its validation figures, and the choice of the best model made on "
        "them, are of the old data; train it again, then detect and evaluate."
        for m in models
        if (n := changed.get((m["model"], m["model_version"])))
    ]


def deleted_models(models: list[dict], stored: set[tuple[str, str]]) -> list[str]:
    """A sentence per model whose evaluated version is no longer stored (`stored`: the
    (model, version)s that are): its figures stay, but nothing can detect with it again."""
    return [
        f"{m['model']}@{m['model_version']} is no longer stored (deleted since it was "
        "evaluated): its figures stay on this page, but it can neither detect nor be checked "
        "again."
        for m in models
        if (m["model"], m["model_version"]) not in stored
    ]


def detection_versions(dets: list[dict]) -> dict[str, dict[str, list[str]]]:
    """Per model, the versions its detections on a page are of, each with its cultivars."""
    by: dict[str, dict[str, set[str]]] = {}
    for d in dets:
        by.setdefault(d["model"], {}).setdefault(d["model_version"], set()).add(d["cultivar"])
    return {m: {v: sorted(c) for v, c in sorted(vs.items())} for m, vs in sorted(by.items())}


def mixed_versions(dets: list[dict], trip: str) -> list[str]:
    """A sentence per model whose detections on a page are of more than one version (one
    cultivar detected again with a newer one, `run reprocess-cultivar`): its figures pool them
    under one version's name, once without a word."""
    from .tables import versions_cell

    return [
        f"{m}'s figures on this page pool the detections of {len(v)} versions ("
        + versions_cell(v)
        + f"): detect the trip again with one (`peduncle detect --model {m} --trip {trip}`), "
        "then evaluate."
        for m, v in detection_versions(dets).items()
        if len(v) > 1
    ]


def summary_sentences(
    cultivar: str,
    trip: str,
    split: str,
    models: list[dict],
    previous: str | None,
    previous_rows: list[dict],
    coverage: dict | None = None,
) -> tuple[list[str], list[str]]:
    """The plain-language summary and the 'since the previous trip' sentences; `coverage`
    (`tables.depth_coverage`) words a colour-only page for what was measured, and a mixed one
    says which fruit had no depth."""
    best = best_model(models)
    who = "all cultivars together" if cultivar == ALL_CULTIVARS else f"cultivar {cultivar}"
    kind = (coverage or {}).get("kind")
    if kind == "colour-only":
        out = _colour_only_sentences(who, trip, split, best, coverage or {})
    else:
        out = _depth_sentences(who, trip, split, best, coverage or {})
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
            f1, before_f1 = m["filtered_f1_at_operating"], p.get("filtered_f1_at_operating")
            if f1 is not None and before_f1 is not None:
                parts.append(f"filtered F1 {before_f1:.2f} → {f1:.2f} ({f1 - before_f1:+.2f})")
            f1, before_f1 = m.get("pixel_f1_at_operating"), p.get("pixel_f1_at_operating")
            if f1 is not None and before_f1 is not None:
                parts.append(f"pixel F1 {before_f1:.2f} → {f1:.2f} ({f1 - before_f1:+.2f})")
            if m["pose_cut_success_rate"] is not None and p["pose_cut_success_rate"] is not None:
                d = 100.0 * (m["pose_cut_success_rate"] - p["pose_cut_success_rate"])
                parts.append(
                    f"estimated cut success {pct(p['pose_cut_success_rate'])} → "
                    f"{pct(m['pose_cut_success_rate'])} ({d:+.0f} points)"
                )
            changes.append(
                f"{m['model']}: " + ("; ".join(parts) if parts else "no comparable figures") + "."
            )
        if not before:
            changes = [f"The previous trip ({previous}) has no results for {who}."]
        else:
            changes.insert(0, f"Since the previous trip ({previous}):")
    return out, changes


def _depth_sentences(who: str, trip: str, split: str, best: dict, coverage: dict) -> list[str]:
    """The summary of a page whose RoIs have depth (all, or some: a mixed page also says what
    the colour-only ones gave)."""
    # `targets`: every target fruit, those the pepper detector missed too (`tables.full_counts`)
    seen = best.get("targets_with_roi", best["targets"])
    missed = best["targets"] - seen
    out = [
        f"This report covers {who} on trip {trip}, using {_frames_of(split, 'frames')}: "
        f"{best['frames']} camera close-ups in which the robot saw "
        f"{best['fruit_seen']} fruit, {seen} of them the fruit it was sent to pick"
        + (
            f"; the pepper detector missed {missed} more such fruit (no region of interest: "
            "no pose, a failed cut)."
            if missed > 0
            else "."
        ),
        f"{_chosen(best)} located a peduncle (the stalk to cut) on "
        f"{best['peduncles_found']} of "
        + (f"the {best['targets']} target fruit." if missed > 0 else f"those {seen} fruit."),
    ]
    out += _unlabelled(coverage, "close-ups")
    if coverage.get("kind") == "mixed":
        n, k = coverage["rois_without_depth"], coverage.get("targets_without_depth")
        targets = "" if not k else f", {k} of them target fruit (which could get no pose),"
        out.append(
            f"{n} of the regions of interest{targets} have no depth (colour-only): they are "
            "measured pixel-wise only."
        )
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
            f"estimates would succeed on about {pct(cut)} of the target fruit "
            f"({round(cut * n)} of {n}), {compare} the robot's old rule of cutting straight "
            f"above the top of the pepper ({pct(old)})."
        )
        if lacking := best.get("frames_without_truth"):  # once unsaid (sweep 22, D1)
            out.append(
                f"{lacking} of the frames scored have no such ground truth: the cut figures "
                "leave out their target fruit (a recording evaluated without its truth; "
                "`peduncle evaluate --ground-truth` counts them)."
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
    f1, oracle = best["filtered_f1_at_operating"], best["filtered_best_f1"]
    if f1 is not None and oracle is not None:
        out.append(
            f"How well it picks out the peduncle's points (F1, where 1 is perfect) is "
            f"{f1:.2f} after filtering, at the threshold chosen on the validation recordings "
            f"({oracle:.2f} at the best threshold for this trip, an optimistic bound); the "
            "published study measured 0.30 to 0.63 (its best thresholds) on real greenhouse "
            "data. Our figures come from this trip's own recordings."
        )
    pixel = best.get("pixel_f1_at_operating")
    if coverage.get("kind") == "mixed" and pixel is not None:
        out.append(
            f"Inside the regions of interest without depth, its pixel-wise F1 is {pixel:.2f} "
            "at its operating threshold (section 2)."
        )
    return out
