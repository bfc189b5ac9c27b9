import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from peduncle.annotations import LabelError, LabelMapping, rasterise, read_labels
from peduncle.cli import main
from peduncle.config import AnnotationConfig
from peduncle.ingest.images import ingest_images
from peduncle.recording.reader import RecordingError
from peduncle.roi import Box
from peduncle.storage import Storage

REAL = Path(__file__).resolve().parents[2] / "shared" / "real-greenhouse"


def _via_csv(path: Path, rows: list[tuple[str, dict | None, dict | None]]) -> Path:
    counts = {}
    for name, _, _ in rows:
        counts[name] = counts.get(name, 0) + 1
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "filename",
                "file_size",
                "file_attributes",
                "region_count",
                "region_id",
                "region_shape_attributes",
                "region_attributes",
            ]
        )
        ids = {}
        for name, shape, attrs in rows:
            rid = ids[name] = ids.get(name, -1) + 1
            w.writerow(
                [
                    name,
                    1,
                    "{}",
                    counts[name] if shape else 0,
                    rid if shape else 0,
                    json.dumps(shape) if shape else "{}",
                    json.dumps(attrs or {}),
                ]
            )
    return path


FRUIT_POLY = {"name": "polygon", "all_points_x": [10, 30, 30, 10], "all_points_y": [20, 20, 40, 40]}
PED_POLY = {"name": "polygon", "all_points_x": [19, 21, 21, 19], "all_points_y": [5, 5, 19, 19]}


def test_via_csv_polygons_to_mask_and_boxes(tmp_path):
    path = _via_csv(
        tmp_path / "l.csv",
        [
            ("a.png", FRUIT_POLY, {"Type": "fruit", "Color": "red"}),
            ("a.png", PED_POLY, {"Type": "peduncle"}),
            ("a.png", {"name": "rect", "x": 40, "y": 5, "width": 5, "height": 5}, {"Type": "leaf"}),
            ("b.png", None, None),
        ],
    )
    labels = read_labels(path)
    assert set(labels) == {"a.png", "b.png"} and labels["b.png"].regions == []
    r = rasterise(labels["a.png"], 50, 50, margin_px=2)
    assert r.pepper_boxes == [Box(10, 20, 31, 41)] and r.peduncles == 1 and r.fruits == 1
    assert r.ignored == {"leaf": 1}
    m = r.mask
    assert m[10, 20] == 1  # inside the peduncle
    assert m[10, 23] == 0  # in the unlabelled ring (2 px)
    assert m[10, 30] == 2 and m[30, 20] == 2  # far from it, fruit included: surely not
    assert set(np.unique(m)) == {0, 1, 2}
    assert rasterise(labels["b.png"], 50, 50).mask is None


def test_types_mapped_by_option_and_attribute(tmp_path):
    path = _via_csv(
        tmp_path / "l.csv",
        [
            ("a.png", FRUIT_POLY, {"class": "Capsicum"}),
            ("a.png", PED_POLY, {"class": "Stalk"}),
        ],
    )
    mapping = LabelMapping(
        fruit=("capsicum",), peduncle=("stalk", "peduncle"), type_attribute="class"
    )
    r = rasterise(read_labels(path, mapping)["a.png"], 50, 50, mapping)
    assert r.fruits == 1 and r.peduncles == 1
    # defaults: nothing maps, so the file labels nothing: refused, naming the attribute (sweep
    # 6b, M8: it once replaced every stored label with nothing, its hint the wrong options)
    with pytest.raises(LabelError, match="2 region.s. have no 'Type' attribute.*--type-attribute"):
        read_labels(path)


def test_a_type_named_both_fruit_and_peduncle_is_refused(tmp_path, capsys):
    """Sweep 26, H3: `--peduncle peduncle,fruit` counted the fruit regions as fruit, unsaid."""
    from peduncle.cli import main

    with pytest.raises(
        ValueError, match="region type.s. fruit named both as fruit and as peduncle"
    ):
        LabelMapping(peduncle=("peduncle", " Fruit"))
    argv = [
        "ingest-images",
        str(tmp_path),
        "--labels",
        str(tmp_path / "l.csv"),
        "--peduncle",
        "peduncle,fruit",
    ]
    assert (
        main([*argv, "--cultivar", "ducati", "--trip", "t", "--storage", str(tmp_path / "st")]) == 2
    )
    assert "named both as fruit and as peduncle" in capsys.readouterr().err
    assert not (tmp_path / "st").exists()


