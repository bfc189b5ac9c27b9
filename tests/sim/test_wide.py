"""Wide greenhouse views (opt-in): camera, many fruit, every peduncle labelled, determinism; the
appearance effects; and the close-up output unchanged by them."""

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from peduncle.config import CameraConfig
from peduncle.roi import mask_box
from peduncle.sim import meshes as M
from peduncle.sim import trip as T
from peduncle.sim.appearance import (
    REAL,
    Appearance,
    leaf_holes,
    leaf_texture,
    line_kernel,
    parse_appearance,
)
from peduncle.sim.generate import (
    WIDE_VISIBLE_FRUIT_PIXELS,
    simulate_frame,
    simulate_recording,
    view_camera,
)
from peduncle.sim.params import appearance as appearance_levels
from peduncle.sim.params import wide as wide_params

WIDE = [(21, "ducati", "cleveland"), (22, "mercuno", "giru")]

# one close-up, `simulate_frame(default_rng(7), "ducati", "giru")`, recorded before wide views and
# appearance effects were added: the default path must not move. Labels are exact (sha256);
# colour, depth and the truth's floats to within what another CPU's numpy gives (its SIMD sin,
# cos and exp differ in the last bits, a few pixels by one level): 20x20-block means and
# numbers to 1e-9 relative, in closeup_reference.json.
CLOSEUP_DIGESTS = {
    "parts": "f9181172f21810f39310e20bf508c01f3d23199f0c3eee24360ba243a628fa70",
    "instances": "d6276ba37e2ee61732186d5d37d849bb58bdf06903a2418d5d972535bd889234",
    "annotation": "3643e6dbc73961f86241f43b285c488e1c69d1de9a7e2e4a6d68f75fb0646e58",
}
CLOSEUP_REFERENCE = Path(__file__).with_name("closeup_reference.json")


