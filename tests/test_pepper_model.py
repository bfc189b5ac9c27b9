"""The pepper model trained from a user's own fruit polygons (ingest-images), not only from the
simulator's truth."""

import numpy as np
import pytest

from peduncle import artefacts
from peduncle import build as B
from peduncle.codecs import decode_png
from peduncle.ingest.images import ingest_images
from peduncle.pepper_model import PEPPER_MODEL, load_pepper_model
from peduncle.storage import Storage

from .colour_images import write_labelled_images


def test_build_trains_the_pepper_model_on_the_images_own_fruit_polygons(tmp_path):
    images = write_labelled_images(tmp_path / "img", 4)
    storage = Storage(tmp_path / "st")
    ingest_images(images, images / "labels.csv", storage, cultivar="greenhouse", trip="t1")
    frames = storage.read("frames").to_pylist()
    fruit = decode_png(frames[0]["fruit"], np.uint8, "fruit")
    assert fruit.shape == (96, 128) and fruit.sum() == 40 * 40 and set(np.unique(fruit)) == {0, 1}

    summary = B.build(storage)  # no --fruit-labels, no simulated trip
    assert summary.rois == 4 and not summary.errors
    model, version = load_pepper_model(storage)
    manifest = artefacts.read_manifest(storage, artefacts.resolve(storage, PEPPER_MODEL, version))
    assert manifest["trained_on"]["fruit_labels"] is None
    assert manifest["trained_on"]["frames"] + manifest["held_out"]["frames"] == 4
    assert manifest["held_out"]["frames"] >= 1 and manifest["held_out"]["recall"] > 0.9
    red, green = np.array([[0, 255, 200]], np.float32), np.array([[60, 180, 140]], np.float32)
    assert model.log_odds_hsv(red) > model.threshold > model.log_odds_hsv(green)

    # the same image bytes with other labels: another pepper model version (not a collision)
    write_labelled_images(tmp_path / "img", 4, shift=5)
    ingest_images(images, images / "labels.csv", storage, cultivar="greenhouse", trip="t1")
    B.build(storage, retrain_pepper=True)
    assert load_pepper_model(storage)[1] != version


def test_without_any_fruit_labels_build_says_how_to_get_a_pepper_model(tmp_path):
    images = write_labelled_images(
        tmp_path / "img", 1, fruit_kind="leaf"
    )  # no region maps to fruit
    storage = Storage(tmp_path / "st")
    ingest_images(images, images / "labels.csv", storage, cultivar="greenhouse", trip="t1")
    assert storage.read("frames").column("fruit").to_pylist() == [None]
    with pytest.raises(B.BuildError, match="ingest labelled images with fruit regions"):
        B.build(storage)


def test_fruit_polygons_corrected_after_training_are_said(tmp_path):
    """Sweep 6b, M10: a pepper model trained on wrong fruit polygons stayed after they were
    corrected: build said "up to date", `models` listed no change for pepper-hsv."""
    from peduncle import build as B
    from peduncle import catalog
    from peduncle.config import PipelineConfig
    from peduncle.ingest.images import ingest_images
    from peduncle.storage import Storage

    from .colour_images import write_labelled_images

    storage, cfg = Storage(tmp_path / "s"), PipelineConfig()
    wrong = write_labelled_images(tmp_path / "wrong", 4, shift=20)
    ingest_images(wrong, wrong / "labels.csv", storage, cultivar="c", trip="t")
    assert not B.build(storage, cfg).warnings
    right = write_labelled_images(tmp_path / "right", 4)  # the same bytes, the fruit where it is
    ingest_images(right, right / "labels.csv", storage, cultivar="c", trip="t")
    warnings = " ".join(B.build(storage, cfg).warnings)
    (pepper,) = [m for m in catalog.models(storage) if m.name == "pepper-hsv"]
    changed = pepper.versions[-1].data_changed  # its training images (the others are held out)
    assert changed and f"changed since ({len(changed)} recording(s)" in warnings
    B.build(storage, cfg, retrain_pepper=True)
    assert not B.build(storage, cfg).warnings  # trained on the labels stored now
