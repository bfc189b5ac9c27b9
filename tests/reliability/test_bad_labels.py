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

from peduncle.annotations import LabelError, rasterise, read_labels
from peduncle.ingest.images import ingest_images
from peduncle.recording.reader import RecordingError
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


# --------------------------------------------------------------------------- sweep 2 (F4-F28)


def _frames(st):
    rows = st.read("frames", columns=["recording", "labels", "pepper_boxes"]).to_pylist()
    return {r["recording"]: (r["labels"] is not None, r["pepper_boxes"]) for r in rows}


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("name", "text", "match"),
    [
        ("dict.json", "{}", "names no image"),
        ("coco.json", '{"images": [], "annotations": []}', "names no image"),
        (
            "header.csv",
            "filename,file_size,file_attributes,region_count,region_id,"
            "region_shape_attributes,region_attributes\n",
            "names no image",
        ),
        (
            "coco_no_region.json",
            json.dumps(
                {
                    "images": [{"id": 1, "file_name": "a.png"}],
                    "categories": [{"id": 1, "name": "peduncle"}],
                    "annotations": [],
                }
            ),
            r"names 1 image\(s\) but holds no region",
        ),
    ],
)
def test_a_labels_file_that_labels_nothing_is_refused_before_anything_is_written(
    tmp_path, capsys, name, text, match
):
    # once (F6): accepted as "VIA JSON with no images", every image stored again unlabelled:
    # the labels of the images already ingested were replaced with nothing, exit 0
    from peduncle.cli import main

    d = _images(tmp_path)
    st = Storage(str(tmp_path / "st"))
    ingest_images(d, _via(tmp_path, ["a.png"]), st, cultivar="ducati", trip="lab")
    before = _frames(st)
    assert before["a"][0]
    empty = _write(tmp_path, name, text)
    with pytest.raises(LabelError, match=match) as err:
        ingest_images(d, empty, st, cultivar="ducati", trip="lab")
    assert str(empty) in str(err.value)
    argv = ["ingest-images", str(d), "--labels", str(empty), "--cultivar", "ducati", "--trip"]
    assert main([*argv, "lab", "--storage", st.root]) == 2
    assert name in capsys.readouterr().err
    assert _frames(st) == before  # nothing written
    record(f"labels-that-label-nothing-{name}", outcome="error")


def test_a_coco_file_name_under_two_image_ids_is_refused(tmp_path):
    # once (F23): the second id's entry replaced the first's, and the first id's 14 fruit
    # annotations were dropped without a word
    coco = {
        "images": [{"id": 1, "file_name": "a.png"}, {"id": 2, "file_name": "a.png"}],
        "categories": [{"id": 1, "name": "fruit"}, {"id": 2, "name": "peduncle"}],
        "annotations": [
            {"id": 1, "image_id": 1, "category_id": 1, "segmentation": [[10, 20, 30, 20, 30, 35]]},
            {"id": 2, "image_id": 2, "category_id": 2, "segmentation": [[19, 5, 21, 5, 21, 19]]},
        ],
    }
    path = _write(tmp_path, "coco.json", json.dumps(coco))
    with pytest.raises(LabelError, match="a.png is listed under image ids 1 and 2") as err:
        read_labels(path)
    assert "coco.json" in str(err.value)
    coco["images"][1]["file_name"] = "b.png"
    coco["images"].append({"id": 1, "file_name": "c.png"})  # one id, two images
    path.write_text(json.dumps(coco))
    with pytest.raises(LabelError, match="image id 1 is listed twice"):
        read_labels(path)
    record("coco-file-name-under-two-ids", outcome="error")


def _repeated_csv_rows(tmp_path):
    path = _via(tmp_path, ["a.png", "b.png"])
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines + lines[1:]))  # the same export appended again
    return path, "a.png region_id 0 is listed twice"


def _same_region_other_id(tmp_path):
    path = _via_csv(
        tmp_path / "labels.csv",
        [("a.png", PED_POLY, {"Type": "peduncle"}), ("a.png", PED_POLY, {"Type": "peduncle"})],
    )  # region_id 0 and 1, one shape
    return path, "a.png region_id 1 repeats the region at .*labels.csv:2"


def _via_json_twice(tmp_path):
    region = {"shape_attributes": PED_POLY, "region_attributes": {"Type": "peduncle"}}
    entry = {"filename": "a.png", "size": 1, "regions": [region, dict(region)]}
    return _write(tmp_path, "via.json", json.dumps({"a.png1": entry})), "a.png region repeats"


