"""Leakage guard: a detector trained on shuffled labels must do no better on held-out data than
the trivial rule, and the same pipeline on the real labels must (the positive control).

Two tiny simulated trips: the training trip (3 recordings: 2 train, 1 validation) and a held-out
trip a week later with fresh seeds, built as the `test` split. In a copy of the built storage
the labels of the train *and* validation splits are shuffled; the test split keeps its real
labels. Every figure comes from the pipeline's own functions (train, detect, evaluate), on the
held-out trip's RoIs, at the model's operating thresholds and (PFH-SVM, colour-only) at the best
grid threshold.

The trivial rule is "every RoI point is peduncle": the grid's first threshold is 0 and every score
is >= 0, so it is `raw_f1[0]` of the metrics row (also computed here from the labels alone; the
peduncle pixels without depth are false negatives for it as for every detector); a constant
score's best F1 over the grid is the same. After the 5-step filter the reference is the filter
run on a constant score, `filtered_f1[0]`: the filter's geometry (3D box, pepper points, largest
cluster) uses no label and already beats the raw rule on its own.

Also exact checks, free of chance: with the held-out labels flipped, training gives the same
model (files, thresholds, version) and detection the same scores, filter and poses. These are
what catch a threshold chosen on the test split, test RoIs in training or labels read by
scoring for certain; the statistical guard checks the end-to-end figures.
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pytest

from peduncle import artefacts, detectors
from peduncle import build as B
from peduncle import detect as D
from peduncle import evaluation as EV
from peduncle import train as T
from peduncle import training_data as TD
from peduncle.codecs import decode_png, encode_png
from peduncle.config import PipelineConfig
from peduncle.datasets import DETECTIONS, POINTS, ROIS
from peduncle.ingest.recordings import IngestOptions, ingest_paths
from peduncle.metrics import NEGATIVE, POSITIVE
from peduncle.roi import Box
from peduncle.sim.trip import TripSpec, write_trip
from peduncle.splits import TEST, TRAIN, VALIDATION
from peduncle.storage import Storage

pytestmark = pytest.mark.slow  # about 2-3 minutes on 2 cores: CI runs it after `make test`

TRAIN_TRIP = TripSpec(
    cultivars=("ducati",),
    sites=("cleveland", "giru"),
    recordings=3,  # two go to training, one to validation
    frames_per_recording=8,  # the scenes' clutter needs more than 8 training frames to learn from
    seed=5,
    date="2026-03-02",
)
HELD_OUT_TRIP = TripSpec(
    cultivars=("ducati",),
    sites=("cleveland", "giru"),
    recordings=3,
    frames_per_recording=4,
    seed=23,
    date="2026-03-09",
)
FAST = [
    # small enough to train in seconds, large enough to learn from the real labels (the control)
    "miniinception.working_size=40",
    "miniinception.epochs=8",
    "miniinception.lr=0.003",
    "miniinception.threads=1",  # a shared machine; also what makes two fits bit-identical
    "svm.c_grid=[1.0, 10.0]",
    "svm.gamma_grid=[0.03, 0.1]",
    "svm.cv_sample_per_class=100",
    "svm.sample_per_class=300",
    "svm.threads=1",
]
KINDS = ["pfh-svm", "colour-only", "miniinception"]
# A model fitted to noise is still a random function of the features, and by chance it can rank
# the held-out peduncle points above the rest (one of eight shuffles of PFH-SVM reached twice the
# trivial F1 while measuring this): PFH-SVM and colour-only are trained on three shuffles and
# the median is compared (a leak lifts every shuffle alike). MiniInception, the slow one, on one:
# at its operating thresholds every shuffle measured gave exactly the trivial F1 (7 of 7).
SHUFFLES = (0, 1, 2)
SHUFFLES_OF = {"pfh-svm": SHUFFLES, "colour-only": SHUFFLES, "miniinception": SHUFFLES[:1]}
# The figures each kind's guard checks. Not MiniInception's best over the grid: a convolutional
# net's output is spatially structured even when fitted to noise (or untrained), and the RoI,
# cut around the pepper, puts the peduncle in the same place (top centre), so a threshold tuned
# on the held-out labels finds label-free information there. Measured on these trips (trivial
# 0.070): untrained nets 0.070 / 0.099 / 0.163 exact best, "column near the centre" alone 0.166,
# MiniInception on shuffled labels 0.216 / 0.215 / 0.070, on the real ones 0.241.
CHECKED = {
    "pfh-svm": ("raw_at_operating", "raw_best", "filtered_at_operating"),
    "colour-only": ("raw_at_operating", "raw_best", "filtered_at_operating"),
    "miniinception": ("raw_at_operating", "filtered_at_operating"),
}
TOLERANCE = 0.03  # F1 above the trivial rule that a shuffled model may reach by chance
# The positive control: F1 above the trivial rule the real labels must give, per kind and figure,
# on what each kind learns at this budget (and every shuffle cleared by TOLERANCE). Measured on
# the simulator with node clutter, the stereo window and fruit resting on the stem (2026-12-16;
# trivial 0.029 raw, 0.062 filtered): PFH-SVM +0.07 raw (+0.09 grid best), +0.14 filtered;
# colour-only +0.045 raw (after the filter it falls below the filter's own figure);
# MiniInception nothing (0.025 raw at 16 frames, 8 epochs, on the scenes before the stem
# change): no control, so for it only the exact checks below have power (a larger budget would
# restore it, at minutes of CI). On an AMD EPYC the same seeds give other scenes (numpy's SIMD
# sin/cos/exp differ in the last bits by CPU, and the trip is tiny): trivial 0.024 raw and
# filtered, PFH-SVM +0.059 raw (+0.080 best), +0.088 filtered, so the filtered margin is the raw
# one (0.1 was set from the one machine above); every shuffle still within 0.004 of the rule.
CONTROL_MARGIN = {
    "pfh-svm": {"raw_at_operating": 0.05, "raw_best": 0.05, "filtered_at_operating": 0.05},
    "colour-only": {"raw_at_operating": 0.03, "raw_best": 0.03},
}


# ------------------------------------------------------------------------------ data


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    """The storage root with both trips ingested and built (never modified: tests copy it)."""
    out = tmp_path_factory.mktemp("leakage")
    for name, spec in (("train-trip", TRAIN_TRIP), ("held-out-trip", HELD_OUT_TRIP)):
        write_trip(out / name, spec)
    s = Storage(out / "storage")
    trip = out / "train-trip"
    ingest_paths([trip / "recordings"], s, IngestOptions(annotations=str(trip / "annotations")))
    B.build(s, fruit_labels=trip / "ground_truth")
    trip = out / "held-out-trip"
    ingest_paths([trip / "recordings"], s, IngestOptions(annotations=str(trip / "annotations")))
    B.build(s, forced_split=TEST)
    return Path(s.root)


def copy_of(built: Path, tmp_path_factory, name: str) -> Storage:
    dest = tmp_path_factory.mktemp(name) / "storage"
    shutil.copytree(built, dest)
    return Storage(dest)


def rewrite_labels(storage: Storage, split: str, relabel) -> None:
    """Replace the label masks of every annotated RoI of `split`: `relabel(masks)` gets the
    decoded `labels_crop` masks of the split's RoIs (sorted by key) and returns new ones of the
    same shapes. Each RoI's points take the new labels of their pixels, as build gives them
    (the `rois` and `points` parts are rewritten through the Storage API; build hashes kept)."""
    rois = sorted(
        storage.read(ROIS, filter=pc.field("split") == split).to_pylist(),
        key=lambda r: (r["recording_sha256"], r["stamp_ns"], r["pepper_index"]),
    )
    annotated = [r for r in rois if r["labels_crop"] is not None]
    assert annotated, f"no annotated RoIs in the {split} split"
    masks = relabel([decode_png(r["labels_crop"], np.uint8, "labels") for r in annotated])
    new = {}
    for r, mask in zip(annotated, masks, strict=True):
        r["labels_crop"] = encode_png(np.ascontiguousarray(mask, np.uint8))
        new[(r["recording_sha256"], r["stamp_ns"], r["pepper_index"])] = (mask, Box(**r["roi_box"]))
    for sha in sorted({r["recording_sha256"] for r in rois}):
        mine = [r for r in rois if r["recording_sha256"] == sha]
        points = storage.read(POINTS, filter=pc.field("recording_sha256") == sha).to_pylist()
        for p in points:
            if p["label"] is not None:
                mask, box = new[(sha, p["stamp_ns"], p["pepper_index"])]
                rows, cols = (
                    np.asarray(p["pixel_row"]) - box.y0,
                    np.asarray(p["pixel_col"]) - box.x0,
                )
                p["label"] = mask[rows, cols].tolist()
        where = {"cultivar": mine[0]["cultivar"], "trip": mine[0]["trip"]}
        storage.replace(POINTS, sha, points, **where)  # points first, as build writes them
        storage.replace(ROIS, sha, mine, **where)


def shuffled_masks(seed: int):
    """One permutation of the label values over every labelled pixel of all the split's RoIs
    together: the set of labelled pixels and the split's class counts stay, but which pixel is
    peduncle is random. (A permutation within each RoI would keep each RoI's share of peduncle,
    which is real information a model could learn: a RoI that looks like a target holds more.)"""

    def relabel(masks: list[np.ndarray]) -> list[np.ndarray]:
        values = np.concatenate([m[m > 0] for m in masks])
        values = np.random.default_rng(seed).permutation(values)
        out, i = [], 0
        for m in masks:
            m = m.copy()
            n = int((m > 0).sum())
            m[m > 0] = values[i : i + n]
            out.append(m)
            i += n
        return out

    return relabel


def flipped_masks(masks: list[np.ndarray]) -> list[np.ndarray]:
    """Peduncle and negative swapped (unlabelled kept): labels as wrong as they can be."""
    return [np.choose(m, [0, NEGATIVE, POSITIVE]).astype(np.uint8) for m in masks]


@pytest.fixture(scope="module")
def real(built, tmp_path_factory) -> Storage:
    return copy_of(built, tmp_path_factory, "real")


@pytest.fixture(scope="module")
def shuffled(built, tmp_path_factory) -> dict[int, Storage]:
    """Per shuffle seed, a copy whose train and validation labels are shuffled.

    Validation is shuffled too: it picks both operating thresholds and MiniInception's best
    epoch, and those choices on real labels are a small, legitimate channel of real information
    (picking the threshold, or the epoch, at which a random function happens to match the
    labels), so the guard would then allow more than chance. With no real label anywhere in
    what training reads, any figure above the trivial rule is chance or a leak.

    The price: on shuffled validation the best threshold is about "everything is peduncle", so
    the F1 at the operating thresholds is near the trivial one even for a model that did learn
    from leaked data. The guard therefore checks the best F1 over the grid as well (threshold
    tuned on the held-out labels: the optimistic bound), which only informative scores lift
    (PFH-SVM and colour-only: see CHECKED), and the exact test below checks every kind.
    The `frames` dataset keeps its real labels: training does not read it (docs/models.md).
    """
    out = {}
    for seed in SHUFFLES:
        s = copy_of(built, tmp_path_factory, f"shuffled-{seed}")
        for split in (TRAIN, VALIDATION):
            rewrite_labels(s, split, shuffled_masks(seed))
        out[seed] = s
    return out


@pytest.fixture(scope="module")
def cfg() -> PipelineConfig:
    return PipelineConfig.load(None, FAST)


# ------------------------------------------------------------------------------ runs


_RUNS: dict[tuple[str, str], tuple[T.TrainResult, dict]] = {}


def held_out(storage: Storage, kind: str, cfg: PipelineConfig) -> tuple[T.TrainResult, dict]:
    """Train `kind` (seed 0), detect every RoI, evaluate the test split: the training result and
    the held-out trip's metrics row for all cultivars (cached per storage and kind)."""
    key = (str(storage.root), kind)
    if key not in _RUNS:
        result = T.train(kind, storage, cfg, TD.TrainRequest(seed=0))
        D.detect(storage, result.ref, cfg)
        rows = [
            m
            for m in EV.evaluate(storage, cfg, model=result.name)
            if m["trip"] == HELD_OUT_TRIP.trip_name and m["cultivar"] == EV.ALL
        ]
        assert len(rows) == 1 and rows[0]["split"] == TEST
        _RUNS[key] = result, rows[0]
    return _RUNS[key]