def test_coco_polygons_and_uncompressed_rle(tmp_path):
    rle_mask = np.zeros((50, 60), np.uint8)
    rle_mask[5:15, 40:44] = 1
    flat = rle_mask.T.reshape(-1)  # COCO runs go down the columns
    counts, value, run = [], 0, 0
    for v in flat:
        if v != value:
            counts.append(run)
            value, run = v, 0
        run += 1
    counts.append(run)
    coco = {
        "images": [{"id": 1, "file_name": "a.png", "width": 60, "height": 50}],
        "categories": [{"id": 1, "name": "fruit"}, {"id": 2, "name": "peduncle"}],
        "annotations": [
            {
                "id": 1,
                "image_id": 1,
                "category_id": 1,
                "segmentation": [[10, 20, 30, 20, 30, 40, 10, 40]],
            },
            {
                "id": 2,
                "image_id": 1,
                "category_id": 2,
                "segmentation": {"counts": counts, "size": [50, 60]},
            },
        ],
    }
    path = tmp_path / "coco.json"
    path.write_text(json.dumps(coco))
    labels = read_labels(path)
    r = rasterise(labels["a.png"], 60, 50, margin_px=0)
    assert r.pepper_boxes == [Box(10, 20, 31, 41)]
    assert np.array_equal(r.mask == 1, rle_mask.astype(bool))
    coco["annotations"][1]["segmentation"] = {"counts": "abc", "size": [50, 60]}
    path.write_text(json.dumps(coco))
    with pytest.raises(LabelError, match="compressed RLE"):
        read_labels(path)


def test_via_json_and_bad_files(tmp_path):
    via = {
        "a.png123": {
            "filename": "a.png",
            "size": 123,
            "regions": [{"shape_attributes": PED_POLY, "region_attributes": {"Type": "peduncle"}}],
        }
    }
    (tmp_path / "via.json").write_text(json.dumps({"_via_img_metadata": via}))
    assert rasterise(read_labels(tmp_path / "via.json")["a.png"], 50, 50).peduncles == 1
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(LabelError, match="bad.json"):
        read_labels(tmp_path / "bad.json")
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
    with pytest.raises(LabelError, match="not a VIA CSV export"):
        read_labels(tmp_path / "bad.csv")
    path = _via_csv(
        tmp_path / "two.csv",
        [("a.png", {"name": "polygon", "all_points_x": [1, 2], "all_points_y": [1, 2]}, {})],
    )
    with pytest.raises(LabelError, match=r"two.csv:2: polygon has 2 point"):
        read_labels(path)


def _images(tmp_path: Path) -> Path:
    d = tmp_path / "images"
    d.mkdir()
    rng = np.random.default_rng(0)
    for name in ("a.png", "b.jpg", "c.png"):
        cv2.imwrite(str(d / name), rng.integers(0, 256, (50, 60, 3), dtype=np.uint8))
    (d / "notes.txt").write_text("not an image")
    return d