def _coco_annotation_twice(tmp_path):
    ann = {"id": 7, "image_id": 1, "category_id": 1, "segmentation": [[19, 5, 21, 5, 21, 19]]}
    coco = {
        "images": [{"id": 1, "file_name": "a.png"}],
        "categories": [{"id": 1, "name": "peduncle"}],
        "annotations": [ann, {**ann, "id": 8}],
    }
    return _write(tmp_path, "coco.json", json.dumps(coco)), "a.png annotation 8 repeats"


@pytest.mark.parametrize(
    "make", [_repeated_csv_rows, _same_region_other_id, _via_json_twice, _coco_annotation_twice]
)
def test_a_region_listed_twice_for_one_image_is_one_error(tmp_path, make):
    # once (F22): a VIA CSV of repeated rows stored every fruit box and peduncle twice, exit 0
    path, match = make(tmp_path)
    with pytest.raises(LabelError, match=match) as err:
        read_labels(path)
    assert path.name in str(err.value)
    d = _images(tmp_path)
    st = Storage(str(tmp_path / "st"))
    with pytest.raises(LabelError):
        ingest_images(d, path, st, cultivar="ducati", trip="lab")
    assert st.read("frames").num_rows == 0
    record(f"region-listed-twice-{make.__name__.strip('_')}", outcome="error")


def _scaled(shape: dict, k: float) -> dict:
    return {
        **shape,
        "all_points_x": [x * k for x in shape["all_points_x"]],
        "all_points_y": [y * k for y in shape["all_points_y"]],
    }


def test_labels_drawn_on_another_image_size_are_a_problem_for_that_image(tmp_path):
    # once (F4): labels for 1280x720 on 640x360 frames were clipped to the image, 4 boxes of 16
    # left, no problem recorded
    d = _images(tmp_path)  # 50 x 40
    fruit = {"name": "polygon", "all_points_x": [10, 30, 30, 10], "all_points_y": [5, 5, 35, 35]}
    labels = _via_csv(
        tmp_path / "labels.csv",
        [
            ("a.png", _scaled(fruit, 2), {"Type": "fruit"}),  # drawn on a 100 x 80 copy
            ("b.png", {**fruit, "all_points_x": [10, 52, 52, 10]}, {"Type": "fruit"}),  # 2 px out
        ],
    )
    st = Storage(str(tmp_path / "st"))
    s = ingest_images(d, labels, st, cultivar="ducati", trip="lab")
    assert (s.images, s.labelled, s.pepper_boxes, s.errors) == (2, 1, 1, 1)
    frames = _frames(st)
    assert frames["a"] == (False, None) and frames["b"][1] == [
        {"x0": 10, "y0": 5, "x1": 50, "y1": 36}
    ]
    [err] = st.read("ingest_errors").to_pylist()
    assert err["level"] == "labels" and "a.png" in err["file"]
    assert "labels.csv:2" in err["reason"] and "50x40 image" in err["reason"]
    assert "labels made for another image size?" in err["reason"]
    with pytest.raises(RecordingError, match="--strict: 1 problem"):
        ingest_images(
            d, labels, Storage(str(tmp_path / "s2")), cultivar="ducati", trip="lab", strict=True
        )
    assert Storage(str(tmp_path / "s2")).read("frames").num_rows == 0
    record("labels-for-another-image-size", outcome="error")


def test_a_rect_or_circle_outside_the_image_is_a_problem_too(tmp_path):
    for shape in (
        {"name": "rect", "x": 40, "y": 30, "width": 30, "height": 20},  # corner (70, 50)
        {"name": "circle", "cx": 60, "cy": 10, "r": 3},  # centre 10 px right of the image
    ):
        [item] = read_labels(_via_csv(tmp_path / "l.csv", [("a.png", shape, {"Type": "fruit"})]))
        with pytest.raises(LabelError, match=f"{shape['name']} of a.png .* the 50x40 image"):
            rasterise(read_labels(tmp_path / "l.csv")[item], 50, 40)
    # a circle whose outline crosses the border (a fruit cut by the edge) is fine
    shape = {"name": "circle", "cx": 48, "cy": 20, "r": 10}
    labels = read_labels(_via_csv(tmp_path / "l.csv", [("a.png", shape, {"Type": "fruit"})]))
    assert rasterise(labels["a.png"], 50, 40).fruits == 1
    record("region-shapes-outside-the-image", outcome="error")