def trivial_f1(storage: Storage) -> float:
    """F1 of "every point is peduncle" over the held-out RoIs, from the labels alone: every
    labelled point predicted; a peduncle pixel without a point is missed (no ground truth is
    ingested here, so no missed target adds to it)."""
    sel = pc.field("split") == TEST
    crops = {
        (r["recording_sha256"], r["stamp_ns"], r["pepper_index"]): r["labels_crop"]
        for r in storage.read(ROIS, filter=sel).to_pylist()
    }
    tp = fp = fn = 0
    for p in storage.read(POINTS, filter=sel).to_pylist():
        if not p["n_points"] or p["label"] is None:
            continue
        y = np.asarray(p["label"])
        mask = decode_png(
            crops[(p["recording_sha256"], p["stamp_ns"], p["pepper_index"])], np.uint8, "l"
        )
        tp += int((y == POSITIVE).sum())
        fp += int((y == NEGATIVE).sum())
        fn += int((mask == POSITIVE).sum()) - int((y == POSITIVE).sum())
    return 2 * tp / (2 * tp + fp + fn)


def figures(row: dict) -> dict[str, float]:
    return {
        "raw_at_operating": row["raw_f1_at_operating"],
        "raw_best": row["raw_best_f1"],
        "filtered_at_operating": row["filtered_f1_at_operating"],
    }