def test_ingest_images_end_to_end_and_idempotent(tmp_path):
    d = _images(tmp_path)
    labels = _via_csv(
        tmp_path / "l.csv",
        [
            ("a.png", FRUIT_POLY, {"Type": "fruit"}),
            ("a.png", PED_POLY, {"Type": "peduncle"}),
            ("b.jpg", FRUIT_POLY, {"Type": "fruit"}),
            ("gone.png", FRUIT_POLY, {"Type": "fruit"}),
        ],
    )
    st = Storage(str(tmp_path / "st"))
    s = ingest_images(
        d,
        labels,
        st,
        cultivar="ducati",
        trip="lab",
        site="giru",
        annotation=AnnotationConfig(peduncle_margin_px=1),
    )
    assert (s.images, s.labelled, s.with_peduncle, s.unlabelled) == (3, 2, 1, 1)
    assert s.missing_images == ["gone.png"] and s.errors == 1
    first = st.read("frames")
    rows = {r["recording"]: r for r in first.to_pylist()}
    a, b, c = rows["a"], rows["b"], rows["c"]
    assert a["colour"] == (d / "a.png").read_bytes() and a["colour_format"] == "png"
    assert b["colour_format"] == "jpeg" and b["depth"] is None and b["fx"] is None
    assert a["pepper_boxes"] == [{"x0": 10, "y0": 20, "x1": 31, "y1": 41}]
    mask = cv2.imdecode(np.frombuffer(a["labels"], np.uint8), cv2.IMREAD_UNCHANGED)
    assert mask.shape == (50, 60) and mask[10, 20] == 1
    assert c["labels"] is None and c["pepper_boxes"] is None
    assert (a["cultivar"], a["trip"], a["site"], a["source"]) == ("ducati", "lab", "giru", "images")
    errs = st.read("ingest_errors").to_pylist()
    assert len(errs) == 1 and "gone.png" in errs[0]["reason"]
    ingest_images(
        d,
        labels,
        st,
        cultivar="ducati",
        trip="lab",
        site="giru",
        annotation=AnnotationConfig(peduncle_margin_px=1),
    )
    assert st.read("frames").equals(first)
    with pytest.raises(RecordingError, match="--strict: 1 problem"):
        ingest_images(
            d, labels, Storage(str(tmp_path / "s2")), cultivar="ducati", trip="lab", strict=True
        )
    assert Storage(str(tmp_path / "s2")).read("frames").num_rows == 0


def test_ingest_images_command_exits_1_when_some_images_failed(tmp_path, capsys):
    d = _images(tmp_path)
    labels = _via_csv(tmp_path / "l.csv", [("gone.png", FRUIT_POLY, {"Type": "fruit"})])
    argv = ["ingest-images", str(d), "--labels", str(labels), "--cultivar", "ducati"]
    assert main([*argv, "--trip", "lab", "--storage", str(tmp_path / "st"), "--json"]) == 1
    summary = json.loads(capsys.readouterr().out)
    assert summary["errors"] == 1 and summary["missing_images"] == ["gone.png"]


@pytest.mark.skipif(not (REAL / "labels_via.csv").exists(), reason="no ../shared/real-greenhouse")
def test_real_greenhouse_frames(tmp_path):
    store = str(tmp_path / "st")
    rc = main(
        [
            "ingest-images",
            str(REAL / "images"),
            "--labels",
            str(REAL / "labels_via.csv"),
            "--cultivar",
            "unknown",
            "--trip",
            "real-2021",
            "--storage",
            store,
        ]
    )
    assert rc == 0
    t = Storage(store).read("frames")
    rows = {r["recording"]: r for r in t.to_pylist()}
    assert len(rows) == 2
    many = rows["_Color_1607626281598.86962890625000"]
    one = rows["png_Color_1607625827470.89404296875000"]
    assert (many["width"], many["height"]) == (1280, 720)
    assert len(many["pepper_boxes"]) == 14 and len(one["pepper_boxes"]) == 2
    m = cv2.imdecode(np.frombuffer(many["labels"], np.uint8), cv2.IMREAD_UNCHANGED)
    counts = np.bincount(m.ravel(), minlength=3)
    assert counts[1] > 500 and counts[0] > 0 and counts[2] > 0.9 * m.size
    m1 = cv2.imdecode(np.frombuffer(one["labels"], np.uint8), cv2.IMREAD_UNCHANGED)
    assert (m1 == 2).all()  # a fruit with no visible peduncle: nothing positive


@pytest.mark.parametrize("file_name", ["images/a.png", "../../a.png", "C:\\labelling\\a.png"])
def test_a_label_file_name_with_a_folder_finds_its_image(tmp_path, file_name):
    d = _images(tmp_path)
    coco = {
        "images": [{"id": 1, "file_name": file_name, "width": 60, "height": 50}],
        "categories": [{"id": 1, "name": "fruit"}, {"id": 2, "name": "peduncle"}],
        "annotations": [
            {"id": 1, "image_id": 1, "category_id": 1, "segmentation": [[10, 20, 30, 20, 30, 40]]},
            {"id": 2, "image_id": 1, "category_id": 2, "segmentation": [[19, 5, 21, 5, 21, 19]]},
        ],
    }
    (tmp_path / "coco.json").write_text(json.dumps(coco))
    st = Storage(str(tmp_path / "st"))
    s = ingest_images(d, tmp_path / "coco.json", st, cultivar="ducati", trip="lab")
    assert (s.labelled, s.with_peduncle, s.errors, s.missing_images) == (1, 1, 0, [])