def test_two_images_with_one_stem_are_not_one_frame(tmp_path):
    # once (F28): a.png and a.jpg (different pictures) were both stored as recording "a",
    # stamp 0: every join on (cultivar, trip, recording, stamp) mixed them up
    d = tmp_path / "images"
    d.mkdir()
    rng = np.random.default_rng(1)
    cv2.imwrite(str(d / "a.png"), rng.integers(0, 256, (40, 50, 3), dtype=np.uint8))
    cv2.imwrite(str(d / "a.jpg"), rng.integers(0, 256, (40, 50, 3), dtype=np.uint8))
    cv2.imwrite(str(d / "b.png"), rng.integers(0, 256, (40, 50, 3), dtype=np.uint8))
    labels = _via(tmp_path, ["a.png", "a.jpg"])
    st = Storage(str(tmp_path / "st"))
    s = ingest_images(d, labels, st, cultivar="ducati", trip="lab")
    rows = st.read("frames", columns=["recording", "colour"]).to_pylist()
    assert sorted(r["recording"] for r in rows) == ["a", "b"]
    assert next(r for r in rows if r["recording"] == "a")["colour"] == (d / "a.jpg").read_bytes()
    assert (s.images, s.labelled, s.errors) == (2, 1, 1)
    [err] = st.read("ingest_errors").to_pylist()
    assert err["file"].endswith("a.png") and "a.jpg" in err["reason"]
    assert "not ingested" in err["reason"]
    with pytest.raises(RecordingError, match="the same name 'a'"):
        ingest_images(
            d, labels, Storage(str(tmp_path / "s2")), cultivar="ducati", trip="lab", strict=True
        )
    assert Storage(str(tmp_path / "s2")).read("frames").num_rows == 0
    record("images-one-stem-two-extensions", outcome="error")


def test_two_images_of_one_name_in_two_unicode_forms_are_one_name(tmp_path):
    """Sweep 20, B1: café.png in NFC and in NFD were both stored; importing the unchanged
    folder again replaced one with the other, its labels gone, the summary saying 2 labelled."""
    import unicodedata

    d = tmp_path / "images"
    d.mkdir()
    rng = np.random.default_rng(2)
    names = [unicodedata.normalize(form, "café") + ".png" for form in ("NFC", "NFD")]
    for name in names:
        cv2.imwrite(str(d / name), rng.integers(0, 256, (40, 50, 3), dtype=np.uint8))
    labels = _via(tmp_path, names[:1])  # both named: one image twice, the whole file refused
    st = Storage(str(tmp_path / "st"))
    s = ingest_images(d, labels, st, cultivar="ducati", trip="lab")
    assert (s.images, s.errors) == (1, 1)  # before: 2 images, 0 errors
    before = st.read("frames", columns=["recording", "colour"]).to_pylist()
    assert len(before) == 1
    ingest_images(d, labels, st, cultivar="ducati", trip="lab")
    assert st.read("frames", columns=["recording", "colour"]).to_pylist() == before
    record("images-one-name-two-unicode-forms", outcome="error")


def test_regions_that_draw_no_pixel_are_not_counted(tmp_path):
    # once (F5): a 1x1 image given a frame's 16 regions counted as "with a peduncle", its mask
    # one pixel of 2 (surely not); regions are now counted when they draw pixels
    d = tmp_path / "images"
    d.mkdir()
    cv2.imwrite(str(d / "one.png"), np.zeros((1, 1, 3), np.uint8))
    cv2.imwrite(str(d / "edge.png"), np.zeros((40, 50, 3), np.uint8))
    in_the_margin = {  # within the edge tolerance, left of the image: no pixel of it
        "name": "polygon",
        "all_points_x": [-2, -1, -1, -2],
        "all_points_y": [5, 5, 19, 19],
    }
    zero_area = {"name": "rect", "x": 10, "y": 10, "width": 0, "height": 5}
    labels = _via_csv(
        tmp_path / "labels.csv",
        [
            ("one.png", PED_POLY, {"Type": "peduncle"}),  # far outside a 1x1 image
            ("edge.png", in_the_margin, {"Type": "peduncle"}),
            ("edge.png", zero_area, {"Type": "fruit"}),
        ],
    )
    st = Storage(str(tmp_path / "st"))
    s = ingest_images(d, labels, st, cultivar="ducati", trip="lab")
    assert (s.with_peduncle, s.peduncle_regions, s.pepper_boxes, s.empty_regions) == (0, 0, 0, 2)
    assert s.errors == 1
    [err] = st.read("ingest_errors").to_pylist()
    assert err["file"].endswith("one.png") and "1x1 image" in err["reason"]
    r = rasterise(read_labels(labels)["edge.png"], 50, 40)
    assert (r.peduncles, r.fruits, r.empty, r.pepper_boxes) == (0, 0, 2, [])
    assert (r.mask == 2).all() and r.fruit is None
    record("regions-that-draw-no-pixel", outcome="ok")


