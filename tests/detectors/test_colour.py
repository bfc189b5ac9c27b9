"""The colour-only baseline: trained on the peduncle labels, scoring as the naive Bayes it is."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from peduncle import build as B
from peduncle import detectors
from peduncle import train as T
from peduncle.codecs import decode_colour, decode_png
from peduncle.config import PipelineConfig
from peduncle.detectors.colour import labelled_pixels
from peduncle.detectors.common import ModelLoadError
from peduncle.ingest.recordings import IngestOptions, ingest_paths
from peduncle.storage import Storage
from peduncle.training_data import TrainError, TrainRequest


@pytest.fixture(scope="module")
def built(sim_trip, tmp_path_factory):
    storage = Storage(tmp_path_factory.mktemp("colour-storage"))
    ingest_paths(
        [sim_trip / "recordings"], storage, IngestOptions(annotations=str(sim_trip / "annotations"))
    )
    B.build(storage, fruit_labels=sim_trip / "ground_truth")
    return storage


def test_trains_on_labelled_pixels_and_scores_as_naive_bayes(built):
    cfg = PipelineConfig()
    r = T.train("colour-only", built, cfg)
    assert r.name == "colour-only-all" and r.items == "pixels"
    rows = built.read("rois").to_pylist()
    annotated = [x for x in rows if x["labels_crop"] is not None and x["split"] == "train"]
    hsv, labels = labelled_pixels(built, annotated)
    assert r.train_items == len(labels) == int(np.isin(labels, (1, 2)).sum()) > 0
    det = detectors.load(built, r.ref)
    # reference: the posterior from the stored histograms, HSV by OpenCV directly
    roi = next(x for x in annotated if 1 in decode_png(x["labels_crop"], np.uint8, "l"))
    rgb = decode_colour(roi["colour_crop"])
    h, s, v = cv2.split(cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV_FULL))
    m = det.model
    logit = m.log_prior_ratio + m.log_ratio[0][h] + m.log_ratio[1][s] + m.log_ratio[2][v]
    expected = 1.0 / (1.0 + np.exp(-logit.astype(np.float64)))
    (scores,) = det.score_crops([rgb])
    assert scores.shape == rgb.shape[:2] and np.allclose(scores, expected, atol=1e-6)
    # it learned the labels: peduncle pixels score higher than the negative region
    lab = decode_png(roi["labels_crop"], np.uint8, "l")
    assert scores[lab == 1].mean() > scores[lab == 2].mean()


def test_points_take_their_pixels_scores(built):
    T.train("colour-only", built, PipelineConfig())
    det = detectors.load(built, "colour-only-all")
    rec = built.read("rois", columns=["recording_sha256"]).column(0)[0].as_py()
    rois = [r for r in built.read("rois").to_pylist() if r["recording_sha256"] == rec]
    points = {
        (p["stamp_ns"], p["pepper_index"]): p
        for p in built.read("points").to_pylist()
        if p["recording_sha256"] == rec
    }
    scores = det.score(rois, points)
    for r in rois:
        key = (r["stamp_ns"], r["pepper_index"])
        (pixel_map,) = det.score_crops([decode_colour(r["colour_crop"])])
        p = points[key]
        rows = np.asarray(p["pixel_row"]) - r["roi_box"]["y0"]
        cols = np.asarray(p["pixel_col"]) - r["roi_box"]["x0"]
        assert np.array_equal(scores.points[key], pixel_map[rows, cols])


def test_errors_are_clear(built, tmp_path):
    with pytest.raises(TrainError, match="cultivar 'habanero'"):
        T.train("colour-only", built, PipelineConfig(), TrainRequest(cultivar="habanero"))
    r = T.train("colour-only", built, PipelineConfig())
    (Path(r.path) / "weights.npz").write_bytes(b"not a zip")
    with pytest.raises(ModelLoadError, match=r.path):
        detectors.load(built, r.ref)