def block_means(image: np.ndarray, block: int = 20) -> np.ndarray:
    h, w = image.shape[:2]
    blocks = image.reshape(h // block, block, w // block, block, -1).astype(np.float64)
    return blocks.mean(axis=(1, 3)).round(3)


def assert_close(got, want, where="ground_truth"):
    """Nested JSON equal, its floats to 1e-9 relative."""
    if isinstance(want, dict):
        assert sorted(got) == sorted(want), where
        for k in want:
            assert_close(got[k], want[k], f"{where}.{k}")
    elif isinstance(want, list):
        assert len(got) == len(want), where
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            assert_close(g, w, f"{where}[{i}]")
    elif isinstance(want, float):
        assert got == pytest.approx(want, rel=1e-9, abs=1e-12), where
    else:
        assert got == want, where


def closeup_summary(frame) -> dict:
    r = frame.rendered
    return {
        "colour": block_means(r.colour).tolist(),
        "depth_mm": block_means(r.depth_mm).tolist(),
        "ground_truth": frame.ground_truth(),
    }


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@pytest.fixture(scope="module")
def frames():
    """The first frame of a wide recording per (seed, cultivar, site) of WIDE."""
    return [next(simulate_recording(s, c, site, 0, 1, view="wide")) for s, c, site in WIDE]


@pytest.fixture(scope="module")
def closeup():
    return simulate_frame(np.random.default_rng(7), "ducati", "giru")


def test_closeup_output_is_unchanged(closeup):
    r = closeup.rendered
    got = {
        "parts": sha(r.parts.tobytes()),
        "instances": sha(r.instances.tobytes()),
        "annotation": sha(closeup.annotation.tobytes()),
    }
    assert got == CLOSEUP_DIGESTS
    want = json.loads(CLOSEUP_REFERENCE.read_text())
    summary = json.loads(json.dumps(closeup_summary(closeup)))  # tuples as lists
    assert_close(summary["ground_truth"], want["ground_truth"])
    for name, atol in (("colour", 0.05), ("depth_mm", 0.05)):  # a level on 1 pixel in 400: 0.0025
        diff = np.abs(np.array(summary[name]) - np.array(want[name]))
        assert diff.max() <= atol, (name, float(diff.max()))
    assert "fruits" not in closeup.ground_truth() and "view" not in closeup.ground_truth()


def test_closeup_effects_only_when_asked(closeup):
    """An effect switched on explicitly applies to a close-up too; the scene stays the same."""
    noisy = simulate_frame(
        np.random.default_rng(7), "ducati", "giru", appearance=Appearance.of(["cast", "noise"])
    )
    assert np.array_equal(noisy.rendered.parts, closeup.rendered.parts)
    assert np.array_equal(noisy.annotation, closeup.annotation)
    assert not np.array_equal(noisy.rendered.colour, closeup.rendered.colour)


def test_size_and_intrinsics(frames):
    table = wide_params()["camera"]
    for f in frames:
        k = f.scene.camera.intrinsics
        assert (k.width, k.height) == (table["width"], table["height"]) == (1280, 720)
        assert (k.fx, k.fy, k.cx, k.cy) == (table["fx"], table["fy"], table["cx"], table["cy"])
        assert 905 <= k.fx <= 925 and 905 <= k.fy <= 925
        r = f.rendered
        assert r.colour.shape == (720, 1280, 3) and r.depth_mm.shape == (720, 1280)
        assert set(np.unique(f.annotation)) <= {0, 1, 2}
    assert view_camera("wide", CameraConfig()) == frames[0].scene.camera.intrinsics
    assert view_camera("closeup") == CameraConfig()


def test_camera_distance_and_depth(frames):
    lo, hi = wide_params()["camera_distance"]
    for f in frames:
        assert lo <= -f.scene.camera.position[1] <= hi  # the row is the plane y = 0
        r = f.rendered
        assert (r.depth_mm > 0).mean() > 0.3
        fruit = r.parts == M.FRUIT
        ok = fruit & (r.depth_mm > 0)
        assert ok.sum() > 0.5 * fruit.sum()  # the fruit have depth, as the pipeline needs
        assert np.median(np.abs(r.depth_mm[ok] / 1000.0 - r.true_depth[ok])) < 0.02


def test_several_small_fruit_not_centred(frames):
    counts = [len(f.fruits) for f in frames]
    assert min(counts) >= 4 and np.mean(counts) >= 5
    for f in frames:
        w, h = f.rendered.colour.shape[1], f.rendered.colour.shape[0]
        boxes = np.array([fr["box"] for fr in f.fruits], float)
        centres = np.column_stack(
            [(boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2]
        )
        off = np.abs(centres - [w / 2, h / 2]) / [w, h]
        assert off.max() > 0.25  # fruit towards the edges, not one centred target
        assert np.median(boxes[:, 2] - boxes[:, 0]) < 0.2 * w  # small fruit


def test_every_visible_fruit_has_its_peduncle_labelled(frames):
    for f in frames:
        inst, ann = f.rendered.instances, f.annotation
        labelled = 0
        for fr in f.fruits:
            assert fr["fruit_visible_pixels"] >= WIDE_VISIBLE_FRUIT_PIXELS
            ped = inst == fr["peduncle_instance"]
            assert np.all(ann[ped] == 1)
            labelled += bool(ped.any())
        assert labelled >= 3  # several peduncles labelled, not only a target's
        positives = np.isin(inst, [fr["peduncle_instance"] for fr in f.fruits])
        assert np.array_equal(ann == 1, positives & (f.rendered.parts == M.PEDUNCLE))
        # peduncles of fruit nobody can see stay unlabelled
        other = (f.rendered.parts == M.PEDUNCLE) & ~positives
        assert np.all(ann[other] == 0)


def test_truth_boxes_and_polygons(frames):
    for f in frames:
        gt = f.ground_truth()
        assert gt["view"] == "wide" and len(gt["fruits"]) == len(f.fruits)
        for fr in gt["fruits"]:
            mask = f.rendered.instances == fr["fruit_instance"]
            assert list(mask_box(mask)) == fr["box"]
            drawn = np.zeros(mask.shape, np.uint8)
            for poly in fr["polygons"]:
                cv2.fillPoly(drawn, [np.array(poly, np.int32).reshape(-1, 2)], 1)
            drawn = drawn.astype(bool)
            assert (drawn & mask).sum() / (drawn | mask).sum() > 0.6
        # the target is one of them, and its own peduncle's pixels are counted
        assert gt["target_fruit_instance"] in {fr["fruit_instance"] for fr in gt["fruits"]}
        assert gt["peduncle_visible_pixels"] == int(
            (f.rendered.instances == gt["target_peduncle_instance"]).sum()
        )


def test_appearance_options():
    assert parse_appearance("auto", "closeup") == Appearance()
    assert parse_appearance(None, "wide").effects == REAL
    assert parse_appearance("none", "wide").plain
    assert parse_appearance("all", "closeup").jpeg
    assert parse_appearance("blur, jpeg", "closeup").effects == ("blur", "jpeg")
    with pytest.raises(ValueError, match="unknown appearance"):
        parse_appearance("sepia", "wide")
    with pytest.raises(ValueError, match="view"):
        parse_appearance("auto", "fisheye")


def test_leaf_texture_is_deterministic_and_bounded():
    lv = appearance_levels()
    rng = np.random.default_rng(0)
    uv = np.column_stack([rng.uniform(0, 0.15, 5000), rng.uniform(-0.04, 0.04, 5000)])
    leaf = rng.integers(1, 40, 5000)
    a, b = leaf_texture(uv, leaf, 3, lv), leaf_texture(uv, leaf, 3, lv)
    assert np.array_equal(a.albedo, b.albedo) and np.array_equal(a.sheen, b.sheen)
    assert np.all(a.albedo > 0) and np.all(a.specular > 0)
    holes = leaf_holes(uv, leaf, 3, lv)
    assert 0 < holes.mean() < 0.05  # small holes in some leaves
    assert not np.array_equal(leaf_texture(uv, leaf, 4, lv).albedo, a.albedo)  # per frame
    k = line_kernel(4.5, 10.0)
    assert np.isclose(k.sum(), 1.0) and k.shape[0] % 2 == 1


def test_trip_spec_views():
    spec = T.TripSpec()
    assert "view" not in spec.as_dict() and "appearance" not in spec.as_dict()
    wide = T.TripSpec(view="wide")
    assert wide.as_dict()["appearance"] == ",".join(REAL)
    with pytest.raises(ValueError, match="view"):
        T.TripSpec(view="fisheye")
    with pytest.raises(ValueError, match="appearance"):
        T.TripSpec(view="wide", appearance="sepia")


def test_wide_trip_is_deterministic_and_writes_the_wide_camera(frames, tmp_path):
    """The trip renders WIDE[0]'s frame again (same seed, recording 0): the same bytes."""
    seed, cultivar, site = WIDE[0]
    spec = T.TripSpec(
        cultivars=(cultivar,),
        sites=(site,),
        recordings=1,
        frames_per_recording=1,
        seed=seed,
        view="wide",
    )
    T.write_trip(tmp_path, spec)
    trip = json.loads((tmp_path / "trip.json").read_text())
    assert trip["spec"]["view"] == "wide" and trip["camera"]["width"] == 1280
    stem = T.recording_stem(cultivar, site, spec, 0)
    with open(tmp_path / "recordings" / f"{stem}.mcap", "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        msgs = {ch.topic: msg for _, ch, _, msg in reader.iter_decoded_messages()}
    assert meta["field_trip"]["view"] == "wide"
    info, colour = msgs[T.INFO_TOPIC], msgs[T.COLOUR_TOPIC]
    k = view_camera("wide")
    assert (info.width, info.height, colour.width, colour.height) == (1280, 720, 1280, 720)
    assert list(info.k) == list(k.k)
    img = np.frombuffer(bytes(colour.data), np.uint8).reshape(720, 1280, 3)
    assert np.array_equal(img, frames[0].rendered.colour)
    depth = msgs[T.DEPTH_TOPIC]
    dep = np.frombuffer(bytes(depth.data), "<u2").reshape(720, 1280)
    assert np.array_equal(dep, frames[0].rendered.depth_mm)
    rows = pq.read_table(tmp_path / "ground_truth" / f"{stem}.parquet").to_pylist()
    assert rows[0]["view"] == "wide"
    assert rows[0]["fruits"] == json.loads(json.dumps(frames[0].fruits))
    ann = cv2.imread(str(tmp_path / "annotations" / stem / f"{rows[0]['stamp_ns']}.png"), -1)
    assert np.array_equal(ann, frames[0].annotation)
    # another seed gives another frame
    assert not np.array_equal(frames[0].rendered.colour, frames[1].rendered.colour)


def test_frame_statistics_see_noise_clipping_and_jpeg():
    from peduncle.sim.appearance import jpeg_round_trip
    from peduncle.sim.realism import frame_statistics

    rng = np.random.default_rng(0)
    base = np.full((96, 128, 3), (90, 120, 60), np.float64)
    quiet, loud = (
        np.clip(base + rng.normal(0, s, base.shape), 0, 255).astype(np.uint8) for s in (1, 4)
    )
    assert frame_statistics(loud)["noise"] > 2 * frame_statistics(quiet)["noise"]
    white = quiet.copy()
    white[:24] = 255
    assert frame_statistics(white)["clipped"] == pytest.approx(0.25)
    texture = np.clip(base + rng.normal(0, 25, base.shape), 0, 255).astype(np.uint8)
    assert (
        frame_statistics(jpeg_round_trip(texture, 30))["jpeg_blockiness"]
        > frame_statistics(texture)["jpeg_blockiness"] + 0.05
    )
    assert 60 < frame_statistics(quiet)["plant_h"][2] < 110  # a plant green