def test_two_labelled_images_with_one_file_name_are_refused(tmp_path):
    d = _images(tmp_path)
    labels = _via_csv(
        tmp_path / "l.csv",
        [
            ("day1/a.png", FRUIT_POLY, {"Type": "fruit"}),
            ("day2/a.png", FRUIT_POLY, {"Type": "fruit"}),
        ],
    )
    with pytest.raises(LabelError, match="two labelled images are named a.png"):
        ingest_images(d, labels, Storage(str(tmp_path / "st")), cultivar="ducati", trip="lab")


@pytest.mark.parametrize(
    "shape, problem",
    [
        (
            {"name": "polygon", "all_points_x": [1e300, 2, "Infinity"], "all_points_y": [1, 2, 3]},
            "finite",
        ),
        ({"name": "polygon", "all_points_x": [1, 2, 3], "all_points_y": [1, "NaN", 3]}, "finite"),
        ({"name": "circle", "cx": 5, "cy": 5, "r": -5}, "r must be >= 0"),
        ({"name": "ellipse", "cx": 5, "cy": 5, "rx": 1e12, "ry": 2}, "finite"),
        ({"name": "rect", "x": 1, "width": 2, "height": 2}, "bad region geometry"),
        (
            {"name": "polygon", "all_points_x": ["a", "b", "c"], "all_points_y": [1, 2, 3]},
            "bad region",
        ),
    ],
)
def test_broken_region_geometry_is_a_label_error_naming_the_row(tmp_path, shape, problem):
    labels = _via_csv(tmp_path / "l.csv", [("a.png", shape, {"Type": "peduncle"})])
    with pytest.raises(LabelError, match=problem) as exc:
        read_labels(labels)
    assert "l.csv" in str(exc.value)


def test_one_object_of_several_polygons_and_repeated_ids_or_records(tmp_path):
    """Sweep 6b: M12, a COCO fruit drawn as two polygons (a leaf across it) became two fruit
    with two pepper boxes; M3, a category id listed twice took the last name (every fruit a
    peduncle); M2, one file name under two VIA JSON records merged both records' regions."""
    coco = {
        "images": [{"id": 1, "file_name": "a.png", "width": 60, "height": 50}],
        "categories": [{"id": 1, "name": "fruit"}],
        "annotations": [
            {
                "id": 1,
                "image_id": 1,
                "category_id": 1,
                "segmentation": [
                    [10, 10, 30, 10, 30, 20, 10, 20],
                    [10, 24, 30, 24, 30, 40, 10, 40],
                ],
            }
        ],
    }
    path = tmp_path / "coco.json"
    path.write_text(json.dumps(coco))
    r = rasterise(read_labels(path)["a.png"], 60, 50, margin_px=0)
    assert (r.fruits, r.pepper_boxes) == (1, [Box(10, 10, 31, 41)])  # before: 2 fruit, 2 boxes
    assert r.fruit[22, 20] == 0 and r.fruit[15, 20] and r.fruit[30, 20]  # the leaf stays out
    coco["categories"] = [{"id": 1, "name": "fruit"}, {"id": 1, "name": "peduncle"}]
    path.write_text(json.dumps(coco))
    with pytest.raises(LabelError, match="category id 1 is listed twice"):
        read_labels(path)
    record = {
        "filename": "a.png",
        "regions": [{"shape_attributes": PED_POLY, "region_attributes": {"Type": "peduncle"}}],
    }
    (tmp_path / "via.json").write_text(json.dumps({"a.png1": record, "a.png2": record}))
    with pytest.raises(LabelError, match="a.png has two records .'a.png1' and 'a.png2'."):
        read_labels(tmp_path / "via.json")


