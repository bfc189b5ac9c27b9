"""Build: frames -> pepper detection -> RoIs (crops, 3D peduncle box) and labelled RoI points.

Incremental: the `rois` and `points` parts are keyed like the frames part they come from (one per
recording) and carry a `build_hash` of the build's configuration and pepper model, the
recording's cultivar, trip and name, and its frames' labels; a part is rebuilt only when that
hash differs (a new recording, new annotations, a recording moved to another trip, another
configuration). `points` is written
before `rois`, so a `rois` part is the mark that its recording is fully built.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pyarrow.compute as pc

from . import artefacts
from .codecs import CodecError, decode_colour, decode_png, encode_png
from .config import PipelineConfig
from .datasets import CAMERA_COLUMNS, DETECTIONS, FRAMES, POINTS, ROIS, SPLITS
from .detect import part_key
from .features import roi_features
from .geometry import Intrinsics, backproject, peduncle_box, up_direction
from .hashing import bytes_sha256, sha256_json, sha256_text
from .names import check_directory, listed, nfc
from .pepper import (
    PepperInstance,
    PepperModel,
    instances_from_boxes,
    merge_by_depth,
    pepper_instances,
    rgb_to_hsv,
)
from .pepper_model import (
    PEPPER_MODEL,
    PepperModelError,
    fruit_labels_changed,
    load_pepper_model,
    train_pepper_model,
)
from .roi import Box, roi_from_pepper_box
from .splits import assign_splits, split_key
from .storage import DatasetError, Storage, partition_filter

BUILD_VERSION = 1
FRAME_KEY = ["cultivar", "trip", "recording", "recording_sha256"]


class BuildError(RuntimeError):
    pass


@dataclass
class BuildSummary:
    pepper_model: str
    parts_built: int = 0
    parts_up_to_date: int = 0
    parts_deleted: int = 0
    frames: int = 0
    rois: int = 0
    rois_with_points: int = 0
    points: int = 0
    seconds: float = 0.0
    feature_seconds: float = 0.0
    errors: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)  # done, but not what was asked


# ---------------------------------------------------------------------------------- per frame


def _box_dict(b: Box) -> dict:
    return {"x0": b.x0, "y0": b.y0, "x1": b.x1, "y1": b.y1}


def _pepper_support(
    depth_m: np.ndarray, inst: PepperInstance, k: Intrinsics, cfg: PipelineConfig
) -> np.ndarray:
    """The pepper's 3D points, without those far from its median depth (leaves behind, bleed)."""
    pts, _ = backproject(depth_m, k, mask=inst.mask)
    if len(pts) == 0:
        return pts
    z = np.median(pts[:, 2])
    return pts[np.abs(pts[:, 2] - z) <= cfg.pepper.max_depth_spread_m]


def build_frame(
    row: dict,
    model: PepperModel,
    cfg: PipelineConfig,
    split: str,
    build_hash: str,
    with_features: bool = True,
) -> tuple[list[dict], list[dict], float]:
    """RoI rows and point rows of one frames row; also the seconds spent on features."""
    where = f"{row['recording']} @ {row['stamp_ns']}"
    rgb = decode_colour(row["colour"], where)
    h, w = rgb.shape[:2]
    depth = decode_png(row["depth"], np.uint16, f"{where} depth") if row.get("depth") else None
    labels = decode_png(row["labels"], np.uint8, f"{where} labels") if row.get("labels") else None
    if depth is not None and depth.shape != (h, w):
        raise BuildError(f"{where}: depth {depth.shape} and colour {(h, w)} differ in size")
    if labels is not None and labels.shape != (h, w):
        raise BuildError(f"{where}: labels {labels.shape} and colour {(h, w)} differ in size")
    hsv = rgb_to_hsv(rgb)
    is_pepper = model.log_odds_hsv(hsv) > model.threshold
    if row.get("pepper_boxes"):
        boxes = [Box(b["x0"], b["y0"], b["x1"], b["y1"]) for b in row["pepper_boxes"]]
        instances, source = instances_from_boxes(boxes, (h, w)), "polygons"
    else:
        instances, source = pepper_instances(is_pepper, cfg.pepper), "detector"
        if depth is not None and cfg.pepper.merge_gap_px:
            instances = merge_by_depth(
                instances, depth / 1000.0, cfg.pepper.merge_gap_px, cfg.pepper.merge_max_depth_gap_m
            )
    rot = row.get("world_from_camera_rotation")
    up = up_direction(np.asarray(rot, dtype=np.float64).reshape(3, 3) if rot else None)
    has_k = depth is not None and all(row.get(c) for c in ("fx", "fy"))
    k = Intrinsics(row["fx"], row["fy"], row["cx"], row["cy"]) if has_k else None
    depth_m = depth.astype(np.float32) / 1000.0 if has_k else None

    roi_rows, point_rows, feature_s = [], [], 0.0
    for inst in instances:
        roi = roi_from_pepper_box(inst.box, w, h, cfg.roi)
        if roi.empty:
            continue
        sl = roi.slices()
        rec = {
            "site": row.get("site"),
            "recording": row["recording"],
            "recording_sha256": row["recording_sha256"],
            "stamp_ns": row["stamp_ns"],
            "pepper_index": inst.index,
            "is_target": inst.is_target,
            "pepper_source": source,
            "pepper_area_px": inst.area,
            "pepper_box": _box_dict(inst.box),
            "roi_box": _box_dict(roi),
            "width": w,
            "height": h,
            "fx": row.get("fx"),
            "fy": row.get("fy"),
            "cx": row.get("cx"),
            "cy": row.get("cy"),
            "colour_crop": encode_png(
                cv2.cvtColor(np.ascontiguousarray(rgb[sl]), cv2.COLOR_RGB2BGR)
            ),
            "depth_crop": encode_png(np.ascontiguousarray(depth[sl]))
            if depth is not None
            else None,
            "labels_crop": encode_png(np.ascontiguousarray(labels[sl]))
            if labels is not None
            else None,
            "pepper_crop": encode_png(inst.mask[sl].astype(np.uint8)),
            "up": up.tolist(),
            "pepper_points": None,
            "box3d_centre": None,
            "box3d_axes": None,
            "box3d_half_extents": None,
            "split": split,
            "build_hash": build_hash,
        }
        if k is not None:
            support = _pepper_support(depth_m, inst, k, cfg)
            rec["pepper_points"] = len(support)
            if len(support) >= cfg.pepper.min_points:
                box = peduncle_box(support, up, cfg.peduncle_box)
                rec.update(
                    box3d_centre=box.centre.tolist(),
                    box3d_axes=box.axes.ravel().tolist(),
                    box3d_half_extents=box.half_extents.tolist(),
                )
            xyz, pix = backproject(
                depth_m[sl], Intrinsics(k.fx, k.fy, k.cx - roi.x0, k.cy - roi.y0)
            )
            rows, cols = pix[:, 0] + roi.y0, pix[:, 1] + roi.x0
            normals = fpfh = None
            if with_features:
                t0 = time.perf_counter()
                n, f = roi_features(depth_m, roi, k, cfg.features)
                feature_s += time.perf_counter() - t0
                normals, fpfh = n, f
            point_rows.append(  # numpy arrays, not lists: the schema builds the list columns
                {
                    "recording": row["recording"],
                    "recording_sha256": row["recording_sha256"],
                    "stamp_ns": row["stamp_ns"],
                    "pepper_index": inst.index,
                    "n_points": len(xyz),
                    "xyz": xyz,
                    "pixel_row": rows,
                    "pixel_col": cols,
                    "rgb": rgb[rows, cols],
                    "hsv": hsv[rows, cols],
                    "label": labels[rows, cols] if labels is not None else None,
                    "is_pepper": is_pepper[rows, cols],
                    "normals": normals,
                    "fpfh": fpfh,
                    "split": split,
                    "build_hash": build_hash,
                }
            )
        roi_rows.append(rec)
    return roi_rows, point_rows, feature_s