def references(row: dict) -> dict[str, float]:
    """The trivial rule for each figure: a constant score, raw and through the filter."""
    assert row["grid"][0] == 0.0
    return {
        "raw_at_operating": row["raw_f1"][0],
        "raw_best": row["raw_f1"][0],
        "filtered_at_operating": row["filtered_f1"][0],
    }


def table(kind: str, rows: dict[str, dict]) -> str:
    lines = [f"{kind}: held-out F1 (trivial rule {references(next(iter(rows.values())))})"]
    lines += [f"  {name}: {figures(r)}" for name, r in rows.items()]
    return "\n".join(lines)


# ------------------------------------------------------------------------------ tests


def test_the_shuffle_moves_training_labels_only(built, real, shuffled):
    s = shuffled[SHUFFLES[0]]

    def masks(storage, split):
        t = storage.read(ROIS, filter=pc.field("split") == split).to_pylist()
        t.sort(key=lambda r: (r["recording_sha256"], r["stamp_ns"], r["pepper_index"]))
        return [decode_png(r["labels_crop"], np.uint8, "l") for r in t if r["labels_crop"]]

    for split in (TRAIN, VALIDATION):
        before, after = masks(real, split), masks(s, split)
        a, b = (
            np.concatenate([m.ravel() for m in before]),
            np.concatenate([m.ravel() for m in after]),
        )
        assert np.array_equal(a > 0, b > 0)  # the same pixels labelled
        assert np.array_equal(np.bincount(a, minlength=3), np.bincount(b, minlength=3))
        pos = a == POSITIVE
        assert pos.any() and (b[pos] == POSITIVE).mean() < 0.2  # peduncle pixels moved
        # across RoIs: their shares of peduncle change too
        assert [int((m == 1).sum()) for m in before] != [int((m == 1).sum()) for m in after]
    # the held-out labels are the real ones, byte for byte
    for name in (ROIS, POINTS):
        cols = ["recording_sha256", "stamp_ns", "pepper_index", "split"]
        cols += ["labels_crop"] if name == ROIS else ["label"]
        rows = [
            sorted(
                st.read(name, columns=cols, filter=pc.field("split") == TEST).to_pylist(),
                key=lambda r: (r["recording_sha256"], r["stamp_ns"], r["pepper_index"]),
            )
            for st in (Storage(built), s)
        ]
        assert rows[0] == rows[1] and rows[0]
    # the points carry their pixels' labels, in the real storage (as build wrote them) and after
    for st in (real, s):
        rois = {
            (r["recording_sha256"], r["stamp_ns"], r["pepper_index"]): r
            for r in st.read(ROIS).to_pylist()
        }
        for p in st.read(POINTS).to_pylist():
            r = rois[(p["recording_sha256"], p["stamp_ns"], p["pepper_index"])]
            if p["label"] is None:
                continue
            box = Box(**r["roi_box"])
            mask = decode_png(r["labels_crop"], np.uint8, "l")
            rows, cols = np.asarray(p["pixel_row"]) - box.y0, np.asarray(p["pixel_col"]) - box.x0
            assert np.array_equal(mask[rows, cols], p["label"])


