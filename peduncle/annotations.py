"""Polygon labels from annotation tools -> pepper boxes and 0/1/2 annotation masks.

Formats: VGG Image Annotator (VIA) CSV export and VIA JSON project/export, and COCO JSON
(polygon or uncompressed-RLE segmentations). Each region has a type: in VIA a region attribute
(default ``Type``), in COCO the category name. Types map to fruit / peduncle by name (defaults
``fruit`` and ``peduncle``, case-insensitive; several names allowed); other types are ignored and
counted, unless no region maps to peduncle: then an unmapped type is refused (most likely the
peduncles under another name).

The mask follows the study's annotation rule (as the simulator's annotator does): 1 = peduncle
(every peduncle polygon), 2 = surely not peduncle (everything farther than ``margin_px`` from any
peduncle pixel), 0 = unlabelled (the ring of ``margin_px`` around the peduncles, where a
hand-drawn outline is uncertain). Fruit polygons give the pepper boxes.

What a labels file must hold (each a `LabelError` naming the file and entry, before anything is
written): at least one image and one region (an empty file would leave every image
unlabelled); no region listed twice for one image (the same VIA ``region_id``, or the same shape
and attributes; the same COCO annotation id, or the same image, category and geometry); in COCO
one id per ``file_name`` and one ``file_name`` per id. When rasterised, a region must lie within
the image but for `edge_tolerance_px` (else a `LabelError` for that image: labels made for another
image size); regions that draw no pixel are not counted as fruits or peduncles.
"""

from __future__ import annotations

import csv
import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from .config import AnnotationConfig
from .recording.decode import MAX_IMAGE_PIXELS
from .roi import Box, mask_box

FRUIT = "fruit"
PEDUNCLE = "peduncle"


class LabelError(ValueError):
    """A labels file (or one of its regions) cannot be read; the message says where."""


MAX_COORD_PX = 100_000  # far beyond any camera's image: a coordinate past it is a broken file
# how far a region's points may lie outside the image (VIA puts an edge vertex at x = width, a
# click can land a pixel or so past the border); farther is labels made for another image size
EDGE_TOLERANCE_PX = 2.0
EDGE_TOLERANCE_FRACTION = 0.01  # of the image's width (x) or height (y), when larger
_SIZES = {"rect": ("width", "height"), "circle": ("r",), "ellipse": ("rx", "ry")}


@dataclass
class Region:
    shape: str  # polygon | polyline | rect | circle | ellipse | mask
    label: str | None
    points: np.ndarray | None = None  # polygon vertices (N, 2), x/y pixels
    params: dict[str, float] = field(default_factory=dict)  # rect / circle / ellipse
    mask: np.ndarray | None = None  # decoded RLE (COCO)
    where: str = ""  # for messages: file and row/annotation id
    # a polygon's further parts: one COCO object drawn as several polygons (a fruit a leaf
    # crosses) is one region, once two fruit with two pepper boxes
    more: tuple[np.ndarray, ...] = ()

    def __post_init__(self) -> None:
        """Geometry a rasteriser can draw: finite pixels within `MAX_COORD_PX`, sizes >= 0
        (a polygon at 1e300 or NaN was stored as a peduncle after 13 s of rasterising)."""
        values = np.concatenate(
            [
                np.ravel(self.points) if self.points is not None else np.empty(0),
                *(np.ravel(p) for p in self.more),
                np.array(list(self.params.values()), np.float64),
            ]
        )
        if not np.all(np.isfinite(values)) or np.any(np.abs(values) > MAX_COORD_PX):
            raise LabelError(
                f"{self.where}: {self.shape} coordinates must be finite pixel values within "
                f"+-{MAX_COORD_PX:,}"
            )
        for name in _SIZES.get(self.shape, ()):
            if self.params[name] < 0:
                raise LabelError(f"{self.where}: {self.shape} {name} must be >= 0")


@dataclass
class ImageLabels:
    filename: str
    regions: list[Region] = field(default_factory=list)
    width: int | None = None  # as the labels file says (COCO)
    height: int | None = None