# ---------------------------------------------------------------------------------- orchestration


def build_hash(cfg: PipelineConfig, pepper_version: str, with_features: bool) -> str:
    facts = {
        "v": BUILD_VERSION,
        "roi": asdict(cfg.roi),
        "box": asdict(cfg.peduncle_box),
        "pepper": asdict(cfg.pepper),
        "features": asdict(cfg.features) if with_features else None,
        "model": pepper_version,
    }
    return sha256_json(facts, 16)


# the frames columns build's output depends on (besides the pixels' own bytes, which it reads
# through `pixels_sha256`); stamp_ns first: the digest sorts by it
_DIGESTED = (
    "stamp_ns",
    "labels",
    "pepper_boxes",
    "world_from_camera_rotation",
    "site",
    "pixels_sha256",
    "depth_stamp_ns",
    *CAMERA_COLUMNS,
    "world_from_camera_translation",
)


def frame_parts(
    storage: Storage, cultivar: str | None = None, trip: str | None = None
) -> list[dict]:
    """One entry per frames part (recording): cultivar, trip, recording, recording_sha256, and
    `frames_digest`: a digest of what build reads of its frames: the pixels (`pixels_sha256`:
    the recording's own sha256 does not fix them, as the same file ingested with another colour,
    depth or calibration topic gives other frames), the calibration and size the points are
    back-projected with, annotations, fruit boxes, the camera pose (the rotation gives each RoI
    its up direction) and the site (in every RoI row: a re-ingest may correct it)."""
    cols = [*FRAME_KEY, *_DIGESTED, "source", "colour_sha256"]
    t = storage.read(FRAMES, columns=cols, filter=partition_filter(cultivar, trip))
    seen: dict[str, dict] = {}
    inputs: dict[str, list] = {}
    images = set()  # every image has stamp 0: its stamps say nothing of what it is
    for r in t.to_pylist():
        part = seen.setdefault(
            r["recording_sha256"], {k: r[k] for k in FRAME_KEY} | {"colours": []}
        )
        if r["colour_sha256"]:
            part["colours"].append(r["colour_sha256"])
        if r["source"] == "images":
            images.add(r["recording_sha256"])
        r["labels"] = bytes_sha256(r["labels"])[:16] if r["labels"] else None
        inputs.setdefault(r["recording_sha256"], []).append([r[c] for c in _DIGESTED])
    for key, rows in inputs.items():
        _refuse_repeated_frames(storage, key, [x[0] for x in rows])
    for key, part in seen.items():
        part["frames_digest"] = sha256_json(sorted(inputs[key], key=lambda x: x[0]), 16)
        stamps = sorted(x[0] for x in inputs[key])
        part["stamps_sha256"] = None if key in images else sha256_json([part["recording"], stamps])
        part["stamps"] = None if key in images else stamps
    return sorted(seen.values(), key=lambda r: (r["cultivar"], r["trip"], r["recording"]))


def _refuse_repeated_frames(storage: Storage, key: str, stamps: list[int]) -> None:
    """DatasetError naming the frames part when it holds one frame twice (the same stamp_ns:
    ingest keeps one frame a stamp, so a part edited or appended to by hand): its frames would
    be built, trained on and scored twice (sweep 11: 16 RoIs of 3 frames, doubled figures)."""
    repeated = sorted(stamp for stamp, n in Counter(stamps).items() if n > 1)
    if repeated:
        files = storage.key_files(FRAMES, key)
        where = ", ".join(storage.location(f) for f in files) or f"frames part {key}"
        raise DatasetError(
            f"dataset frames: {where} holds {len(stamps) - len(set(stamps))} repeated frame(s) "
            f"(recording_sha256 {key}, stamp_ns {listed([str(t) for t in repeated], 1)}): re-ingest the recording (its MCAP file) to write the part again, or delete it"
        )