def test_a_polyline_is_a_line_along_the_peduncle_not_a_filled_polygon(tmp_path):
    """Sweep 6b, M13: a VIA polyline (clicked along a thin peduncle) was filled as the polygon
    its clicks close (298 pixels of leaf for a 46 px line); one of 2 points failed the file."""
    line = {"name": "polyline", "all_points_x": [30, 50, 52], "all_points_y": [20, 22, 48]}
    two = {"name": "polyline", "all_points_x": [10, 10], "all_points_y": [5, 30]}
    path = _via_csv(
        tmp_path / "l.csv",
        [("a.png", line, {"Type": "peduncle"}), ("a.png", two, {"Type": "peduncle"})],
    )
    r = rasterise(read_labels(path)["a.png"], 60, 60, margin_px=0)
    assert r.peduncles == 2
    pixels = int((r.mask == 1).sum())
    assert 60 * 3 < pixels < 80 * 3 + 60  # two lines, about 46 + 25 px long and 3 px wide
    assert r.mask[30, 40] != 1  # inside the triangle the clicks would close: not peduncle


def test_coco_peduncles_under_an_unmapped_category_are_refused(tmp_path, capsys):
    """Sweep 11, finding 2: categories `fruit` and `peduncles` (plural) once stored every image
    as labelled, the real peduncle as 2 ("surely not peduncle"), exit 0; only a count of
    ignored region types hinted at it. No region maps to peduncle while a type maps to
    nothing: refused, naming the file, the unmapped type and the accepted names."""
    d = _images(tmp_path)
    coco = {
        "images": [{"id": 1, "file_name": "a.png", "width": 60, "height": 50}],
        "categories": [{"id": 1, "name": "fruit"}, {"id": 2, "name": "peduncles"}],
        "annotations": [
            {"id": 1, "image_id": 1, "category_id": 1, "segmentation": [[10, 20, 30, 20, 30, 40]]},
            {"id": 2, "image_id": 1, "category_id": 2, "segmentation": [[19, 5, 21, 5, 21, 19]]},
        ],
    }
    path = tmp_path / "coco.json"
    path.write_text(json.dumps(coco))
    with pytest.raises(LabelError, match=r"coco\.json.*accepted: 'peduncle'.*'peduncles' \(1\)"):
        read_labels(path)
    st = tmp_path / "st"
    argv = ["ingest-images", str(d), "--labels", str(path), "--cultivar", "ducati", "--trip", "lab"]
    assert main([*argv, "--storage", str(st)]) != 0
    assert "'peduncles'" in capsys.readouterr().err
    assert not Storage(str(st)).part_files("frames")
    # named, it is read as the peduncle
    plural = LabelMapping(peduncle=("peduncles",))
    r = rasterise(read_labels(path, plural)["a.png"], 60, 50, plural)
    assert r.peduncles == 1 and r.fruits == 1
    # a file of fruit only (images without a peduncle in view) is still read
    coco["annotations"] = coco["annotations"][:1]
    coco["categories"] = coco["categories"][:1]
    path.write_text(json.dumps(coco))
    assert read_labels(path)["a.png"].regions[0].label == "fruit"


def test_regions_without_area_draw_nothing_and_are_said(tmp_path, capsys):
    """Sweep 11: a degenerate polygon (one point, three times) became a 1 px peduncle; a fruit
    rectangle of no width was dropped with no word."""
    d = _images(tmp_path)
    dot = {"name": "polygon", "all_points_x": [40, 40, 40], "all_points_y": [30, 30, 30]}
    line = {"name": "polygon", "all_points_x": [10, 20, 30], "all_points_y": [10, 20, 30]}
    flat = {"name": "rect", "x": 5, "y": 5, "width": 0, "height": 20}
    fruit = {"name": "rect", "x": 10, "y": 10, "width": 20, "height": 20}
    path = _via_csv(
        tmp_path / "v.csv",
        [
            ("a.png", dot, {"Type": "peduncle"}),
            ("a.png", line, {"Type": "peduncle"}),
            ("a.png", flat, {"Type": "fruit"}),
            ("a.png", fruit, {"Type": "fruit"}),
        ],
    )
    r = rasterise(read_labels(path)["a.png"], 60, 50, margin_px=0)
    assert (r.peduncles, r.fruits, r.empty) == (0, 1, 3) and not (r.mask == 1).any()
    argv = ["ingest-images", str(d), "--labels", str(path), "--cultivar", "ducati", "--trip", "lab"]
    assert main([*argv, "--storage", str(tmp_path / "st")]) == 0
    said = " ".join(capsys.readouterr().err.split())
    assert "3 fruit or peduncle region(s) draw no pixel of their image" in said
