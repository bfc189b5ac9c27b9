import json

import numpy as np
import pytest

from peduncle.pepper import (
    PepperModel,
    best_f1_threshold,
    merge_by_depth,
    pepper_instances,
    rgb_to_hsv,
)


def _pixels(rng, n, rgb, spread):
    return np.clip(rng.normal(rgb, spread, (n, 3)), 0, 255).astype(np.uint8)


def test_fit_separates_red_and_green_fruit_from_leaves():
    rng = np.random.default_rng(0)
    red, green_fruit, leaf = (
        _pixels(rng, 2000, (200, 30, 30), 12),
        _pixels(rng, 2000, (20, 90, 45), 6),
        _pixels(rng, 8000, (70, 120, 30), 10),
    )
    rgb = np.concatenate([red, green_fruit, leaf])
    y = np.r_[np.ones(4000, bool), np.zeros(8000, bool)]
    model = PepperModel.fit(rgb_to_hsv(rgb), y)
    pred = model.is_pepper_rgb(rgb)
    assert pred[:2000].mean() > 0.95 and pred[2000:4000].mean() > 0.9 and pred[4000:].mean() < 0.05
    # the same on an image-shaped input
    assert np.array_equal(model.is_pepper_rgb(rgb.reshape(100, 120, 3)).ravel(), pred)


def test_fit_needs_both_classes():
    with pytest.raises(ValueError, match="both"):
        PepperModel.fit(np.zeros((10, 3), np.uint8), np.ones(10, bool))


def test_best_f1_threshold():
    scores = np.array([0.1, 0.2, 0.3, 0.8, 0.9])
    y = np.array([False, False, False, True, True])
    t = best_f1_threshold(scores, y)
    assert 0.3 < t <= 0.8


def test_save_load_round_trip_and_bad_artefacts(tmp_path):
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (500, 3), dtype=np.uint8)
    model = PepperModel.fit(rgb_to_hsv(rgb), rgb[:, 0] > 150)
    model.save(tmp_path / "m")
    loaded = PepperModel.load(tmp_path / "m")
    assert np.array_equal(loaded.log_odds_hsv(rgb_to_hsv(rgb)), model.log_odds_hsv(rgb_to_hsv(rgb)))
    meta = json.loads((tmp_path / "m" / "pepper_model.json").read_text())
    meta["format_version"] = 99
    (tmp_path / "m" / "pepper_model.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="format version"):
        PepperModel.load(tmp_path / "m")
    with pytest.raises(ValueError, match="missing or damaged"):
        PepperModel.load(tmp_path / "nothing")


def test_instances_target_is_the_big_central_one():
    mask = np.zeros((480, 640), bool)
    mask[200:300, 280:360] = True  # central fruit
    mask[10:60, 10:200] = True  # a bigger one in the corner
    mask[400:405, 600:605] = True  # speck: removed
    inst = pepper_instances(mask)
    assert len(inst) == 2
    assert inst[0].is_target and tuple(inst[0].box) == (280, 200, 360, 300)
    assert not inst[1].is_target and tuple(inst[1].box) == (10, 10, 200, 60)
    assert inst[0].mask.sum() == inst[0].area


def test_fragments_at_the_same_depth_merge():
    mask = np.zeros((480, 640), bool)
    mask[200:300, 280:315] = True  # one fruit split by a highlight band ...
    mask[200:300, 325:360] = True
    mask[200:300, 420:450] = True  # ... a neighbour at another depth, also close by
    depth = np.full(mask.shape, 0.4)
    depth[:, 400:] = 0.6
    pieces = pepper_instances(mask)
    assert len(pieces) == 3
    inst = merge_by_depth(pieces, depth, gap_px=20, max_depth_gap_m=0.03)
    assert len(inst) == 2
    assert tuple(inst[0].box) == (280, 200, 360, 300) and inst[0].is_target
    assert inst[0].area == sum(p.area for p in pieces if p.box.x1 <= 360)
    assert tuple(inst[1].box) == (420, 200, 450, 300)