def part_hash(build: str, part: dict) -> str:
    """The `build_hash` a part's rois and points carry: the build's own hash with where the
    recording sits (cultivar, trip, name) and its frames' digest, so re-ingesting it into
    another trip, under another name or with new annotations rebuilds it."""
    facts = {k: part[k] for k in ("cultivar", "trip", "recording", "frames_digest")}
    return sha256_json({"build": build, **facts}, 16)


@dataclass
class SplitUpdate:
    """What `update_splits` decided: each recording's split (`split_key` -> split) and what to
    say about it, with the splits parts to write (written by `write_splits`)."""

    splits: dict[str, str]
    # split_key -> (the stored split, the bytes' own) of recordings whose splits row says another
    # split than their bytes were built as (a row edited by hand to hold them out, bytes moved
    # or renamed onto a stored name), or than the frames new bytes under it hold: theirs stands
    restored: dict[str, tuple[str, str]]
    # split_key -> (split, a stored recording's split_key) of new recordings that took that
    # recording's split because they hold its colour frames (images written out from it)
    shared: dict[str, tuple[str, str]]
    # split_key -> split of new recordings of a trip whose stored recordings are all held out
    joined: dict[str, str]
    # split_key -> (split, the split_keys of less held-out recordings) of new recordings that
    # hold colour frames of recordings less held out (images trained on): models that learnt
    # from those learnt these frames (evaluate and the report say so: `learnt_from`)
    mixed: dict[str, tuple[str, list[str]]]
    writes: list[tuple[str, str, str, list[dict]]]  # (part key, cultivar, trip, rows)