@pytest.mark.parametrize("kind", KINDS)
def test_shuffled_labels_do_no_better_than_the_trivial_rule(kind, shuffled, cfg):
    rows = {f"shuffle {seed}": held_out(shuffled[seed], kind, cfg)[1] for seed in SHUFFLES_OF[kind]}
    print(table(kind, rows))
    ref = references(next(iter(rows.values())))
    assert ref["raw_best"] == pytest.approx(trivial_f1(shuffled[SHUFFLES[0]]), abs=1e-12)
    for r in rows.values():
        assert references(r) == ref  # the same held-out RoIs and labels for every model
        assert r["point_rois"] > 0 and r["raw_positives"] > 0
    for name in CHECKED[kind]:
        trivial = ref[name]
        median = float(np.median([figures(r)[name] for r in rows.values()]))
        assert median <= trivial + TOLERANCE, (
            f"{kind} trained on shuffled labels: held-out {name} F1 {median:.3f} (median of "
            f"{len(rows)} shuffles) beats the trivial rule's {trivial:.3f}: something carries "
            "real labels into training or scoring"
        )


@pytest.mark.parametrize("kind", list(CONTROL_MARGIN))
def test_real_labels_beat_the_trivial_rule(kind, real, shuffled, cfg):
    """The positive control: the same pipeline, data and budget, with the real labels."""
    _, row = held_out(real, kind, cfg)
    noise = {
        f"shuffle {seed}": held_out(shuffled[seed], kind, cfg)[1] for seed in SHUFFLES_OF[kind]
    }
    print(table(kind, {"real labels": row, **noise}))
    ref = references(row)
    assert ref == references(next(iter(noise.values())))
    got = figures(row)
    for name, margin in CONTROL_MARGIN[kind].items():
        assert got[name] >= ref[name] + margin, (
            f"{kind} on the real labels: held-out {name} F1 {got[name]:.3f} against the trivial "
            f"rule's {ref[name]:.3f}: the guard cannot tell a leak from no learning"
        )
        # and it clears every shuffle's
        assert got[name] > max(figures(r)[name] for r in noise.values()) + TOLERANCE, name