@pytest.mark.parametrize("kind", ["fifo", "directory"])
def test_a_labels_path_that_is_not_a_regular_file_is_refused_before_opening(tmp_path, kind):
    # once (F25): a FIFO as --labels blocked forever, waiting for a writer
    import os
    import signal

    path = tmp_path / "labels.json"
    os.mkfifo(path) if kind == "fifo" else path.mkdir()

    def hung(*_):
        raise TimeoutError(f"read_labels blocked on a {kind}")

    old = signal.signal(signal.SIGALRM, hung)
    signal.alarm(10)
    try:
        with pytest.raises(LabelError, match="not a regular file") as err:
            read_labels(path)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    assert str(path) in str(err.value)
    record(f"labels-path-is-a-{kind}", outcome="error")


def test_a_margin_past_50_px_is_refused(tmp_path, capsys):
    # once (F27): --margin 100000 asked OpenCV for 40 GB (a traceback), 3000 ran for minutes
    from peduncle.cli import main
    from peduncle.config import AnnotationConfig

    for margin in (51, 100_000, -5):
        with pytest.raises(ValueError, match="peduncle_margin_px must be between 0 and 50"):
            AnnotationConfig(peduncle_margin_px=margin)
    assert AnnotationConfig(peduncle_margin_px=50).peduncle_margin_px == 50
    d = _images(tmp_path)
    argv = ["ingest-images", str(d), "--labels", str(_via(tmp_path, ["a.png"])), "--cultivar"]
    st = tmp_path / "st"
    assert main([*argv, "ducati", "--trip", "lab", "--storage", str(st), "--margin", "3000"]) == 2
    assert "between 0 and 50" in capsys.readouterr().err
    assert Storage(str(st)).read("frames").num_rows == 0
    record("margin-past-50-px", outcome="error")


@pytest.mark.parametrize("content", ["nothing", "no-images"])
def test_a_folder_without_images_is_bad_input_as_for_ingest(tmp_path, capsys, content):
    # once: "0 image(s)", a "labels name a.png, which is not in DIR" row per labelled image
    # written to ingest_errors, exit 1, as if images had failed; now as `peduncle ingest` of a
    # folder without recordings: an error naming the folder, exit 2, nothing written
    from peduncle.cli import main

    d = tmp_path / "images"
    d.mkdir()
    if content == "no-images":
        (d / "notes.txt").write_text("photos to follow")
        (d / "sub").mkdir()
    labels = _via(tmp_path, ["a.png"])
    st = Storage(str(tmp_path / "st"))
    with pytest.raises(FileNotFoundError, match="no images in this directory") as err:
        ingest_images(d, labels, st, cultivar="ducati", trip="lab")
    assert str(d) in str(err.value)
    argv = ["ingest-images", str(d), "--labels", str(labels), "--cultivar", "ducati"]
    assert main([*argv, "--trip", "lab", "--storage", st.root]) == 2
    message = capsys.readouterr().err
    assert f"error: {d}: no images in this directory (.png, .jpg" in message
    assert main(["ingest", str(d), "--storage", st.root]) == 2  # the convention followed
    assert "no recordings in this directory" in capsys.readouterr().err
    assert st.read("frames").num_rows == st.read("ingest_errors").num_rows == 0
    record(f"images-folder-with-{content}", outcome="error")


def test_a_date_given_to_ingest_images_is_checked_as_the_option_is(tmp_path):
    # the command line's --date is checked by its parser; the function (a notebook, a flow)
    # once stored any text as the frames' date
    d = _images(tmp_path)
    st = Storage(str(tmp_path / "st"))
    for bad in ("2026-13-45", "yesterday", "2026-3-2"):
        with pytest.raises(ValueError, match=f"date '{bad}' is not a date written YYYY-MM-DD"):
            ingest_images(d, _via(tmp_path, ["a.png"]), st, cultivar="ducati", trip="l", date=bad)
    assert st.read("frames").num_rows == 0
    ingest_images(d, _via(tmp_path, ["a.png"]), st, cultivar="ducati", trip="l", date="2026-05-02")
    assert set(st.read("frames", columns=["date"]).column("date").to_pylist()) == {"2026-05-02"}
    record("images-date-not-a-date", outcome="error")