def update_splits(
    storage: Storage,
    parts: list[dict],
    cfg: PipelineConfig,
    forced: str | None = None,
    write: bool = True,
) -> SplitUpdate:
    """Assign splits to new recordings, per (cultivar, trip), and write them (unless not
    `write`: `write_splits` then, once what needs them has worked).

    A recording whose bytes, or whose frames (their stamps: a re-export, a renamed or trimmed
    copy; their colour pixels: frames written out as images), already hold a split under another
    trip, cultivar or name keeps it (a held-out recording re-ingested elsewhere must not become
    training data), forced or not. A new recording of a trip whose recordings are all test (or
    all validation) joins them unless a split is forced: a late recording of a held-out trip was
    drawn into training, unsaid (sweep 16, X3)."""
    stored = storage.read(SPLITS).to_pylist()
    built = _built_splits(storage)
    by_content = {r["recording_sha256"]: r["split"] for r in stored if r.get("recording_sha256")}
    names = {
        r["recording_sha256"]: split_key(r["cultivar"], r["trip"], r["recording"])
        for r in stored
        if r.get("recording_sha256")
    }
    by_colour = _colour_owners(storage)
    by_stamps = {r["stamps_sha256"]: r["split"] for r in stored if r.get("stamps_sha256")}
    by_stamp: dict[int, set[tuple[str, str | None]]] = {}
    for r in stored:
        for stamp in r.get("stamps") or ():
            by_stamp.setdefault(stamp, set()).add((r["split"], r.get("recording_sha256")))
    # the splits of each trip's recordings, and of each cultivar's in it: a late recording
    # joins its cultivar's, or, for a cultivar new to the trip, the trip's (a trip whose ducati
    # recordings are test and mercuno's train once drew a late ducati one into train: sweep 19,
    # A8)
    trip_splits: dict[tuple[str, str | None], set[str]] = {}
    for r in stored:
        for k in ((r["trip"], None), (r["trip"], r["cultivar"])):
            trip_splits.setdefault(k, set()).add(r["split"])
    rows_of = {(r["cultivar"], r["trip"], nfc(r["recording"])) for r in stored}
    for p in parts:  # a splits part lost: its recordings' built split counts for their trip
        # (a late recording of an all-test trip whose splits part was deleted was drawn
        # afresh: sweep 18, Z4)
        if (p["cultivar"], p["trip"], nfc(p["recording"])) not in rows_of:
            if was := _most_held_out(built.get(p["recording_sha256"], set())):
                for k in ((p["trip"], None), (p["trip"], p["cultivar"])):
                    trip_splits.setdefault(k, set()).add(was)
    result, restored, shared, joined, mixed, writes = {}, {}, {}, {}, {}, []
    holders_of: dict[str, dict[str, list[str]]] = {}
    images_only: set[str] = set()  # split keys whose frames are known from colour digests only
    groups: dict[tuple[str, str], list[dict]] = {}
    for p in parts:
        groups.setdefault((p["cultivar"], p["trip"]), []).append(p)
    for (cultivar, trip), group in groups.items():
        # a stored row is the recording's whose name is one with its in NFC, as ingest knows
        # it (it replaced "récolte1" in NFD by the NFC file: drawn afresh into train, the test
        # row left behind, sweep 21, C1): it takes the part's spelling
        spelt = {nfc(p["recording"]): p["recording"] for p in group}
        before = [r for r in stored if (r["cultivar"], r["trip"]) == (cultivar, trip)]
        mine = [{**r, "recording": spelt.get(nfc(r["recording"]), r["recording"])} for r in before]
        respelt = any(a["recording"] != b["recording"] for a, b in zip(mine, before, strict=True))
        existing = {r["recording"]: r["split"] for r in mine}
        content = {r["recording"]: _identity(r) for r in mine}
        content_before = dict(content)
        content.update({p["recording"]: _identity(p) for p in group})
        inherited = {}
        for p in group:
            stored_row = p["recording"] in existing
            if stored_row and _identity(p) == content_before[p["recording"]]:
                # the same bytes: their stored split stands, unless edited by hand to hold out
                # a recording built (and maybe trained on) as less held out: it was counted as
                # held out by `trips` while its rows stayed training data, unsaid (sweep 12, T5;
                # the other way round is refused below)
                was = _most_held_out(built.get(p["recording_sha256"], set()))
                if was and _RANK[existing[p["recording"]]] > _RANK[was]:
                    inherited[p["recording"]] = was
                    key = split_key(cultivar, trip, p["recording"])
                    restored[key] = (existing[p["recording"]], was)
                continue
            # a splits part deleted (damaged) or lost: the split the recording was built with
            # (its rois, points, detections rows) comes back, never a fresh draw (sweep 11: a
            # held-out recording was drawn into train)
            own = _most_held_out(
                built.get(p["recording_sha256"], set()) | {by_content.get(p["recording_sha256"])}
            )
            key = split_key(cultivar, trip, p["recording"])
            holders = holders_of[key] = _colour_holders(p, by_colour, by_content, built)
            from_colour = _most_held_out(set(holders))
            holder = holders[from_colour][0] if from_colour else None
            from_frames = _most_held_out(
                {by_stamps.get(p["stamps_sha256"]), _shared_frames_split(storage, p, by_stamp)}
            )
            known = own or _most_held_out({from_frames, from_colour})
            if not own and not from_frames:  # a split from images only, if any
                images_only.add(key)
            # a new recording that takes another's split: said, and never taken for one that
            # "already has a split" (its own, built before, comes back unsaid)
            if known and not stored_row and not (own and p["recording_sha256"] not in names):
                source = holder if known == from_colour and not own else p["recording_sha256"]
                holder = names.get(source, "a stored recording of the same frames")
                if source == p["recording_sha256"]:  # its own bytes: one recording, not a copy
                    holder += " (the same bytes, moved or renamed here)"
                shared[key] = (known, holder)
            if own and stored_row and own != existing[p["recording"]]:
                # bytes with a split of their own under a stored name (moved or renamed onto
                # it) keep theirs: held-out bytes never train (sweep 12, T3), and trained
                # bytes under a held-out name were scored as test data (sweep 14, V5)
                inherited[p["recording"]] = own
                restored[key] = (existing[p["recording"]], own)
            elif known and (not stored_row or _RANK[known] > _RANK[existing[p["recording"]]]):
                # other bytes (a re-export, a trimmed copy): the name's split unless their
                # frames are held out elsewhere
                inherited[p["recording"]] = known
            elif (
                known
                and known != existing[p["recording"]]
                and known
                == _most_held_out(
                    {from_colour, _shared_frames_split(storage, p, by_stamp, compared=True)}
                )
            ):
                # other bytes under a held-out name whose frames, compared pixel for pixel (or
                # depth for depth), are a less held-out recording's: a training recording's
                # frames (a JPEG copy, an image's new pixels) were scored as test data (sweep
                # 17, Y1, Y2). Never on stamps alone: test data must not become training data
                inherited[p["recording"]] = known
                restored[key] = (existing[p["recording"]], known)
        held = trip_splits.get((trip, cultivar)) or trip_splits.get((trip, None), set())
        if forced is None and len(held) == 1 and (held_as := next(iter(held))) in _HELD_OUT:
            for p in group:  # unless their frames are more held out elsewhere
                was = inherited.get(p["recording"])
                if p["recording"] not in existing and (not was or _RANK[held_as] > _RANK[was]):
                    inherited[p["recording"]] = held_as
                    joined[split_key(cultivar, trip, p["recording"])] = held_as
                    shared.pop(split_key(cultivar, trip, p["recording"]), None)
        for p in group:  # a forced split over a less held-out one taken from images of its
            # frames: `build --split test` of a new trip whose frames were training images put
            # it into training (sweep 18, Z1); the most held-out of the two stands. (Its bytes,
            # or a copy of it, keep theirs: the whole recording was trained on.)
            r, key = p["recording"], split_key(cultivar, trip, p["recording"])
            if forced and key in images_only and r not in existing and r in inherited:
                if _RANK[inherited[r]] < _RANK[forced]:
                    del inherited[r]
                    shared.pop(key, None)
        assigned = assign_splits(
            [p["recording"] for p in group], existing | inherited, cfg.split, forced
        )
        for p in group:  # new recordings more held out than recordings sharing their frames
            key, split = split_key(cultivar, trip, p["recording"]), assigned[p["recording"]]
            less = [
                names.get(sha, sha[:12])
                for held, shas in sorted(holders_of.get(key, {}).items())
                for sha in shas
                if _RANK[held] < _RANK[split]
            ]
            if less and p["recording"] not in existing:
                mixed[key] = (split, less)
        _refuse_leaving_held_out(storage, cultivar, trip, group, assigned, built)
        if (
            respelt
            or assigned != existing
            or any(_identity(r) != content[r["recording"]] for r in mine)
        ):
            rows = [
                {
                    "recording": r,
                    "split": s,
                    "seed": cfg.split.seed,
                    "recording_sha256": content[r][0],
                    "stamps_sha256": content[r][1],
                    "stamps": content[r][2],
                }
                for r, s in sorted(assigned.items())
            ]
            writes.append((sha256_text(f"{cultivar}/{trip}", 32), cultivar, trip, rows))
        result.update({split_key(cultivar, trip, r): s for r, s in assigned.items()})
        for p in group:  # a later group's images may hold this group's frames
            by_content[p["recording_sha256"]] = assigned[p["recording"]]
            names[p["recording_sha256"]] = split_key(cultivar, trip, p["recording"])
    update = SplitUpdate(result, restored, shared, joined, mixed, writes)
    if write:
        write_splits(storage, update)
    return update


def write_splits(storage: Storage, update: SplitUpdate) -> None:
    for key, cultivar, trip, rows in update.writes:
        storage.replace(SPLITS, key, rows, cultivar=cultivar, trip=trip)