@pytest.mark.parametrize("kind", KINDS)
def test_held_out_labels_reach_neither_training_nor_scoring(kind, built, shuffled, cfg, tmp_path):
    """Exact, not statistical: flip every held-out label (peduncle <-> negative) and train and
    detect again. The model (its files, thresholds and version) and every score, filter outcome
    and pose must be the same; only the counts against the labels change."""
    base = shuffled[SHUFFLES[0]]
    ref_result, _ = held_out(base, kind, cfg)
    flipped = Storage(tmp_path / "storage")
    shutil.copytree(built, flipped.root)
    for split in (TRAIN, VALIDATION):
        rewrite_labels(flipped, split, shuffled_masks(SHUFFLES[0]))
    rewrite_labels(flipped, TEST, flipped_masks)
    result = T.train(kind, flipped, cfg, TD.TrainRequest(seed=0))
    D.detect(flipped, result.ref, cfg)

    timing = {"points_per_s", "pixels_per_s"}
    assert result.version == ref_result.version
    assert {k: v for k, v in result.validation.items() if k not in timing} == {
        k: v for k, v in ref_result.validation.items() if k not in timing
    }

    def digests(storage, ref):
        folder = Path(detectors.resolve_ref(storage, ref))
        return {
            p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in folder.iterdir()
            if p.name != "manifest.json"
        }

    def untimed(value):  # a manifest without what the clock says
        if isinstance(value, dict):
            return {
                k: untimed(v)
                for k, v in value.items()
                if not any(w in k for w in ("seconds", "per_s", "trained_at"))
            }
        return [untimed(v) for v in value] if isinstance(value, list) else value

    assert digests(flipped, result.ref) == digests(base, ref_result.ref)
    manifests = [
        artefacts.read_manifest(st, detectors.resolve_ref(st, r.ref))
        for st, r in ((flipped, result), (base, ref_result))
    ]
    assert untimed(manifests[0]) == untimed(manifests[1])

    def detections(storage):
        t = storage.read(
            DETECTIONS, filter=(pc.field("model") == result.name) & (pc.field("split") == TEST)
        ).to_pylist()
        return sorted(t, key=lambda r: (r["recording"], r["stamp_ns"], r["pepper_index"]))

    a, b = detections(base), detections(flipped)
    assert len(a) == len(b) > 0
    same = ["threshold", "point_scores", "point_stage", "cluster_size", "pose_position"]
    same += ["pose_axis", "survivors"]
    for x, y in zip(a, b, strict=True):
        assert {c: x[c] for c in same} == {c: y[c] for c in same}
    # the flipped labels did reach the counts (else this test would show nothing)
    assert [x["raw_tp"] for x in a] != [y["raw_tp"] for y in b]