def test_image_entries_that_are_no_regular_files_are_problems_not_passed_over(tmp_path, capsys):
    """Sweep 6, L7: a FIFO, a dangling link and a directory named like images were dropped by
    ingest-images without a word ("0 error(s)", exit 0), where `ingest` records each."""
    import os

    from peduncle.cli import main
    from tests.colour_images import write_labelled_images

    folder = write_labelled_images(tmp_path / "img", 2)
    os.mkfifo(folder / "pipe.png")  # never opened: it would block for good
    (folder / "batch2").mkdir()  # sweep 6b, M4: images further down were passed over unsaid
    shutil.copy(folder / "im0.png", folder / "batch2" / "im9.png")
    (folder / "gone.png").symlink_to(tmp_path / "nowhere.png")
    (folder / "folder.png").mkdir()
    store = str(tmp_path / "st")
    argv = ["ingest-images", str(folder), "--labels", str(folder / "labels.csv")]
    assert main([*argv, "--cultivar", "c", "--trip", "t", "--storage", store]) == 1
    captured = capsys.readouterr()
    said = " ".join((captured.out + captured.err).split())
    st = Storage(store)
    assert st.read("frames", columns=["recording"]).num_rows == 2  # the others are ingested
    reasons = " ".join(r["reason"] for r in st.read("ingest_errors").to_pylist())
    assert "pipe.png is a special file" in reasons and "gone.png is a dangling" in reasons
    assert "folder.png is a directory" in reasons and "3 error" in said
    assert "images in subfolders are not read (one folder, one labels file): batch2/" in said
    assert "pipe.png is a special file (not a regular file): not read" in said  # 6b, M15
    record("image-entries-no-regular-files", outcome="error")


def test_a_labels_file_of_some_images_keeps_the_others_labels(tmp_path, capsys):
    """Sweep 6b, M1 and M8: re-importing with a labels file naming some images left the others
    stored unlabelled (exit 0); a file whose types sit under another attribute ("type") labelled
    nothing and replaced every stored label, its hint naming the wrong options."""
    from peduncle.cli import main
    from tests.colour_images import write_labelled_images

    folder = write_labelled_images(tmp_path / "img", 4)
    store = str(tmp_path / "st")
    common = ["--cultivar", "c", "--trip", "t", "--storage", store]
    assert (
        main(["ingest-images", str(folder), "--labels", str(folder / "labels.csv"), *common]) == 0
    )
    labelled = lambda: sorted(  # noqa: E731
        r["recording"]
        for r in Storage(store).read("frames", columns=["recording", "labels"]).to_pylist()
        if r["labels"] is not None
    )
    assert labelled() == ["im0", "im1", "im2", "im3"]
    lines = (folder / "labels.csv").read_text().splitlines(keepends=True)
    part = tmp_path / "part.csv"
    part.write_text("".join(line for line in lines if not line.startswith(("im2", "im3"))))
    capsys.readouterr()
    assert main(["ingest-images", str(folder), "--labels", str(part), *common]) == 0
    said = " ".join(capsys.readouterr().err.split())
    assert "kept the stored labels of 2 image(s) the labels file does not name (im2; im3)" in said
    assert labelled() == ["im0", "im1", "im2", "im3"]  # before: im0, im1
    lower = tmp_path / "lower.csv"
    lower.write_text((folder / "labels.csv").read_text().replace('""Type""', '""type""'))
    assert main(["ingest-images", str(folder), "--labels", str(lower), *common]) == 2
    said = " ".join(capsys.readouterr().err.split())
    assert "none of its 8 region(s) is of a type meaning fruit or peduncle" in said
    assert "--type-attribute" in said and labelled() == ["im0", "im1", "im2", "im3"]
    record("labels-file-of-some-images", outcome="ok")
    record("labels-file-of-no-usable-type", outcome="error")


def test_a_labels_file_naming_an_image_in_another_unicode_form_labels_it(tmp_path):
    """Sweep 21, C3: labels written on macOS name café.png in NFD, the folder holds it in NFC:
    "labels name café.png, which is not in the folder", the image stored unlabelled."""
    import unicodedata

    d = tmp_path / "images"
    d.mkdir()
    name = unicodedata.normalize("NFC", "café") + ".png"
    cv2.imwrite(str(d / name), np.random.default_rng(3).integers(0, 256, (40, 50, 3), np.uint8))
    labels = _via(tmp_path, [unicodedata.normalize("NFD", name)])
    st = Storage(str(tmp_path / "st"))
    s = ingest_images(d, labels, st, cultivar="ducati", trip="lab")
    assert (s.images, s.labelled, s.errors, s.missing_images) == (1, 1, 0, [])