_HELD_OUT = ("test", "validation")  # most held-out first
_RANK = {"train": 0, "validation": 1, "test": 2}


def _most_held_out(splits: set[str | None]) -> str | None:
    """Of the splits one recording was seen under, the one that keeps it out of training."""
    return next((s for s in (*_HELD_OUT, "train") if s in splits), None)


def _built_splits(storage: Storage) -> dict[str, set[str]]:
    """recording_sha256 -> the splits its rois, points and detections rows carry (what it was
    built and detected as; a damaged detections part is passed over, detect rewrites it)."""
    seen: dict[str, set[str]] = {}
    tables = [storage.read(name, columns=["recording_sha256", "split"]) for name in (ROIS, POINTS)]
    tables.append(storage.read_readable(DETECTIONS, ["recording_sha256", "split"])[0])
    for t in tables:
        for r in t.to_pylist():
            seen.setdefault(r["recording_sha256"], set()).add(r["split"])
    return seen


def _refuse_leaving_held_out(
    storage: Storage,
    cultivar: str,
    trip: str,
    group: list[dict],
    assigned: dict[str, str],
    built: dict[str, set[str]],
) -> None:
    """BuildError when a recording built as test or validation would now be built in a split
    less held out (its stored split says train): its next rois would be training data."""
    for p in group:
        was = _most_held_out(built.get(p["recording_sha256"], set()))
        now = assigned[p["recording"]]
        if was in _HELD_OUT and _RANK[now] < _RANK[was]:
            files = storage.key_files(SPLITS, sha256_text(f"{cultivar}/{trip}", 32))
            where = storage.location(files[0]) if files else f"{cultivar}/{trip}"
            raise BuildError(
                f"recording {split_key(cultivar, trip, p['recording'])} was built as "
                f"split={was} (its rois/points/detections say so) but the splits part {where} "
                f"says {now}: a held-out recording must not become training data. Delete that "
                "splits part and re-run build: it restores each recording's split from the rows "
                "built from it"
            )


def _identity(row: dict) -> tuple:
    """What a splits row knows of its recording's content: bytes, name + stamps, stamps."""
    stamps = row.get("stamps")
    return (
        row.get("recording_sha256"),
        row.get("stamps_sha256"),
        None if stamps is None else list(stamps),
    )


def _colour_owners(storage: Storage) -> dict[str, set[str]]:
    """colour_sha256 -> the recording_sha256 of every stored frames part holding that frame."""
    t = storage.read(
        FRAMES,
        columns=["recording_sha256", "colour_sha256"],
        filter=pc.field("colour_sha256").is_valid(),
    )
    owners: dict[str, set[str]] = {}
    for r in t.to_pylist():
        owners.setdefault(r["colour_sha256"], set()).add(r["recording_sha256"])
    return owners


def _colour_holders(
    part: dict, by_colour: dict[str, set[str]], by_content: dict[str, str], built: dict
) -> dict[str, list[str]]:
    """split -> the recording_sha256s of that split (in the frames' order) of the other
    recordings that hold one of this recording's colour frames, pixel for pixel: the frames of a
    test recording written out as images and labelled must not be trained on (sweep 15, W1),
    nor a training recording's frames be scored as held out."""
    holders: dict[str, list[str]] = {}
    for colour in part["colours"]:
        for sha in sorted(by_colour.get(colour, ())):
            if sha != part["recording_sha256"]:
                split = _most_held_out(built.get(sha, set()) | {by_content.get(sha)})
                if split and sha not in holders.setdefault(split, []):
                    holders[split].append(sha)
    return holders


def _shared_frames_split(
    storage: Storage,
    part: dict,
    by_stamp: dict[int, set[tuple[str, str | None]]],
    compared: bool = False,
) -> str | None:
    """The split a new recording takes from stored ones whose frames it holds (a renamed or
    trimmed copy): of those sharing frame stamps and, where both are still stored, the colour
    of those frames (recordings on a simulated clock repeat stamps), the most held-out (test,
    then validation): frames of a test recording must never be trained on."""
    shared: dict[tuple[str, str | None], list[int]] = {}
    for stamp in part["stamps"] or ():
        for held in by_stamp.get(stamp, ()):
            shared.setdefault(held, []).append(stamp)
    splits = {
        split
        for (split, sha), stamps in shared.items()
        if sha != part["recording_sha256"]
        and _same_frames(storage, part["recording_sha256"], sha, stamps[:3], compared)
    }
    return next((s for s in ("test", "validation", "train") if s in splits), None)


def _same_frames(
    storage: Storage, new: str, old: str | None, stamps: list[int], compared: bool = False
) -> bool:
    """Whether two recordings' frames at `stamps` are the same frames: the same colour bytes,
    or the same depth bytes (a copy whose colour was re-encoded, to JPEG say, keeps its
    lossless depth); true when the old recording's frames are no longer stored, unless
    `compared` (the frames must be there to compare)."""

    def frames(sha: str) -> dict[int, tuple[bytes, bytes | None]]:
        t = storage.read_key(FRAMES, sha, ["stamp_ns", "colour", "depth"]).to_pylist()
        return {r["stamp_ns"]: (r["colour"], r["depth"]) for r in t if r["stamp_ns"] in stamps}

    before = frames(old) if old else {}
    if not before:
        return not compared
    now = frames(new)
    return all(
        s in now
        and (now[s][0] == before[s][0] or (before[s][1] is not None and now[s][1] == before[s][1]))
        for s in before
    )


