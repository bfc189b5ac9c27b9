"""Labelled images and label files that are too large, duplicated or malformed: each a clear
problem naming the file and entry, nothing allocated for what a header merely claims, and the
other images go on."""

from __future__ import annotations

import json
import shutil
import struct
import zlib

import cv2
import numpy as np
import pytest

from peduncle.annotations import LabelError, read_labels
from peduncle.ingest.images import ingest_images
from peduncle.storage import Storage
from tests.test_annotations import PED_POLY, _via_csv

from .counts import record


def _images(tmp_path):
    d = tmp_path / "images"
    d.mkdir()
    rng = np.random.default_rng(0)
    for name in ("a.png", "b.png"):
        cv2.imwrite(str(d / name), rng.integers(0, 256, (40, 50, 3), dtype=np.uint8))
    return d


def _via(tmp_path, names):
    return _via_csv(tmp_path / "labels.csv", [(n, PED_POLY, {"Type": "peduncle"}) for n in names])


def _png_claiming(width: int, height: int) -> bytes:
    """A small PNG whose header claims width x height (its data is one compressed zero run)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    idat = zlib.compress(b"\0" * 100_000, 9)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def test_an_image_whose_header_claims_too_many_pixels_is_refused_before_decoding(tmp_path):
    d = _images(tmp_path)
    (d / "huge.png").write_bytes(_png_claiming(20_000, 20_000))  # once 3.3 GB when decoded
    st = Storage(str(tmp_path / "st"))
    s = ingest_images(d, _via(tmp_path, ["a.png"]), st, cultivar="ducati", trip="lab")
    assert s.images == 2 and s.errors == 1  # the others go on
    [err] = st.read("ingest_errors").to_pylist()
    assert "huge.png" in err["file"] and "pixels" in err["reason"]
    record("image-header-claims-400-megapixels", outcome="error")


def test_two_identical_images_are_ingested_once_and_said_so(tmp_path):
    d = _images(tmp_path)
    shutil.copy(d / "a.png", d / "zz_copy.png")
    st = Storage(str(tmp_path / "st"))
    s = ingest_images(d, _via(tmp_path, ["a.png"]), st, cultivar="ducati", trip="lab")
    rows = st.read("frames", columns=["recording", "labels"]).to_pylist()
    # before: the copy's unlabelled row replaced a's, under the copy's name
    assert {(r["recording"], r["labels"] is not None) for r in rows} == {("a", True), ("b", False)}
    assert s.images == 2 and s.labelled == 1 and s.errors == 1
    reasons = [e["reason"] for e in st.read("ingest_errors").to_pylist()]
    assert any("zz_copy.png" in r and "the same bytes as" in r for r in reasons)
    record("images-same-bytes-two-names", outcome="error")


def _coco(tmp_path, segmentation, image=None):
    path = tmp_path / "coco.json"
    coco = {
        "images": [image or {"id": 1, "file_name": "a.png", "width": 50, "height": 40}],
        "categories": [{"id": 1, "name": "peduncle"}],
        "annotations": [{"id": 7, "image_id": 1, "category_id": 1, "segmentation": segmentation}],
    }
    path.write_text(json.dumps(coco))
    return path


@pytest.mark.parametrize(
    ("segmentation", "image", "match"),
    [
        ({"counts": [0, 10], "size": [60000, 60000]}, None, "RLE mask is 60000x60000"),
        ({"counts": [0, 10], "size": [60000, 60000]}, {"id": 1, "file_name": "a.png"}, "larger"),
        ({"counts": [0, 10], "size": [-1, -1]}, None, "not positive"),
        ({"counts": [5, -3, 2000], "size": [40, 50]}, None, "not positive"),
        ({"counts": ["x"], "size": [40, 50]}, None, "whole numbers"),
        ({"counts": [0, 10], "size": [40, 50]}, None, "cover 10 pixels"),
    ],
)
def test_a_coco_rle_is_checked_before_anything_is_allocated(tmp_path, segmentation, image, match):
    # once: a 200-byte RLE claiming 60000 x 60000 allocated 3.6 GB (ArrayMemoryError)
    with pytest.raises(LabelError, match=match) as err:
        read_labels(_coco(tmp_path, segmentation, image))
    assert "annotation 7" in str(err.value)
    record(f"coco-rle-{match.split()[0].lower()}", outcome="error")


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"images": [{"id": 1}], "annotations": []}, r"images\[0\] has no file_name"),
        ({"images": [5], "annotations": []}, r"images\[0\] is int"),
        ({"images": [], "annotations": [3]}, r"annotations\[0\] is int"),
        ({"images": {}, "annotations": []}, "images must be a list"),
    ],
)
def test_a_coco_file_of_the_wrong_shape_is_one_error_naming_the_entry(tmp_path, data, match):
    path = tmp_path / "coco.json"
    path.write_text(json.dumps({"categories": [{"id": 1, "name": "fruit"}], **data}))
    with pytest.raises(LabelError, match=match):
        read_labels(path)
    record(f"coco-shape-{match.split()[0].strip('^').lower()}", outcome="error")


@pytest.mark.parametrize(
    ("annotation", "match"),
    [
        ({"bbox": ["x", 1, 2, 3]}, "bbox: .* is not a list of numbers"),
        ({"bbox": [1, 2]}, "bbox: 2 numbers, want 4"),
        ({"segmentation": 5}, "segmentation is int"),
        ({"segmentation": [["a", "b", "c", "d", "e", "f"]]}, "polygon 0: .* not a list of numbers"),
    ],
)
def test_a_coco_region_that_is_not_numbers_is_one_error(tmp_path, annotation, match):
    path = tmp_path / "coco.json"
    ann = {"id": 7, "image_id": 1, "category_id": 1, **annotation}
    coco = {
        "images": [{"id": 1, "file_name": "a.png", "width": 50, "height": 40}],
        "categories": [{"id": 1, "name": "peduncle"}],
        "annotations": [ann],
    }
    path.write_text(json.dumps(coco))
    with pytest.raises(LabelError, match=f"annotation 7: {match}"):
        read_labels(path)
    kind = f"coco-region-{next(iter(annotation))}-{match.split()[0].strip(':')}"
    record(kind, outcome="error")


def test_a_via_csv_polygon_of_20000_points_reads(tmp_path):
    # once: "field larger than field limit (131072)" from the csv module, a traceback
    shape = {"name": "polygon", "all_points_x": list(range(20_000)), "all_points_y": [5] * 20_000}
    path = _via_csv(tmp_path / "v.csv", [("a.png", shape, {"Type": "peduncle"})])
    [region] = read_labels(path)["a.png"].regions
    assert region.points.shape == (20_000, 2)
    record("via-csv-polygon-20000-points", outcome="ok")


@pytest.mark.parametrize(
    ("regions", "match"),
    [([5], "region 0 is int"), ("abc", "regions must be a list")],
)
def test_a_via_json_region_that_is_not_an_object_is_one_error(tmp_path, regions, match):
    path = tmp_path / "via.json"
    entry = {"filename": "a.png", "size": 1, "regions": regions, "file_attributes": {}}
    path.write_text(json.dumps({"a.png1": entry}))
    with pytest.raises(LabelError, match=f"a.png {match}"):
        read_labels(path)
    record(f"via-json-{match.split()[-1]}-region", outcome="error")
