"""Ingest of colour images labelled with polygons (VIA CSV / VIA JSON / COCO JSON) into the
frames dataset, depth and intrinsics null: one row, and one part keyed by the image's sha256,
per image of a directory.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

import cv2
import numpy as np

from ..annotations import ImageLabels, LabelError, LabelMapping, rasterise, read_labels
from ..codecs import encode_png
from ..config import AnnotationConfig
from ..datasets import FRAMES, INGEST_ERRORS
from ..hashing import bytes_sha256, colour_phash, colour_sha256, file_sha256, pixels_sha256
from ..names import check_date, check_slug
from ..recording.decode import MAX_IMAGE_PIXELS, FrameError, check_encoded
from ..recording.reader import RecordingError
from ..storage import DATASETS, Storage
from .plan import nfc
from .problems import Problem, error_rows, strict_failure

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


@dataclass
class ImagesSummary:
    directory: str
    labels: str
    cultivar: str
    trip: str
    status: str = "ok"
    error: str | None = None
    images: int = 0  # rows written
    labelled: int = 0  # with a mask
    with_peduncle: int = 0
    pepper_boxes: int = 0
    peduncle_regions: int = 0  # that draw at least one pixel, as pepper_boxes
    empty_regions: int = 0  # fruit / peduncle regions that draw no pixel of their image
    unlabelled: int = 0  # images the labels file does not mention (or gives no usable region)
    labels_kept: list[str] = field(default_factory=list)  # not named: stored labels kept
    replaced: list[str] = field(default_factory=list)  # names whose earlier bytes this replaced
    moved: list[str] = field(default_factory=list)  # images stored under another cultivar/trip
    subfolders_not_read: list[str] = field(default_factory=list)  # holding images
    ignored_regions: dict[str, int] = field(default_factory=dict)
    missing_images: list[str] = field(default_factory=list)  # in the labels, not in DIR
    errors: int = 0
    error_reasons: list[str] = field(default_factory=list)  # the first few, for the summary
    seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


SHOWN_ERRORS = 5  # problems the summary names (all are in ingest_errors)


def images_lock(cultivar: str, trip: str) -> str:
    """The lock name of a cultivar's and trip's images (a digest: names may hold any
    character), held by `ingest_images` from reading the stored images to its last commit."""
    key = "\0".join((cultivar, trip)).encode()
    return f"{FRAMES}-images-{bytes_sha256(key)[:32]}"


def _image_format(data: bytes) -> str | None:
    if data[:3] == b"\xff\xd8\xff":
        return "jpeg"
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "png"
    return None


# the summary's counts an image adds once it is written
COUNTED = (
    "labelled",
    "with_peduncle",
    "peduncle_regions",
    "pepper_boxes",
    "empty_regions",
    "unlabelled",
)


def by_image_name(labels: dict[str, ImageLabels], labels_file: Path) -> dict[str, ImageLabels]:
    """Labels keyed by the image's file name, which is how the images are found in their one
    folder: COCO's ``file_name`` often carries the annotator's folder (``images/a.png``), VIA's
    a relative path (``../a.png``); in NFC, as the folder's names are looked up (a labels file
    written on macOS names café.png in NFD: "not in the folder", sweep 21, C3). Two labelled
    images with one file name are a LabelError (which of them is this folder's is unknowable)."""
    out: dict[str, ImageLabels] = {}
    for name, item in labels.items():
        base = nfc(PurePosixPath(name.replace("\\", "/")).name)
        if base in out:
            raise LabelError(
                f"{labels_file}: two labelled images are named {base} "
                f"({out[base].filename!r} and {name!r}): give each folder its own labels file"
            )
        out[base] = item
    return out


def _stored_labels(storage: Storage, sha: str) -> dict | None:
    """The labels, pepper boxes and fruit stored for an image of these bytes, if labelled."""
    rows = storage.read_key(FRAMES, sha, ["labels", "pepper_boxes", "fruit"]).to_pylist()
    return next((r for r in rows if r["labels"] is not None), None)


def _not_a_file(path: Path) -> str:
    """What an image entry that is no regular file is (for its problem)."""
    if path.is_symlink() and not path.exists():
        return f"{path} is a dangling symbolic link"
    return f"{path} is a {'directory' if path.is_dir() else 'special file (not a regular file)'}"


def ingest_images(
    directory: str | Path,
    labels_file: str | Path,
    storage: Storage,
    *,
    cultivar: str,
    trip: str,
    site: str | None = None,
    date: str | None = None,
    mapping: LabelMapping | None = None,
    annotation: AnnotationConfig = AnnotationConfig(),
    strict: bool = False,
    progress: Callable[[int, int], None] | None = None,
    max_pixels: int = MAX_IMAGE_PIXELS,
) -> ImagesSummary:
    """Colour images with polygon labels into the frames dataset (depth and intrinsics null).

    One row (and one part, keyed by the image's sha256) per image of `directory`; re-importing
    replaces the rows. Problems (unreadable images, bad regions, regions outside their image,
    images the labels name but the directory lacks, an image with the bytes or the stem of an
    earlier one in sorted order, which is not ingested) go to ingest_errors; with `strict` any
    problem raises before anything is written. A labels file that cannot be used whole (see
    `peduncle.annotations`) raises LabelError, a directory without images FileNotFoundError,
    before anything is written.
    """
    t0 = time.perf_counter()
    mapping = mapping or LabelMapping()
    directory, labels_file = Path(directory), Path(labels_file)
    for name, value in (("cultivar", cultivar), ("trip", trip)):
        check_slug(name, value)
    if date is not None:
        check_date("date", date)
    if not directory.is_dir():
        raise FileNotFoundError(f"{directory}: no such directory")
    named = sorted(p for p in directory.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    # one folder is one import (its labels file names its images): images further down are
    # not read, and said (once passed over without a word)
    below = sorted(
        str(d.relative_to(directory))
        for d in directory.iterdir()
        if d.is_dir()
        and d.suffix.lower() not in IMAGE_SUFFIXES
        and any(p.suffix.lower() in IMAGE_SUFFIXES for p in d.rglob("*"))
    )
    # never opened: a FIFO would block for good, a directory or a dangling link does not read
    # (once passed over without a word); each is a problem, the others are ingested
    files = [p for p in named if p.is_file()]
    odd = [p for p in named if not p.is_file()]
    if not files:  # as `ingest` of a directory without recordings: bad input, nothing written
        raise FileNotFoundError(
            f"{directory}: no images in this directory ({', '.join(IMAGE_SUFFIXES)} files)"
            + (f"; {', '.join(_not_a_file(p) for p in odd[:3])}" if odd else "")
        )
    summary = ImagesSummary(str(directory), str(labels_file), cultivar, trip)
    summary.subfolders_not_read = below
    # LabelError: the whole file is unusable
    labels = by_image_name(read_labels(labels_file, mapping), labels_file)
    by_name = {nfc(p.name): p for p in files}
    odd_names = {nfc(p.name) for p in odd}
    summary.missing_images = sorted(n for n in labels if n not in by_name and n not in odd_names)
    labels_sha = file_sha256(labels_file)
    general = [
        Problem("labels", f"{labels_file}: labels name {n}, which is not in {directory}")
        for n in summary.missing_images
    ] + [Problem("frame", f"{_not_a_file(p)}: not read") for p in odd]
    ignored: Counter = Counter()

    first: dict[str, Path] = {}  # sha256 -> the first image with those bytes
    stems: dict[str, Path] = {}  # recording name (the stem) -> the image ingested under it

    def build(path: Path) -> tuple[dict | None, str, list[Problem], Counter]:
        """The image's frames row (None if not ingested), its sha256, its problems and what it
        adds to the summary's counts once it is written (`ignored:<kind>` for ignored regions)."""
        tally: Counter = Counter()
        data = path.read_bytes()
        sha = bytes_sha256(data)
        if first.setdefault(sha, path) != path:  # a part is keyed by the bytes: first name wins
            return (
                None,
                sha,
                [Problem("frame", f"{path}: the same bytes as {first[sha]}: not ingested again")],
                tally,
            )
        try:  # the header's size, before decoding allocates it
            check_encoded(data, str(path), max_pixels)
        except FrameError as exc:
            return None, sha, [Problem("frame", str(exc))], tally
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            return None, sha, [Problem("frame", f"{path}: not a readable image")], tally
        # a frame is known by (cultivar, trip, recording = stem, stamp 0): a.png and a.jpg would
        # be one frame twice; the first in sorted order keeps the name. Names are one in NFC, as
        # stored ones are: café in two Unicode forms were both kept, and the next import of the
        # folder replaced one with the other (sweep 20, B1)
        if stems.setdefault(nfc(path.stem), path) != path:
            return (
                None,
                sha,
                [
                    Problem(
                        "frame",
                        f"{path}: the same name {path.stem!r} as {stems[nfc(path.stem)]} (an image is "
                        "known by its file name without the extension): not ingested; rename "
                        "one of them",
                    )
                ],
                tally,
            )
        height, width = image.shape[:2]
        fmt = _image_format(data)
        colour = data if fmt else encode_png(image)
        item = labels.get(nfc(path.name))
        problems: list[Problem] = []
        mask_bytes, boxes, fruit = None, None, None
        if item is not None:
            try:
                if item.width and item.height and (item.width, item.height) != (width, height):
                    raise LabelError(
                        f"{labels_file}: {path.name} is labelled as "
                        f"{item.width}x{item.height}, the image is {width}x{height}"
                    )
                r = rasterise(item, width, height, mapping, annotation.peduncle_margin_px)
                tally.update({f"ignored:{k}": n for k, n in r.ignored.items()})
                boxes = [b._asdict() for b in r.pepper_boxes]
                if r.fruit is not None:  # what the pepper model can be trained on
                    fruit = encode_png(r.fruit.astype(np.uint8))
                if r.mask is not None:
                    mask_bytes = encode_png(r.mask)
                    tally.update(
                        labelled=1,
                        with_peduncle=r.peduncles > 0,
                        peduncle_regions=r.peduncles,
                        pepper_boxes=len(r.pepper_boxes),
                        empty_regions=r.empty,
                    )
            except LabelError as exc:
                problems.append(Problem("labels", str(exc)))
                boxes = fruit = None
        if item is None and (kept := _stored_labels(storage, sha)) is not None:
            # bytes ingested before, which this labels file does not name: their labels stay
            # (once a file of some images left every other image stored unlabelled, exit 0)
            mask_bytes, boxes, fruit = kept["labels"], kept["pepper_boxes"], kept["fruit"]
            tally["labels_kept"] = 1
        elif mask_bytes is None:
            tally["unlabelled"] = 1
        row = {
            "site": site,
            "date": date,
            "robot": None,
            "source": "images",
            "recording": path.stem,
            "recording_sha256": sha,
            "stamp_ns": 0,
            "depth_stamp_ns": None,
            "frame_id": None,
            "width": width,
            "height": height,
            "fx": None,
            "fy": None,
            "cx": None,
            "cy": None,
            "distortion_model": None,
            "distortion": None,
            "colour": colour,
            "colour_format": fmt or "png",
            "depth": None,
            "depth_nonfinite_px": None,
            "pixels_sha256": pixels_sha256(colour, None),
            "colour_sha256": colour_sha256(image),
            "colour_phash": colour_phash(image),
            "labels": mask_bytes,
            "pepper_boxes": boxes,
            "fruit": fruit,
            "world_frame": None,
            "world_from_camera_rotation": None,
            "world_from_camera_translation": None,
        }
        return row, sha, problems, tally

    if strict:  # a dry run first: nothing is written unless every image and region is fine
        found = list(general)
        for path in files:
            found += build(path)[2]
        first.clear()
        stems.clear()
        if found:
            raise RecordingError(strict_failure(str(labels_file), found).args[0])
    # read what is stored and commit under the trip's images lock: two runs of one name at
    # once each read the other's image as absent and both were kept (two images of one name)
    with storage.lock(DATASETS, images_lock(cultivar, trip)):
        # an image is known by its name in its cultivar and trip, as a recording is: new bytes
        # under a stored name (edited, re-saved) replace the earlier ones, never sit beside them
        earlier: dict[str, set[str]] = {}
        stored_as: dict[str, tuple[str, str, str]] = {}  # sha256 -> cultivar, trip, name stored
        stored = storage.read(
            FRAMES, columns=["cultivar", "trip", "recording", "recording_sha256", "source"]
        )
        recordings = set()  # names of the cultivar's and trip's recordings
        for r in stored.to_pylist():
            if r["source"] == "images":
                stored_as[r["recording_sha256"]] = (r["cultivar"], r["trip"], r["recording"])
                if (r["cultivar"], r["trip"]) == (cultivar, trip):
                    earlier.setdefault(nfc(r["recording"]), set()).add(r["recording_sha256"])
            elif (r["cultivar"], r["trip"]) == (cultivar, trip):
                recordings.add(nfc(r["recording"] or ""))
        for n, path in enumerate(files, start=1):
            row, sha, problems, tally = build(path)
            if first[sha] != path:  # a duplicate: its problem goes with the labels file's
                general += problems
                continue
            if row is not None and nfc(path.stem) in recordings:
                # a split is known by the name: the two would share one (sweep 19, A3)
                general.append(
                    Problem(
                        "frame",
                        f"{path}: {path.stem!r} is the name of a recording stored in "
                        f"{cultivar}/{trip}: not ingested (rename the image, or give another "
                        "--trip)",
                    )
                )
                continue
            was = stored_as.get(sha)
            if row is not None and was is not None:
                if was[:2] == (cultivar, trip) and nfc(was[2]) != nfc(path.stem):
                    # a copy under another name (backup_00.png) once replaced the stored image and
                    # its labels: the first name wins, as within one call (the problem goes with the
                    # labels file's: the bytes' own key holds the stored image's)
                    general.append(
                        Problem(
                            "frame",
                            f"{path}: the same bytes as the stored image {was[2]!r}: not ingested again",
                        )
                    )
                    continue
                elif was[:2] != (cultivar, trip):  # the bytes move here, as a recording's do: said
                    summary.moved.append(f"{path.stem} (from {was[0]}/{was[1]})")
            if row is not None:
                storage.replace(FRAMES, sha, [row], cultivar=cultivar, trip=trip)
                summary.images += 1
                # counted once written: an image refused above (a stored copy) once counted as labelled
                for name in COUNTED:
                    setattr(summary, name, getattr(summary, name) + tally[name])
                if tally["labels_kept"]:
                    summary.labels_kept.append(path.stem)
                ignored.update({k[8:]: n for k, n in tally.items() if k.startswith("ignored:")})
                old = earlier.get(nfc(path.stem), set()) - {sha}
                for key in sorted(old):  # after the new part is in place
                    storage.delete_key(FRAMES, key)
                    storage.delete_key(INGEST_ERRORS, key)
                if old:
                    summary.replaced.append(path.stem)
            storage.replace(
                INGEST_ERRORS,
                sha,
                error_rows(
                    problems, str(path), path.stem, sha, {"cultivar": cultivar, "trip": trip}
                ),
            )
            summary.errors += len(problems)
            summary.error_reasons += [p.reason for p in problems]
            if progress:
                progress(n, len(files))
    storage.replace(
        INGEST_ERRORS,
        labels_sha,
        error_rows(
            general,
            str(labels_file),
            labels_file.stem,
            labels_sha,
            {"cultivar": cultivar, "trip": trip},
        ),
    )
    summary.errors += len(general)
    summary.error_reasons = (summary.error_reasons + [p.reason for p in general])[:SHOWN_ERRORS]
    summary.ignored_regions = dict(sorted(ignored.items()))
    summary.seconds = time.perf_counter() - t0
    return summary