@dataclass
class BuildPlan:
    """What a build will do: small and JSON-able, so a flow can hand it to its tasks."""

    pepper_model: str
    build_hash: str  # of the configuration and pepper model; each part's adds its own facts
    with_features: bool
    splits: dict[str, str]  # split_key(cultivar, trip, recording) -> split
    todo: list[dict]  # frames parts (`frame_parts`, with their `build_hash`) to build
    up_to_date: int
    stale_keys: dict[str, list[str]]  # dataset -> part keys whose frames are gone
    # split_key -> the stored split of each recording a forced split did not move
    kept_splits: dict[str, str] = field(default_factory=dict)
    # split_key -> (stored split, built split) of splits rows edited by hand, put back
    restored_splits: dict[str, tuple[str, str]] = field(default_factory=dict)
    # split_key -> (split, the stored recording's split_key) of new recordings (colour images,
    # copies) holding a stored recording's frames, which took its split
    shared_splits: dict[str, tuple[str, str]] = field(default_factory=dict)
    # split_key -> split of new recordings that joined a trip whose recordings are all held out
    joined_splits: dict[str, str] = field(default_factory=dict)
    # split_key -> (split, split_keys) of new recordings holding frames of less held-out ones
    mixed_splits: dict[str, tuple[str, list[str]]] = field(default_factory=dict)
    # split_keys of built recordings with no frames stored under their bytes or name any more
    lost: list[str] = field(default_factory=list)


def _has_fruit_polygons(storage: Storage) -> bool:
    """Whether some frame carries its own fruit labels (what the pepper model can train on)."""
    return storage.read(FRAMES, columns=["fruit"], filter=pc.field("fruit").is_valid()).num_rows > 0


def plan_build(
    storage: Storage,
    cfg: PipelineConfig = PipelineConfig(),
    *,
    cultivar: str | None = None,
    trip: str | None = None,
    fruit_labels: str | Path | None = None,
    with_features: bool = True,
    forced_split: str | None = None,
    retrain_pepper: bool = False,
) -> BuildPlan:
    """Assign splits, make sure a pepper model exists, and list the parts to (re)build.
    `fruit_labels`, when given, must be a directory (FileNotFoundError / NotADirectoryError
    before anything is written), whether or not a pepper model is trained from it."""
    if fruit_labels is not None:  # once ignored silently when a pepper model existed
        check_directory(fruit_labels, "fruit labels")
    parts = frame_parts(storage, cultivar, trip)
    if not parts:
        raise BuildError(
            f"no frames to build in {storage.root}"
            + (f" for cultivar={cultivar}" if cultivar else "")
            + (f" trip={trip}" if trip else "")
        )
    # written once the pepper model is there: a build that fails for want of one must not
    # have drawn the splits (a retry with --split test could not hold the trip out: X4)
    update = update_splits(storage, parts, cfg, forced_split, write=False)
    splits = update.splits
    for p in parts:  # the plan stays small (a flow hands it to each task): these were for splits
        del p["stamps"], p["colours"]
    # a stored split never changes (a recording cannot leave the test split by a later build,
    # nor by moving to another trip): say so when a forced split names recordings (a trip or
    # cultivar) that keep another one; a whole-storage build (the field-trip flow's) forces only
    # its new recordings, by design
    named = forced_split is not None and (trip is not None or cultivar is not None)
    kept = {
        k: s
        for p in parts
        if named
        and (s := splits[k := split_key(p["cultivar"], p["trip"], p["recording"])]) != forced_split
        and k not in update.shared  # new, with another's frames: said as such
    }
    loaded = None if retrain_pepper else load_pepper_model(storage)
    if loaded is None:
        if fruit_labels is None and not _has_fruit_polygons(storage):
            raise BuildError(
                f"no pepper model in {storage.location(storage.models_path(PEPPER_MODEL))}: "
                "give --fruit-labels (a simulated trip's ground_truth directory), or ingest "
                "labelled images with fruit regions (ingest-images), to train one"
            )
        try:
            loaded = train_pepper_model(storage, cfg, fruit_labels, cfg.split.seed, splits)
        except PepperModelError as exc:
            raise BuildError(str(exc)) from exc
    write_splits(storage, update)
    version = loaded[1]
    bh = build_hash(cfg, version, with_features)
    done = {
        name: {
            r["recording_sha256"]: r["build_hash"]
            for r in storage.read(name, columns=["recording_sha256", "build_hash"]).to_pylist()
        }
        for name in (ROIS, POINTS)
    }
    # a RoI with depth has a points row (pepper_points set): its recording's points part must
    # be there (one deleted by hand or lost is rebuilt); colour-only recordings have none
    with_points = {
        r["recording_sha256"]
        for r in storage.read(ROIS, columns=["recording_sha256", "pepper_points"]).to_pylist()
        if r["pepper_points"] is not None
    }
    for p in parts:
        p["build_hash"] = part_hash(bh, p)
    for sha, h in built_without_rois(storage, parts).items():
        done[ROIS].setdefault(sha, h)
    todo = [
        p
        for p in parts
        if done[ROIS].get(p["recording_sha256"]) != p["build_hash"]
        or done[POINTS].get(p["recording_sha256"], p["build_hash"]) != p["build_hash"]
        or (p["recording_sha256"] in with_points and p["recording_sha256"] not in done[POINTS])
    ]
    stale = stale_parts(storage, cultivar, trip)
    return BuildPlan(
        version,
        bh,
        with_features,
        splits,
        todo,
        len(parts) - len(todo),
        stale,
        kept,
        update.restored,
        update.shared,
        update.joined,
        update.mixed,
        lost_recordings(storage, stale[ROIS]),
    )


def lost_recordings(storage: Storage, stale_rois: list[str]) -> list[str]:
    """Of the recordings whose rois parts are stale (`stale_parts`), those no frames are stored
    under by name either: not replaced (a re-export under the name) nor moved, but lost (a
    frames part deleted). Once their parts went unsaid, the trip a recording smaller (sweep
    22, D4)."""
    if not stale_rois:
        return []
    where = pc.field("recording_sha256").isin(stale_rois)
    built = storage.read(ROIS, columns=["cultivar", "trip", "recording"], filter=where)
    names = storage.read(FRAMES, columns=["cultivar", "trip", "recording"]).to_pylist()
    held = {(r["cultivar"], r["trip"], nfc(r["recording"])) for r in names}
    return sorted(
        {
            split_key(r["cultivar"], r["trip"], r["recording"])
            for r in built.to_pylist()
            if (r["cultivar"], r["trip"], nfc(r["recording"])) not in held
        }
    )