@dataclass(frozen=True)
class LabelMapping:
    fruit: tuple[str, ...] = (FRUIT,)
    peduncle: tuple[str, ...] = (PEDUNCLE,)
    type_attribute: str = "Type"  # VIA region attribute holding the type
    # a VIA polyline is a line an annotator clicks along a thin peduncle, not an outline: it is
    # drawn this wide (once filled as the polygon its clicks close, a triangle of leaf)
    line_width_px: int = 3

    def __post_init__(self) -> None:
        # a type named both ways was read as fruit, unsaid (sweep 26, H3)
        both = {n.strip().lower() for n in self.fruit} & {n.strip().lower() for n in self.peduncle}
        if both:
            raise ValueError(
                f"region type(s) {', '.join(sorted(both))} named both as fruit and as peduncle "
                "(--fruit, --peduncle): give each type one meaning"
            )

    def kind(self, label: str | None) -> str | None:
        if label is None:
            return None
        low = label.strip().lower()
        if low in {n.lower() for n in self.fruit}:
            return FRUIT
        if low in {n.lower() for n in self.peduncle}:
            return PEDUNCLE
        return None


# --------------------------------------------------------------------------- readers


def read_labels(path: str | Path, mapping: LabelMapping = LabelMapping()) -> dict[str, ImageLabels]:
    """Labels per image file name, from a VIA CSV, VIA JSON or COCO JSON file."""
    path = Path(path)
    if not path.exists():
        raise LabelError(f"{path}: no such labels file")
    if not path.is_file():  # a FIFO would block the read forever, a directory fail later
        raise LabelError(f"{path}: not a regular file (want a VIA CSV, VIA JSON or COCO JSON file)")
    if path.suffix.lower() == ".csv":
        out = read_via_csv(path, mapping)
    else:
        try:
            data = json.loads(path.read_text(encoding="utf-8-sig"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise LabelError(f"{path}: neither CSV nor valid JSON: {exc}") from exc
        if isinstance(data, dict) and "images" in data and "annotations" in data:
            out = read_coco(path, data)
        else:
            out = read_via_json(path, data, mapping)
    # an empty file once replaced the labels of images already ingested with nothing
    if not out:
        raise LabelError(f"{path}: names no image: nothing to label the images with")
    if not any(item.regions for item in out.values()):
        raise LabelError(
            f"{path}: names {len(out)} image(s) but holds no region: nothing to label them with"
        )
    # a file none of whose regions means fruit or peduncle (its types under another attribute,
    # "type" for "Type") once replaced every stored label with nothing, exit 0
    regions = [r for item in out.values() for r in item.regions]
    if all(mapping.kind(r.label) is None for r in regions):
        types = Counter(r.label for r in regions if r.label is not None)
        untyped = sum(r.label is None for r in regions)
        raise LabelError(
            f"{path}: none of its {len(regions)} region(s) is of a type meaning fruit or peduncle"
            + (
                f" (types found: {', '.join(f'{t!r}' for t, _ in types.most_common(5))}; give "
                "--fruit / --peduncle to name them)"
                if types
                else ""
            )
            + (
                f"; {untyped} region(s) have no {mapping.type_attribute!r} attribute (give "
                "--type-attribute to read their type from another one)"
                if untyped
                else ""
            )
        )
    # a file whose peduncles are under a type that maps to nothing ("peduncles" for
    # "peduncle") once stored every image as labelled, the peduncles as "surely not
    # peduncle", exit 0: with no peduncle at all, an unmapped type is most likely them
    if not any(mapping.kind(r.label) == PEDUNCLE for r in regions):
        unmapped = Counter(r.label for r in regions if mapping.kind(r.label) is None)
        if unmapped:
            found = ", ".join(
                f"{t!r} ({n})" if t is not None else f"no {mapping.type_attribute!r} ({n})"
                for t, n in unmapped.most_common()
            )
            raise LabelError(
                f"{path}: no region is of a type meaning peduncle (accepted: "
                f"{', '.join(repr(n) for n in mapping.peduncle)}; fruit: "
                f"{', '.join(repr(n) for n in mapping.fruit)}), yet some types map to nothing: "
                f"{found}; give --peduncle to name the peduncles' type (labelled this way every "
                "peduncle would be stored as surely not peduncle)"
            )
    return out


def _canonical(*values: Any) -> str:
    """One string for equal JSON values (key order aside): how a repeated region is told."""
    return json.dumps(values, sort_keys=True, default=str)


class _Repeats:
    """Regions seen per image, by id and by content: a region listed twice (a careless merge of
    two exports) would count every fruit box and peduncle twice."""

    def __init__(self) -> None:
        self.ids: dict[tuple[str, str], str] = {}
        self.contents: dict[tuple[str, str], str] = {}

    def check(self, image: str, region_id: Any, content: str | None, where: str, what: str) -> None:
        """One region (each call another) of `image`, at `where`; `region_id` None: the format
        has none; `content` None: nothing drawn to compare."""
        has_id = region_id is not None and str(region_id).strip() != ""
        name = f"{what} {region_id}" if has_id else what
        if has_id:
            key = (image, str(region_id).strip())
            if key in self.ids:
                raise LabelError(
                    f"{where}: {image} {name} is listed twice (first at {self.ids[key]}): merge "
                    "the exports without repeating their regions"
                )
            self.ids[key] = where
        if content is None:
            return
        key = (image, content)
        if key in self.contents:
            raise LabelError(
                f"{where}: {image} {name} repeats the region at {self.contents[key]} (the same "
                "shape and type): merge the exports without repeating their regions"
            )
        self.contents[key] = where


def _json_field(text: str, where: str) -> Any:
    try:
        return json.loads(text) if text and text.strip() else {}
    except json.JSONDecodeError as exc:
        raise LabelError(f"{where}: not valid JSON: {text[:60]!r}: {exc}") from exc


def _via_region(shape: dict, attrs: dict, mapping: LabelMapping, where: str) -> Region:
    try:
        return _via_shape(shape, attrs, mapping, where)
    except (AttributeError, KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, LabelError):
            raise
        raise LabelError(f"{where}: bad region geometry ({type(exc).__name__}: {exc})") from exc


def _via_shape(shape: dict, attrs: dict, mapping: LabelMapping, where: str) -> Region:
    name = shape.get("name")
    label = attrs.get(mapping.type_attribute) if isinstance(attrs, dict) else None
    if isinstance(label, dict):  # VIA checkbox attribute: {"fruit": true}
        label = next((k for k, v in label.items() if v), None)
    label = None if label is None else str(label)
    if name in ("polygon", "polyline"):
        xs, ys = shape.get("all_points_x") or [], shape.get("all_points_y") or []
        if len(xs) != len(ys):
            raise LabelError(f"{where}: {name} has {len(xs)} x and {len(ys)} y values")
        least = 3 if name == "polygon" else 2
        if len(xs) < least:
            raise LabelError(f"{where}: {name} has {len(xs)} point(s), needs at least {least}")
        return Region(name, label, np.column_stack([xs, ys]).astype(np.float64), where=where)
    if name == "rect":
        return Region(
            "rect",
            label,
            params={k: float(shape[k]) for k in ("x", "y", "width", "height")},
            where=where,
        )
    if name == "circle":
        return Region(
            "circle", label, params={k: float(shape[k]) for k in ("cx", "cy", "r")}, where=where
        )
    if name == "ellipse":
        p = {k: float(shape[k]) for k in ("cx", "cy", "rx", "ry")}
        p["theta"] = float(shape.get("theta", 0.0))
        return Region("ellipse", label, params=p, where=where)
    raise LabelError(
        f"{where}: unsupported region shape {name!r} (polygon, polyline, rect, circle, ellipse)"
    )


# a polygon of 20,000 points is a field of ~200 kB, past the csv module's 128 kB default
CSV_FIELD_LIMIT = 1 << 26


def read_via_csv(path: Path, mapping: LabelMapping = LabelMapping()) -> dict[str, ImageLabels]:
    csv.field_size_limit(max(csv.field_size_limit(), CSV_FIELD_LIMIT))
    try:
        return _read_via_csv(path, mapping)
    except csv.Error as exc:
        raise LabelError(f"{path}: not readable as CSV: {exc}") from None


def _read_via_csv(path: Path, mapping: LabelMapping) -> dict[str, ImageLabels]:
    out: dict[str, ImageLabels] = {}
    with open(path, newline="", encoding="utf-8-sig") as fh:
        reader = csv.DictReader(fh)
        need = {"filename", "region_shape_attributes", "region_attributes"}
        if not reader.fieldnames or not need <= set(reader.fieldnames):
            raise LabelError(
                f"{path}: not a VIA CSV export (columns {reader.fieldnames}, want {sorted(need)})"
            )
        repeats = _Repeats()
        for line, row in enumerate(reader, start=2):
            where = f"{path}:{line}"
            item = out.setdefault(row["filename"], ImageLabels(row["filename"]))
            shape = _json_field(row["region_shape_attributes"], where)
            if not shape:
                continue  # an image without regions
            attrs = _json_field(row["region_attributes"], where)
            item.regions.append(_via_region(shape, attrs, mapping, where))
            content = _canonical(shape, attrs)
            repeats.check(row["filename"], row.get("region_id"), content, where, "region_id")
    return out


def read_via_json(
    path: Path, data: Any, mapping: LabelMapping = LabelMapping()
) -> dict[str, ImageLabels]:
    if isinstance(data, dict) and "_via_img_metadata" in data:
        data = data["_via_img_metadata"]
    if not isinstance(data, dict):
        raise LabelError(f"{path}: not a VIA JSON export nor COCO JSON")
    out: dict[str, ImageLabels] = {}
    keys: dict[str, str] = {}  # file name -> its record's key
    repeats = _Repeats()
    for key, entry in data.items():
        if not isinstance(entry, dict) or "filename" not in entry:
            raise LabelError(f"{path}: entry {key!r} is not a VIA image record")
        # once merged: two records of one file name (two files of that name, or an old and a
        # corrected record) gave the image both records' regions
        if entry["filename"] in out:
            raise LabelError(
                f"{path}: {entry['filename']} has two records ({keys[entry['filename']]!r} and "
                f"{key!r}): one image, one record (merging them could count regions twice)"
            )
        keys[entry["filename"]] = key
        item = out.setdefault(entry["filename"], ImageLabels(entry["filename"]))
        regions = entry.get("regions") or []
        if isinstance(regions, dict):  # VIA 1.x
            regions = list(regions.values())
        if not isinstance(regions, list):
            raise LabelError(f"{path}: {entry['filename']} regions must be a list")
        for i, r in enumerate(regions):
            if not isinstance(r, dict):
                raise LabelError(
                    f"{path}: {entry['filename']} region {i} is {type(r).__name__}, not an object"
                )
            where = f"{path}: {entry['filename']} region {i}"
            shape, attrs = r.get("shape_attributes") or {}, r.get("region_attributes") or {}
            item.regions.append(_via_region(shape, attrs, mapping, where))
            # VIA JSON regions carry no id: an identical region object is the repeat
            repeats.check(entry["filename"], None, _canonical(shape, attrs), where, "region")
    return out


def _rle_decode(rle: dict, where: str, image_size: tuple | None = None) -> np.ndarray:
    """An uncompressed COCO RLE as a (h, w) mask, checked before anything is allocated: its
    size against the image's (w, h) when the file gives it, and against MAX_IMAGE_PIXELS (a
    200-byte RLE can claim a 60000 x 60000 mask)."""
    counts, size = rle.get("counts"), rle.get("size")
    if isinstance(counts, str):
        raise LabelError(
            f"{where}: compressed RLE segmentation is not supported (export "
            "polygons or uncompressed RLE)"
        )
    if not isinstance(counts, list) or not isinstance(size, list) or len(size) != 2:
        raise LabelError(f"{where}: malformed RLE segmentation")
    try:
        h, w = int(size[0]), int(size[1])
        runs = [int(n) for n in counts]
    except (TypeError, ValueError, OverflowError):
        raise LabelError(f"{where}: RLE size and counts must be whole numbers") from None
    if h <= 0 or w <= 0 or any(n < 0 for n in runs):
        raise LabelError(f"{where}: RLE size {size} or a count is not positive")
    if image_size is not None and None not in image_size and (w, h) != tuple(image_size):
        raise LabelError(f"{where}: RLE mask is {w}x{h}, the image {image_size[0]}x{image_size[1]}")
    if h * w > MAX_IMAGE_PIXELS:
        raise LabelError(f"{where}: RLE mask of {w}x{h} is larger than any image ingested")
    if sum(runs) != h * w:
        raise LabelError(f"{where}: RLE counts cover {sum(runs)} pixels, the mask has {h * w}")
    flat = np.zeros(h * w, np.uint8)
    pos, value = 0, 0
    for n in runs:
        if value:
            flat[pos : pos + n] = 1
        pos += n
        value ^= 1
    return flat.reshape(w, h).T  # COCO RLE runs down the columns


def _numbers(values: Any, n: int | None, where: str) -> np.ndarray:
    """`values` as a flat float array (of `n` numbers, if given), else LabelError naming them."""
    try:
        out = np.asarray(values, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise LabelError(f"{where}: {str(values)[:60]} is not a list of numbers") from None
    if n is not None and out.size != n:
        raise LabelError(f"{where}: {out.size} numbers, want {n}")
    return out


def _entries(path: Path, data: dict, section: str, required: tuple[str, ...]) -> list[dict]:
    """A COCO section's entries, each an object with the `required` fields (else LabelError
    naming the file, section and entry)."""
    entries = data.get(section, [])
    if not isinstance(entries, list):
        raise LabelError(f"{path}: {section} must be a list")
    for i, e in enumerate(entries):
        if not isinstance(e, dict):
            raise LabelError(f"{path}: {section}[{i}] is {type(e).__name__}, not an object")
        missing = [f for f in required if f not in e]
        if missing:
            raise LabelError(f"{path}: {section}[{i}] has no {', '.join(missing)}")
    return entries


def read_coco(path: Path, data: dict) -> dict[str, ImageLabels]:
    cats: dict[Any, str] = {}
    for c in _entries(path, data, "categories", ("id",)):
        # once the last name won: every fruit of a file listing id 1 twice became a peduncle
        if cats.setdefault(c["id"], str(c.get("name"))) != str(c.get("name")):
            raise LabelError(
                f"{path}: category id {c['id']} is listed twice ({cats[c['id']]!r} and "
                f"{c.get('name')!r}): one id, one category"
            )
    images = {}
    out: dict[str, ImageLabels] = {}
    ids: dict[str, Any] = {}  # file_name -> its image id
    for im in _entries(path, data, "images", ("id", "file_name")):
        item = ImageLabels(str(im["file_name"]), width=im.get("width"), height=im.get("height"))
        if im["id"] in images:
            raise LabelError(
                f"{path}: image id {im['id']} is listed twice ({images[im['id']].filename!r} "
                f"and {item.filename!r})"
            )
        # once: the second id's entry replaced the first's, and with it its annotations
        if ids.setdefault(item.filename, im["id"]) != im["id"]:
            raise LabelError(
                f"{path}: {item.filename} is listed under image ids {ids[item.filename]} and "
                f"{im['id']}: one image, one id (merging them could count regions twice)"
            )
        images[im["id"]] = item
        out[item.filename] = item
    repeats = _Repeats()
    for ann in _entries(path, data, "annotations", ()):
        where = f"{path}: annotation {ann.get('id')}"
        item = images.get(ann.get("image_id"))
        if item is None:
            raise LabelError(f"{where}: image_id {ann.get('image_id')} is not in images")
        if ann.get("category_id") not in cats:
            raise LabelError(f"{where}: category_id {ann.get('category_id')} is not in categories")
        label = cats[ann["category_id"]]
        drawn = ann.get("segmentation") or ann.get("bbox")
        content = _canonical(label, ann.get("segmentation"), ann.get("bbox")) if drawn else None
        repeats.check(item.filename, ann.get("id"), content, where, "annotation")
        seg = ann.get("segmentation")
        if isinstance(seg, dict):
            mask = _rle_decode(seg, where, (item.width, item.height))
            item.regions.append(Region("mask", label, mask=mask, where=where))
            continue
        if not seg:
            if ann.get("bbox"):
                x, y, w, h = _numbers(ann["bbox"], 4, f"{where}: bbox")
                item.regions.append(
                    Region(
                        "rect", label, params={"x": x, "y": y, "width": w, "height": h}, where=where
                    )
                )
            continue
        if not isinstance(seg, list):
            raise LabelError(f"{where}: segmentation is {type(seg).__name__}, not polygons or RLE")
        polygons = []
        for k, poly in enumerate(seg):
            pts = _numbers(poly, None, f"{where}: polygon {k}")
            if pts.size < 6 or pts.size % 2:
                raise LabelError(
                    f"{where}: polygon {k} has {pts.size} coordinates (want an "
                    "even number, at least 6)"
                )
            polygons.append(pts.reshape(-1, 2))
        if polygons:  # one annotation, one object: its polygons are parts of one region
            item.regions.append(
                Region("polygon", label, polygons[0], where=where, more=tuple(polygons[1:]))
            )
    return out


# --------------------------------------------------------------------------- rasterising


def edge_tolerance_px(size: int) -> float:
    """How far outside an image of `size` pixels (its width for x, height for y) a region's
    points may lie: `EDGE_TOLERANCE_PX`, or `EDGE_TOLERANCE_FRACTION` of the size when larger."""
    return max(EDGE_TOLERANCE_PX, EDGE_TOLERANCE_FRACTION * size)


def _anchor_points(region: Region) -> np.ndarray:
    """The points of a region that must lie in the image: polygon vertices, rectangle corners,
    circle and ellipse centres (their outline may cross the border: a fruit cut by the edge)."""
    if region.shape in ("polygon", "polyline"):
        return np.concatenate([np.reshape(p, (-1, 2)) for p in (region.points, *region.more)])
    p = region.params
    if region.shape == "rect":
        return np.array([[p["x"], p["y"]], [p["x"] + p["width"], p["y"] + p["height"]]])
    if region.shape in ("circle", "ellipse"):
        return np.array([[p["cx"], p["cy"]]])
    return np.empty((0, 2))  # a COCO mask: its size is checked against the image's


def check_within(region: Region, image: str, width: int, height: int) -> None:
    """LabelError unless the region lies within the width x height image, but for
    `edge_tolerance_px` (once: labels drawn on another resolution were clipped silently)."""
    pts = _anchor_points(region)
    if not pts.size:
        return
    tx, ty = edge_tolerance_px(width), edge_tolerance_px(height)
    out = (
        (pts[:, 0] < -tx) | (pts[:, 0] > width + tx) | (pts[:, 1] < -ty) | (pts[:, 1] > height + ty)
    )
    if out.any():
        x, y = pts[np.argmax(out)]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        raise LabelError(
            f"{region.where}: {region.shape} of {image} reaches ({x:g}, {y:g}) (it spans x "
            f"{lo[0]:g}..{hi[0]:g}, y {lo[1]:g}..{hi[1]:g}), outside the {width}x{height} image "
            f"(tolerance {tx:g} x {ty:g} px): labels made for another image size?"
        )


def _area(points: np.ndarray) -> float:
    """A polygon's area (shoelace), in square pixels."""
    x, y = np.asarray(points, np.float64).T
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def region_mask(region: Region, width: int, height: int, line_width_px: int = 3) -> np.ndarray:
    """The region's pixels (bool, height x width); a polyline is a line `line_width_px` wide."""
    canvas = np.zeros((height, width), np.uint8)
    if region.shape == "polyline":
        pts = np.rint(region.points).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(canvas, [pts], False, 1)
        if line_width_px > 1:  # OpenCV's own thick lines come out about two pixels wider
            size = (line_width_px, line_width_px)
            canvas = cv2.dilate(canvas, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, size))
    elif region.shape == "polygon":
        polygons = [
            np.rint(p).astype(np.int32).reshape(-1, 1, 2)
            for p in (region.points, *region.more)
            if _area(p) > 0  # all points on one spot or line: once a 1 px "peduncle"
        ]
        for pts in polygons:  # each filled alone: parts that overlap stay filled
            cv2.fillPoly(canvas, [pts], 1)
    elif region.shape == "rect":
        p = region.params
        x0, y0 = round(p["x"]), round(p["y"])
        x1, y1 = round(p["x"] + p["width"]), round(p["y"] + p["height"])
        canvas[max(y0, 0) : max(y1, 0), max(x0, 0) : max(x1, 0)] = 1
    elif region.shape == "circle":
        p = region.params
        cv2.circle(canvas, (round(p["cx"]), round(p["cy"])), round(p["r"]), 1, -1)
    elif region.shape == "ellipse":
        p = region.params
        cv2.ellipse(
            canvas,
            (round(p["cx"]), round(p["cy"])),
            (round(p["rx"]), round(p["ry"])),
            float(np.degrees(p["theta"])),
            0,
            360,
            1,
            -1,
        )
    elif region.shape == "mask":
        m = region.mask
        if m.shape != (height, width):
            raise LabelError(
                f"{region.where}: RLE mask is {m.shape[1]}x{m.shape[0]}, the image {width}x{height}"
            )
        canvas[m.astype(bool)] = 1
    else:
        raise LabelError(f"{region.where}: unsupported region shape {region.shape!r}")
    return canvas.astype(bool)


@dataclass
class Rasterised:
    mask: np.ndarray | None  # uint8 0/1/2, None when no fruit or peduncle region
    pepper_boxes: list[Box]
    fruit: np.ndarray | None  # bool: the fruit regions' pixels, None when there is none
    peduncles: int  # peduncle regions that draw at least one pixel
    fruits: int  # fruit regions that draw at least one pixel
    ignored: Counter  # region types that map to neither
    empty: int = 0  # fruit and peduncle regions that draw no pixel (not counted above)


def rasterise(
    labels: ImageLabels,
    width: int,
    height: int,
    mapping: LabelMapping = LabelMapping(),
    margin_px: int = AnnotationConfig.peduncle_margin_px,
) -> Rasterised:
    peduncle = np.zeros((height, width), bool)
    fruit = np.zeros((height, width), bool)
    boxes: list[Box] = []
    ignored: Counter = Counter()
    n_ped = n_fruit = n_empty = 0
    for region in labels.regions:  # every region first: a file for another size, not a mix
        check_within(region, labels.filename, width, height)
    for region in labels.regions:
        kind = mapping.kind(region.label)
        if kind is None:
            ignored[region.label or "(no type)"] += 1
            continue
        pixels = region_mask(region, width, height, mapping.line_width_px)
        if not pixels.any():  # once counted (a 1x1 image "with a peduncle" of no pixel)
            n_empty += 1
            continue
        if kind == PEDUNCLE:
            peduncle |= pixels
            n_ped += 1
        else:
            n_fruit += 1
            fruit |= pixels
            boxes.append(mask_box(pixels))
    if not n_ped and not n_fruit and not n_empty:
        return Rasterised(None, boxes, None, 0, 0, ignored)
    mask = np.full((height, width), 2, np.uint8)
    if margin_px > 0 and peduncle.any():
        size = 2 * margin_px + 1
        ring = cv2.dilate(
            peduncle.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
        )
        mask[ring.astype(bool)] = 0
    mask[peduncle] = 1
    boxes.sort()
    return Rasterised(mask, boxes, fruit if n_fruit else None, n_ped, n_fruit, ignored, n_empty)
