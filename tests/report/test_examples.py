"""Example frames (`peduncle.report.examples`): picked without randomness, drawn as PNGs."""

from __future__ import annotations

import base64

import cv2
import numpy as np
import pytest

from peduncle.report import ReportError
from peduncle.report.examples import EXAMPLE_HEIGHT_PX, draw_example, pick_examples

from .factory import png


def test_pick_examples_mixes_successes_and_failures():
    keys = [("rec", i, 0) for i in range(6)]
    success = {k: k[1] % 2 == 0 for k in keys}
    chosen = pick_examples(keys, success, 3)
    assert len(chosen) == 3 and chosen == sorted(chosen)
    assert sorted(success[k] for k in chosen) == [False, True, True]
    assert pick_examples(keys, success, 3) == chosen  # no randomness
    assert pick_examples(keys, {}, 2) == [("rec", 1, 0), ("rec", 4, 0)]  # none known to succeed
    assert pick_examples(keys, success, 0) == []
    assert len(pick_examples(keys, success, 10)) == 6


def _roi(colour: bytes) -> dict:
    return {
        "recording": "r0",
        "colour_crop": colour,
        "labels_crop": None,
        "roi_box": {"x0": 0, "y0": 0, "x1": 24, "y1": 30},
        "fx": None,
        "fy": None,
        "cx": None,
        "cy": None,
    }


def test_draw_example():
    det = {"point_stage": None, "pose_position": None, "pose_axis": None}
    det |= {"heuristic_position": None, "heuristic_axis": None}
    uri = draw_example(_roi(png(np.zeros((30, 24, 3), np.uint8))), None, det)
    img = cv2.imdecode(np.frombuffer(base64.b64decode(uri.split(",", 1)[1]), np.uint8), 1)
    assert img.shape == (EXAMPLE_HEIGHT_PX, 192, 3)
    with pytest.raises(ReportError, match="colour crop of r0 does not decode"):
        draw_example(_roi(b"not a png"), None, det)