def stale_parts(storage: Storage, cultivar: str | None, trip: str | None) -> dict[str, list[str]]:
    """Dataset -> keys of the rois, points and every model's detections parts, in the build's
    cultivar and trip (None: all), of recordings whose frames are gone (their bytes replaced by
    a re-export, or removed). A build of one trip or cultivar once left them: the next training
    learnt the replaced recording twice, and evaluate and the exports counted its frames twice."""
    # where each recording's frames are now (a part here whose frames moved to another trip or
    # cultivar is not gone: that build moves it)
    frames = storage.read(FRAMES, columns=["recording_sha256", "cultivar", "trip"]).to_pylist()
    now = {r["recording_sha256"]: (r["cultivar"], r["trip"]) for r in frames}
    live = set(now)
    scope = partition_filter(cultivar, trip)
    stale = {}
    for name in (ROIS, POINTS):
        keys = (
            storage.keys(name)
            if scope is None
            else storage.read(name, columns=["recording_sha256"], filter=scope)
            .column(0)
            .to_pylist()
        )
        stale[name] = sorted(set(keys) - live)

    # detections follow their recording too: of bytes gone, or of a recording that moved to
    # another trip or cultivar (a model not run again there kept counting its frames in the old
    # trip's figures and export)
    def mine(where: tuple[str, str] | None) -> bool:
        return where is not None and cultivar in (None, where[0]) and trip in (None, where[1])

    dets, _ = storage.read_readable(DETECTIONS, ["recording_sha256", "model", "cultivar", "trip"])
    gone = set()
    for r in dets.to_pylist():
        sha, was = r["recording_sha256"], (r["cultivar"], r["trip"])
        if sha not in live and mine(was):
            gone.add((sha, r["model"]))
        elif sha in now and now[sha] != was and (mine(was) or mine(now[sha])):
            gone.add((sha, r["model"]))
    stale[DETECTIONS] = sorted({part_key(sha, m) for sha, m in gone})
    return stale


@dataclass
class PartSummary:
    frames: int = 0
    rois: int = 0
    rois_with_points: int = 0
    points: int = 0
    feature_seconds: float = 0.0
    errors: list[str] = field(default_factory=list)


def build_part(
    storage: Storage,
    cfg: PipelineConfig,
    plan: BuildPlan,
    part: dict,
    model: PepperModel | None = None,
    on_frame: Callable[[int], None] | None = None,
) -> PartSummary:
    """Build one recording's frames into its rois and points parts (points first)."""
    if model is None:
        loaded = load_pepper_model(storage, plan.pepper_model)
        if loaded is None:
            raise BuildError(f"pepper model {plan.pepper_model} is missing from {storage.root}")
        model = loaded[0]
    key = part["recording_sha256"]
    frames = storage.read_key(FRAMES, key).to_pylist()
    out = PartSummary()
    roi_rows, point_rows = [], []
    for row in sorted(frames, key=lambda r: r["stamp_ns"]):
        try:
            r, pts, fs = build_frame(
                row,
                model,
                cfg,
                plan.splits[split_key(part["cultivar"], part["trip"], part["recording"])],
                part["build_hash"],
                plan.with_features,
            )
        except (BuildError, CodecError) as exc:
            out.errors.append(str(exc))
            continue
        roi_rows += r
        point_rows += pts
        out.feature_seconds += fs
        out.frames += 1
        if on_frame:
            on_frame(len(r))
    where = {"cultivar": part["cultivar"], "trip": part["trip"]}
    storage.replace(POINTS, key, point_rows, **where)
    storage.replace(ROIS, key, roi_rows, **where)
    marker = no_rois_marker(storage, part)
    if roi_rows or out.errors:
        if storage.is_file(marker):
            storage.delete_file(marker)
    else:  # built, and the pepper detector found nothing: up to date, not "not built"
        storage.write_bytes(marker, part["build_hash"].encode())
    out.rois = len(roi_rows)
    # a points row of 0 points (a RoI whose depth has no valid pixel) is no RoI with points
    out.rois_with_points = sum(r["n_points"] > 0 for r in point_rows)
    out.points = sum(r["n_points"] for r in point_rows)
    return out


# beside a recording's (absent) rois part: the build hash of a build that found no RoI in any of
# its frames (a part of no rows is no part); not a .parquet file, so no reader takes it as data
NO_ROIS_SUFFIX = ".no-rois"


def no_rois_marker(storage: Storage, part: dict) -> str:
    where = {"cultivar": part["cultivar"], "trip": part["trip"]}
    return f"{storage.partition_path(ROIS, where)}/{part['recording_sha256']}{NO_ROIS_SUFFIX}"


def built_without_rois(storage: Storage, parts: list[dict]) -> dict[str, str]:
    """recording_sha256 -> build hash, of the parts last built with no RoI at all (sweep 12:
    such a recording was built again by every build and called "not built")."""
    out = {}
    for p in parts:
        try:
            out[p["recording_sha256"]] = storage.read_bytes(no_rois_marker(storage, p)).decode()
        except (OSError, UnicodeDecodeError):
            continue
    return out


def remove_stale(storage: Storage, plan: BuildPlan) -> int:
    return sum(
        storage.delete_key(name, key) for name, keys in plan.stale_keys.items() for key in keys
    )


