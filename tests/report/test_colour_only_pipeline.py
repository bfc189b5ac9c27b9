"""A colour-only trip through the real pipeline, on tiny synthetic images: ingest-images, build
(RoIs from the fruit polygons, the pepper model trained on them), train MiniInception, detect,
evaluate, report. The page says what cannot be measured without depth, shows no filter or pose
tables of zeros, and ``summary.json`` carries the pixel F1 with its interval."""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
from mcap.reader import make_reader

from peduncle.build import build
from peduncle.config import PipelineConfig
from peduncle.detect import detect
from peduncle.evaluation import evaluate
from peduncle.export import export_trip
from peduncle.ingest.images import ingest_images
from peduncle.report import write_reports
from peduncle.storage import Storage
from peduncle.train import train

HEADER = "filename,file_size,file_attributes,region_count,region_id,region_shape_attributes,"
HEADER += "region_attributes\n"
TRIPS = (("img-train", "train", 3), ("img-val", "validation", 1), ("img-test", "test", 2))


def _quoted(value: dict) -> str:
    return '"' + json.dumps(value).replace('"', '""') + '"'


def _region(name: str, index: int, xs: list[int], ys: list[int], kind: str) -> str:
    shape = {"name": "polygon", "all_points_x": xs, "all_points_y": ys}
    return f"{name},1,{{}},2,{index},{_quoted(shape)},{_quoted({'Type': kind})}\n"


def _images(folder: Path, n: int, seed: int) -> Path:
    """n leafy-green 96x128 images, each with a red square fruit and a thin dark-green peduncle
    above it, both outlined in a VIA CSV."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True)
    rows = [HEADER]
    for i in range(n):
        img = np.full((96, 128, 3), (40, 140, 50), np.float64) + rng.normal(0, 10, (96, 128, 3))
        img = np.clip(img, 0, 255).astype(np.uint8)
        x0, y0 = 30 + 12 * i, 40
        img[y0 : y0 + 40, x0 : x0 + 40] = (30, 30, 200)  # BGR red fruit
        img[18:y0, x0 + 18 : x0 + 22] = (20, 70, 20)  # its peduncle, darker green
        name = f"{folder.name}-{i}.png"
        cv2.imwrite(str(folder / name), img)
        fruit = ([x0, x0 + 39, x0 + 39, x0], [y0, y0, y0 + 39, y0 + 39])
        rows.append(_region(name, 0, *fruit, "fruit"))
        stalk = ([x0 + 18, x0 + 21, x0 + 21, x0 + 18], [18, 18, y0 - 1, y0 - 1])
        rows.append(_region(name, 1, *stalk, "peduncle"))
    (folder / "labels.csv").write_text("".join(rows))
    return folder


def _section(html: str, name: str) -> str:
    start = html.index(f'<section id="{name}"')
    return html[start : html.index("</section>", start)]


def test_colour_only_trip_end_to_end(tmp_path):
    storage = Storage(tmp_path / "storage")
    cfg = PipelineConfig.load(None, ["miniinception.epochs=1"])
    for i, (trip, _, n) in enumerate(TRIPS):
        images = _images(tmp_path / trip, n, seed=i)
        ingest_images(images, images / "labels.csv", storage, cultivar="greenhouse", trip=trip)
    for trip, split, n in TRIPS:
        built = build(storage, cfg, trip=trip, forced_split=split)
        assert built.rois == n and built.rois_with_points == 0 and not built.errors
    train("miniinception", storage, cfg)
    assert not detect(storage, "miniinception-all", cfg).errors
    evaluate(storage, cfg)
    paths = write_reports(storage, cfg, "img-test")

    summary = json.loads(Path(paths.summary_json).read_text())
    page = summary["cultivars"]["all"]
    assert page["depth"]["kind"] == "colour-only" and page["depth"]["rois_without_depth"] == 2
    m = page["models"]["miniinception-all"]
    lo, hi = m["f1_pixel_ci95"]
    assert 0.0 < m["f1_pixel"] and lo <= m["f1_pixel"] <= hi
    assert m["pixel_rois"] == 2 and m["point_rois"] == 0
    assert m["f1_raw"] is m["f1_filtered"] is m["cut_success"] is None

    html = Path(paths.html[-1]).read_text()
    assert "Colour-only: what cannot be measured without depth" in _section(html, "colour-only")
    for name in ("filter", "poses"):  # one line each, no table of zeros
        assert "<table>" not in _section(html, name)
    assert "points scored" not in html and "0.000 [0.000, 0.000]" not in html
    assert re.search(r"<td>\d\.\d{3} \[\d\.\d{3}, \d\.\d{3}\]</td>", _section(html, "estimates"))
    assert "Pixel-wise precision-recall curves" in _section(html, "pr")
    # the index and the trend pages take the trip too
    index = Path(paths.index).read_text()
    assert "img-test" in index and "yes (colour-only)" in index
    trend = Path(paths.trends[-1]).read_text()
    assert "pixel F1 (colour-only RoIs)" in trend and "<th>F1 filtered</th>" not in trend
    # N7: the Foxglove export of an image trip logged every image at time 0 (all at once)
    where, n = export_trip(storage, "img-test", "miniinception-all")
    with open(where, "rb") as fh:
        times = [
            m.log_time
            for _, _, m in make_reader(fh).iter_messages(topics=["/camera/color/compressed"])
        ]
    assert n == 2 and times == [0, 1_000_000_000]
