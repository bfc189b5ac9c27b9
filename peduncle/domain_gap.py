"""The domain gap: how a model fares on labelled colour frames of another domain (real greenhouse
images after a simulator-trained model), and how far apart the two domains' RoI colours are.

Read-only: the frames are a trip already ingested and built (``ingest-images`` then ``build``:
RoIs from the fruit polygons, pixel labels from the peduncle polygons), scored in memory with the
model's own dense pass, pixel-wise as evaluation counts colour-only RoIs (peduncle pixels against
surely-not-peduncle ones; the unlabelled ring ignored). Figures: F1 at the model's operating
threshold (chosen on its own validation split, so not on these frames) with a bootstrap interval
over frames; the best F1 over the grid and AP (optimistic: the threshold is chosen on the scored
frames); the trivial baseline "every RoI pixel is peduncle". The colour distance is the
Jensen-Shannon divergence (base 2: 0 same, 1 disjoint) between pooled HSV histograms of the
model's training RoIs and the trip's RoIs, beside the same distance between two halves of the
training RoIs (by recording), the spread within one domain.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import pyarrow.compute as pc

from . import detectors
from .codecs import decode_colour, decode_png
from .config import PipelineConfig
from .datasets import ROIS
from .detect import (
    frame_labels,
    operating_thresholds,
    pixel_counts_by_frame,
    point_key,
    threshold_grid,
)
from .detectors.common import PixelDetector
from .metrics import (
    at_threshold,
    bootstrap_samples,
    ci95,
    counts,
    f1_of_counts,
    grid_index,
    pr_curve,
)
from .pepper import rgb_to_hsv
from .splits import TRAIN
from .storage import Storage
from .training_data import learnt_from

HSV_BINS = 32
CHANNELS = ("hue", "saturation", "value")
MAX_REFERENCE_ROIS = 400  # of the training RoIs, seeded: enough for a stable histogram


class DomainGapError(ValueError):
    """The model or the trip cannot be compared (the message says why)."""


@dataclass
class DomainGap:
    model: str
    trip: str
    frames: int
    rois: int
    positives: int  # labelled peduncle pixels of the trip's RoIs
    threshold: float  # the model's raw operating threshold, as detection uses it
    threshold_from_validation: bool  # chosen on its validation split (else the config's)
    precision: float | None = None
    recall: float | None = None
    f1: float | None = None
    f1_ci95: list[float] | None = None
    best_f1: float | None = None  # optimistic bound: its threshold is chosen on these frames
    best_threshold: float | None = None
    ap: float | None = None
    baseline_f1: float | None = None  # every RoI pixel called peduncle
    trained_on_trip: bool = False  # the model saw some of these frames: not a held-out figure
    colour: dict = field(default_factory=dict)
    # why the trip's RoIs are not its frames as they are now (`catalog.stale_build_notes`:
    # images ingested or relabelled since its build were once left out unsaid: sweep 25, G1)
    warnings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)


def histograms(crops: list[np.ndarray]) -> np.ndarray:
    """(3, HSV_BINS) pooled, normalised histograms of the crops' HSV pixels (hue over 0..255)."""
    out = np.zeros((3, HSV_BINS), np.float64)
    for crop in crops:
        hsv = rgb_to_hsv(crop).reshape(-1, 3)
        for c in range(3):
            out[c] += np.bincount(hsv[:, c] // (256 // HSV_BINS), minlength=HSV_BINS)
    total = out.sum(axis=1, keepdims=True)
    return np.divide(out, total, out=np.zeros_like(out), where=total > 0)


def js_divergence(p: np.ndarray, q: np.ndarray) -> float:
    """Jensen-Shannon divergence, base 2, of two distributions."""
    m = (p + q) / 2

    def kl(a: np.ndarray) -> float:
        nz = a > 0
        return float(np.sum(a[nz] * np.log2(a[nz] / m[nz])))

    return 0.5 * kl(p) + 0.5 * kl(q)


def colour_distance(a: list[np.ndarray], b: list[np.ndarray]) -> dict[str, float]:
    """Per HSV channel and on average, the JS divergence between two sets of RGB crops."""
    ha, hb = histograms(a), histograms(b)
    d = {name: js_divergence(ha[c], hb[c]) for c, name in enumerate(CHANNELS)}
    return {**d, "mean": float(np.mean(list(d.values())))}


def _training_rois(storage: Storage, manifest: dict, seed: int) -> list[dict]:
    """Up to MAX_REFERENCE_ROIS of the model's training RoIs (seeded), with their crops."""
    parts = manifest.get("datasets", {}).get("rois", {}).get("parts", [])
    if not parts:
        return []
    rows = storage.read(
        ROIS,
        columns=["recording", "recording_sha256", "stamp_ns", "pepper_index", "colour_crop"],
        filter=pc.field("recording_sha256").isin(parts) & (pc.field("split") == TRAIN),
    ).to_pylist()
    rows.sort(key=lambda r: (r["recording_sha256"], r["stamp_ns"], r["pepper_index"]))
    if len(rows) > MAX_REFERENCE_ROIS:
        pick = np.random.default_rng(seed).choice(len(rows), MAX_REFERENCE_ROIS, replace=False)
        rows = [rows[i] for i in sorted(pick)]
    return rows


def measure(
    storage: Storage, model_ref: str, trip: str, cfg: PipelineConfig = PipelineConfig()
) -> DomainGap:
    """Score `model_ref` (a pixel detector) on the labelled RoIs of `trip`, every split, and
    measure the colour distance from its training RoIs."""
    try:
        detector = detectors.load(storage, model_ref)
    except LookupError as exc:
        raise DomainGapError(str(exc)) from exc
    if not isinstance(detector, PixelDetector):
        raise DomainGapError(
            f"{model_ref}: a {detector.kind} model scores 3D points, not colour pixels; the "
            "domain gap is measured on colour frames (miniinception, colour-only)"
        )
    manifest = detector.manifest
    rows = storage.read(
        ROIS,
        columns=["recording", "recording_sha256", "stamp_ns", "pepper_index", "roi_box"]
        + ["colour_crop", "labels_crop"],
        filter=(pc.field("trip") == trip) & pc.field("labels_crop").is_valid(),
    ).to_pylist()
    if not rows:
        raise DomainGapError(
            f"trip {trip!r} has no labelled RoIs in {storage.root}: ingest-images and build it"
        )
    rows.sort(key=lambda r: (r["recording_sha256"], r["stamp_ns"], r["pepper_index"]))
    name = f"{manifest['name']}@{manifest['version']}"
    crops = [decode_colour(r["colour_crop"], f"{trip}/{r['recording']}") for r in rows]
    labels = [
        decode_png(r["labels_crop"], np.uint8, f"{trip}/{r['recording']} labels") for r in rows
    ]
    scores = detector.score_crops(crops)
    # the operating threshold as detection takes it (a model without validation data: the
    # config's filter.threshold), in the grid as detection puts it: its figures are exact
    threshold = operating_thresholds(detector, cfg)[0]
    grid = threshold_grid(cfg, (threshold,))
    # a frame is its recording's bytes and stamp: every image has stamp 0, and names repeat
    # across cultivars (once every image was scored with the last one's scores)
    frames = sorted({(r["recording_sha256"], r["stamp_ns"]) for r in rows})
    index = {f: i for i, f in enumerate(frames)}
    per_frame = np.zeros((len(frames), len(grid), 3), np.int64)
    # counted as detection counts colour-only frames: each labelled pixel of a frame once, the
    # peduncle outside every RoI a false negative (every RoI scored per pixel, depth or not)
    frame_rows = frame_labels(storage, pc.field("trip") == trip)
    per_roi: dict = {}
    for sha in sorted({r["recording_sha256"] for r in rows}):
        mine = [(r, s) for r, s in zip(rows, scores, strict=True) if r["recording_sha256"] == sha]
        by_key = {point_key(r): s for r, s in mine}
        counted = pixel_counts_by_frame(frame_rows.get(sha, []), [r for r, _ in mine], by_key, grid)
        counted.pop(None, None)  # how many were frames without a RoI: in the counts already
        per_roi |= {(sha, k): cs for k, cs in counted.items()}
    for r, s, lab in zip(rows, scores, labels, strict=True):
        i = index[(r["recording_sha256"], r["stamp_ns"])]
        cs = per_roi.get((r["recording_sha256"], point_key(r))) or [
            counts(s >= t, lab) for t in grid
        ]
        per_frame[i] += [list(c) for c in cs]
    tp, fp, fn = per_frame.sum(axis=0).T
    positives = int(tp[0] + fn[0])
    # its fine-tuning parent's too; by bytes or by frames (images of them: sweep 19, A2)
    trained_parts = learnt_from(storage, manifest, {r["recording_sha256"] for r in rows})
    gap = DomainGap(
        model=name,
        trip=trip,
        frames=len(frames),
        rois=len(rows),
        positives=positives,
        threshold=threshold,
        threshold_from_validation=detector.threshold is not None,
        trained_on_trip=bool(trained_parts & {r["recording_sha256"] for r in rows}),
    )
    if positives:  # else recall and F1 are undefined
        curve = pr_curve(grid, tp, fp, fn)
        gap.best_f1, gap.best_threshold, gap.ap = (
            curve.best_f1,
            curve.best_threshold,
            curve.average_precision,
        )
        # at the grid's lowest threshold (0) every labelled pixel is called peduncle
        # (the labelled peduncle outside every RoI stays a false negative there)
        gap.baseline_f1 = float(f1_of_counts(np.array([tp[0], fp[0], fn[0]])))
        gap.precision, gap.recall, gap.f1 = at_threshold(curve, threshold)
        idx = bootstrap_samples(len(frames), cfg.evaluation.bootstrap_samples, cfg.evaluation.seed)
        k = grid_index(grid, threshold)
        if tp[k] + fp[k] == 0:  # nothing called peduncle: no precision (once "1.000": G2)
            gap.precision = None
        gap.f1_ci95 = list(ci95(f1_of_counts(per_frame[:, k][idx].sum(axis=1))))
    from .catalog import stale_build_notes  # the catalog imports the detection modules

    gap.warnings = [w for t, w in stale_build_notes(storage, cfg, trip).items() if t == trip]
    reference = _training_rois(storage, manifest, cfg.evaluation.seed)
    if reference:
        ref_crops = [decode_colour(r["colour_crop"], "training RoI") for r in reference]
        gap.colour = {"training_vs_trip": colour_distance(ref_crops, crops)}
        recordings = sorted({r["recording_sha256"] for r in reference})
        half = set(recordings[::2])
        a = [c for r, c in zip(reference, ref_crops, strict=True) if r["recording_sha256"] in half]
        b = [
            c
            for r, c in zip(reference, ref_crops, strict=True)
            if r["recording_sha256"] not in half
        ]
        if a and b:  # the spread within the training domain, to read the distance against
            gap.colour["within_training"] = colour_distance(a, b)
    return gap