def pepper_labels_warning(storage: Storage, plan: BuildPlan) -> str | None:
    """Why the RoIs may come from fruit labels no longer stored: the pepper model was trained
    on fruit polygons corrected since (once nothing said so, and `models` listed no change)."""
    path = artefacts.resolve(storage, PEPPER_MODEL, plan.pepper_model)
    changed = fruit_labels_changed(storage, artefacts.read_manifest(storage, path)) if path else []
    if not changed:
        return None
    return (
        f"the pepper model {plan.pepper_model} was trained on fruit polygons that have changed "
        f"since ({len(changed)} recording(s): {listed(changed)}): its RoIs follow the old labels; build --retrain-pepper trains it again"
    )


def restored_splits_warning(plan: BuildPlan) -> str:
    some = sorted(plan.restored_splits.items())
    return (
        f"{len(some)} recording(s) keep the split their bytes were built as, or their frames "
        "hold elsewhere, not the one their splits row or name says (a row edited by hand, bytes "
        "moved onto a stored name, new bytes holding another recording's frames): a split never "
        "changes (models may have trained on them): "
        + listed([f"{k} says {was}, keeps {built}" for k, (was, built) in some], 5)
        + " (to hold recordings out, ingest them into another trip and build it with --split)"
    )


def kept_splits_warning(plan: BuildPlan, forced_split: str | None) -> str:
    kept = Counter(plan.kept_splits.values())
    return (
        f"--split {forced_split}: {len(plan.kept_splits)} recording(s) already have a split "
        f"({', '.join(f'{n} {s}' for s, n in sorted(kept.items()))}), which never changes: "
        f"they stay there (e.g. {sorted(plan.kept_splits)[0]}); --split applies to new "
        "recordings only (ingest them into another trip to hold them out)"
    )


def shared_splits_warning(plan: BuildPlan) -> str:
    some = sorted(plan.shared_splits.items())
    return (
        f"{len(some)} new recording(s) or image(s) hold frames of stored recordings, pixel for "
        "pixel, and take their split (frames written out from a recording, and copies of it, "
        "stay in its split): "
        + listed([f"{k} takes {split} from {holder}" for k, (split, holder) in some], 5)
    )


def mixed_splits_warning(plan: BuildPlan) -> str:
    some = sorted(plan.mixed_splits.items())
    return (
        f"{len(some)} new recording(s) or image(s) hold frames of less held-out recordings, "
        "pixel for pixel (frames written out as images and trained on, then their recording "
        "held out): models trained on those learnt these frames, and evaluate and the report "
        "say their figures are not held out: "
        + listed(
            [f"{k} ({split}) holds frames of {listed(of)}" for k, (split, of) in some], 5, "; "
        )
    )


def joined_splits_warning(plan: BuildPlan) -> str:
    some = sorted(plan.joined_splits.items())
    trips = sorted({k.split("/")[1] for k, _ in some})
    return (
        f"{len(some)} new recording(s) of trip(s) {', '.join(trips)}, whose recordings are all "
        f"held out, are held out too: "
        + listed([f"{k} {split}" for k, split in some], 5)
        + " (build --trip T --split train puts a trip's new recordings into training)"
    )


def lost_warning(plan: BuildPlan) -> str:
    return (
        f"{len(plan.lost)} recording(s) built before have no frames stored any more, under "
        f"their bytes or their name ({listed(plan.lost)}: a frames part deleted or lost?): "
        "their RoIs, points and detections are removed, their splits rows and ground truth "
        "kept (ingest a recording again and it keeps its split)"
    )


def plan_warnings(storage: Storage, plan: BuildPlan, forced_split: str | None) -> list[str]:
    """What a build says before it starts: splits kept, restored, shared or joined, and a
    pepper model trained on labels corrected since (the command and the flow alike)."""
    said = [
        kept_splits_warning(plan, forced_split) if plan.kept_splits else None,
        restored_splits_warning(plan) if plan.restored_splits else None,
        shared_splits_warning(plan) if plan.shared_splits else None,
        joined_splits_warning(plan) if plan.joined_splits else None,
        mixed_splits_warning(plan) if plan.mixed_splits else None,
        lost_warning(plan) if plan.lost else None,
        pepper_labels_warning(storage, plan),
    ]
    return [w for w in said if w]


def build(
    storage: Storage,
    cfg: PipelineConfig = PipelineConfig(),
    *,
    cultivar: str | None = None,
    trip: str | None = None,
    fruit_labels: str | Path | None = None,
    with_features: bool = True,
    forced_split: str | None = None,
    retrain_pepper: bool = False,
    on_frame: Callable[[int], None] | None = None,
    on_start: Callable[[int], None] | None = None,
) -> BuildSummary:
    """Build the rois and points datasets for every frames part not yet built (or changed)."""
    start = time.perf_counter()
    plan = plan_build(
        storage,
        cfg,
        cultivar=cultivar,
        trip=trip,
        fruit_labels=fruit_labels,
        with_features=with_features,
        forced_split=forced_split,
        retrain_pepper=retrain_pepper,
    )
    summary = BuildSummary(pepper_model=plan.pepper_model, parts_up_to_date=plan.up_to_date)
    summary.warnings += plan_warnings(storage, plan, forced_split)
    if on_start:
        keys = {p["recording_sha256"] for p in plan.todo}
        on_start(
            sum(
                k in keys
                for k in storage.read(FRAMES, columns=["recording_sha256"]).column(0).to_pylist()
            )
        )
    model = load_pepper_model(storage, plan.pepper_model)[0]
    for part in plan.todo:
        s = build_part(storage, cfg, plan, part, model, on_frame)
        summary.parts_built += 1
        summary.frames += s.frames
        summary.rois += s.rois
        summary.rois_with_points += s.rois_with_points
        summary.points += s.points
        summary.feature_seconds += s.feature_seconds
        summary.errors += s.errors
    summary.parts_deleted = remove_stale(storage, plan)
    summary.seconds = time.perf_counter() - start
    return summary
