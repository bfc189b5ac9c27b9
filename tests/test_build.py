"""Build: RoIs, crops, 3D boxes and labelled points from the frames dataset."""

import shutil
from pathlib import Path

import cv2
import numpy as np
import pyarrow.compute as pc
import pytest

from peduncle import artefacts
from peduncle import build as B
from peduncle.codecs import decode_colour, decode_png, encode_png
from peduncle.config import PipelineConfig, RoiConfig
from peduncle.geometry import Intrinsics, backproject
from peduncle.ingest.images import ingest_images
from peduncle.ingest.recordings import IngestOptions, ingest_paths
from peduncle.pepper_model import PEPPER_MODEL
from peduncle.roi import Box, roi_from_pepper_box
from peduncle.sim.trip import TripSpec, write_trip
from peduncle.splits import split_key
from peduncle.storage import DatasetError, Storage


@pytest.fixture(scope="module")
def trip(tmp_path_factory):
    out = tmp_path_factory.mktemp("build-trip")
    write_trip(
        out,
        TripSpec(
            cultivars=("ducati", "mercuno"),
            sites=("cleveland", "giru"),
            recordings=2,
            frames_per_recording=2,
            seed=21,
        ),
    )
    return out


@pytest.fixture(scope="module")
def built(trip, tmp_path_factory):
    storage = Storage(tmp_path_factory.mktemp("build-storage"))
    ingest_paths(
        [trip / "recordings"], storage, IngestOptions(annotations=str(trip / "annotations"))
    )
    summary = B.build(storage, fruit_labels=trip / "ground_truth")
    return storage, summary


def _frames(storage):
    return {(r["recording"], r["stamp_ns"]): r for r in storage.read("frames").to_pylist()}


def test_every_frame_gives_rois_with_one_target(built):
    storage, summary = built
    assert summary.frames == 8 and summary.parts_built == 4 and not summary.errors
    rois = storage.read("rois").to_pylist()
    by_frame = {}
    for r in rois:
        by_frame.setdefault((r["recording"], r["stamp_ns"]), []).append(r)
    # the pepper detector finds a fruit in nearly every frame (a leaf over the fruit or a small
    # visible part can hide one); where it finds any, the target comes first
    assert len(by_frame) >= 7
    for rs in by_frame.values():
        assert sorted(r["pepper_index"] for r in rs) == list(range(len(rs)))
        assert [r["is_target"] for r in sorted(rs, key=lambda r: r["pepper_index"])] == [True] + [
            False
        ] * (len(rs) - 1)


def test_roi_geometry_and_crops(built):
    storage, _ = built
    frames = _frames(storage)
    for r in storage.read("rois").to_pylist():
        pb, rb = (Box(**r[k]) for k in ("pepper_box", "roi_box"))
        assert rb == roi_from_pepper_box(pb, r["width"], r["height"], RoiConfig())
        frame = frames[(r["recording"], r["stamp_ns"])]
        colour = decode_colour(frame["colour"])
        crop = decode_colour(r["colour_crop"])
        assert np.array_equal(crop, colour[rb.slices()])
        depth = decode_png(frame["depth"], np.uint16, "depth")
        assert np.array_equal(decode_png(r["depth_crop"], np.uint16, "d"), depth[rb.slices()])
        labels = decode_png(frame["labels"], np.uint8, "labels")
        assert np.array_equal(decode_png(r["labels_crop"], np.uint8, "l"), labels[rb.slices()])
        if r["box3d_centre"] is not None:
            half = np.asarray(r["box3d_half_extents"])
            assert half[2] == pytest.approx(0.05) and half[0] == half[1] > 0
            axes = np.asarray(r["box3d_axes"]).reshape(3, 3)
            assert np.allclose(axes @ axes.T, np.eye(3), atol=1e-9)
            assert np.allclose(axes[2], r["up"])


def test_points_carry_labels_and_depth_correctly(built):
    storage, _ = built
    frames = _frames(storage)
    rois = {
        (r["recording"], r["stamp_ns"], r["pepper_index"]): r
        for r in storage.read("rois").to_pylist()
    }
    rows = storage.read("points").to_pylist()
    assert rows and len(rows) == len(rois)
    for p in rows:
        frame = frames[(p["recording"], p["stamp_ns"])]
        roi = Box(**rois[(p["recording"], p["stamp_ns"], p["pepper_index"])]["roi_box"])
        depth = decode_png(frame["depth"], np.uint16, "depth")
        labels = decode_png(frame["labels"], np.uint8, "labels")
        colour = decode_colour(frame["colour"])
        r, c = np.asarray(p["pixel_row"]), np.asarray(p["pixel_col"])
        assert p["n_points"] == int((depth[roi.slices()] > 0).sum()) == len(r)
        assert np.all((r >= roi.y0) & (r < roi.y1) & (c >= roi.x0) & (c < roi.x1))
        assert np.array_equal(np.asarray(p["label"]), labels[r, c])
        assert np.array_equal(np.asarray(p["rgb"]).reshape(-1, 3), colour[r, c])
        xyz = np.asarray(p["xyz"], np.float32).reshape(-1, 3)
        k = Intrinsics(frame["fx"], frame["fy"], frame["cx"], frame["cy"])
        ref, pix = backproject(depth / 1000.0, k)
        sel = np.isin(pix[:, 0] * 10000 + pix[:, 1], r * 10000 + c)
        assert np.allclose(xyz, ref[sel], atol=1e-6)
        assert len(p["fpfh"]) == 33 * len(r) and len(p["normals"]) == 3 * len(r)
    assert any(1 in p["label"] for p in rows)  # some peduncle points made it


def test_splits_by_recording_are_disjoint_and_stable(built, trip):
    storage, _ = built
    rois = storage.read("rois", columns=["recording", "split"]).to_pylist()
    per_recording = {}
    for r in rois:
        per_recording.setdefault(r["recording"], set()).add(r["split"])
    assert all(len(s) == 1 for s in per_recording.values())
    stored = {r["recording"]: r["split"] for r in storage.read("splits").to_pylist()}
    assert stored == {k: next(iter(v)) for k, v in per_recording.items()}
    parts = B.frame_parts(storage)
    again = B.update_splits(storage, parts, PipelineConfig())  # unchanged on rerun
    assert again.restored == again.shared == again.joined == {} and again.writes == []
    assert again.splits == {
        split_key(r["cultivar"], r["trip"], r["recording"]): r["split"]
        for r in storage.read("splits").to_pylist()
    }
    assert sorted(again.splits.values()) == sorted(stored.values())


def test_incremental(built, trip):
    storage, _ = built
    before = storage.read(
        "rois", columns=["recording", "stamp_ns", "pepper_index", "roi_box"]
    ).to_pylist()
    again = B.build(storage)
    assert again.parts_built == 0 and again.parts_up_to_date == 4
    # re-ingesting the same recordings changes nothing, so builds nothing
    ingest_paths(
        [trip / "recordings"], storage, IngestOptions(annotations=str(trip / "annotations"))
    )
    assert B.build(storage).parts_built == 0
    # a changed parameter rebuilds, and the rows follow it
    cfg = PipelineConfig.load(None, ["roi.scale=1.2"])
    changed = B.build(storage, cfg, with_features=False)
    assert changed.parts_built == 4
    after = storage.read(
        "rois", columns=["recording", "stamp_ns", "pepper_index", "roi_box"]
    ).to_pylist()
    assert len(after) == len(before) and after != before
    assert storage.read("points", columns=["fpfh"]).column(0).null_count == len(after)
    B.build(storage)  # back to the defaults for the other tests
    assert (
        storage.read(
            "rois", columns=["recording", "stamp_ns", "pepper_index", "roi_box"]
        ).to_pylist()
        == before
    )


def test_a_lost_points_part_is_rebuilt(built):
    storage, _ = built
    before = storage.read("points", columns=["recording_sha256", "stamp_ns", "n_points"])
    key = before.column("recording_sha256")[0].as_py()
    assert storage.delete_key("points", key) == 1  # deleted by hand, or lost with a disk
    again = B.build(storage)
    assert (again.parts_built, again.parts_up_to_date) == (1, 3)
    after = storage.read("points", columns=["recording_sha256", "stamp_ns", "n_points"])
    assert sorted(after.to_pylist(), key=str) == sorted(before.to_pylist(), key=str)


def test_new_annotations_or_a_new_trip_rebuild_that_recording_only(built, trip):
    storage, _ = built
    rec = sorted((trip / "recordings").glob("*.mcap"))[0]
    key = B.frame_parts(storage)[0]["recording_sha256"]
    labelled = IngestOptions(annotations=str(trip / "annotations"))

    def rois_of_rec():
        cols = ["recording_sha256", "trip", "site", "labels_crop"]
        rows = storage.read("rois", columns=cols).to_pylist()
        return [r for r in rows if r["recording_sha256"] == key]

    assert all(r["labels_crop"] is not None for r in rois_of_rec())
    try:
        ingest_paths([rec], storage, IngestOptions())  # without annotations: labels kept
        assert B.build(storage).parts_built == 0
        empty = trip.parent / f"{trip.name}-no-labels"
        (empty / rec.stem).mkdir(parents=True, exist_ok=True)  # its labels removed
        ingest_paths([rec], storage, IngestOptions(annotations=str(empty)))
        assert B.build(storage).parts_built == 1
        assert all(r["labels_crop"] is None for r in rois_of_rec())
        ingest_paths([rec], storage, labelled)  # the annotations arrive: labelled again
        assert B.build(storage).parts_built == 1
        assert all(r["labels_crop"] is not None for r in rois_of_rec())
        ingest_paths([rec], storage, IngestOptions(annotations=labelled.annotations, trip="moved"))
        assert B.build(storage).parts_built == 1
        assert {r["trip"] for r in rois_of_rec()} == {"moved"}  # not left under the old trip
        ingest_paths([rec], storage, IngestOptions(annotations=labelled.annotations, site="giru"))
        assert B.build(storage).parts_built == 1  # before: "up to date", the RoIs kept the old site
        assert {r["site"] for r in rois_of_rec()} == {"giru"}
    finally:
        ingest_paths([rec], storage, labelled)
        B.build(storage)
    assert B.build(storage).parts_built == 0


def test_stale_parts_are_removed(built):
    storage, _ = built
    key = storage.keys("frames")[0]
    rows = storage.read("frames", filter=pc.field("recording_sha256") == key)
    part = rows.slice(0, 1).to_pylist()[0]
    storage.delete_key("frames", key)
    try:
        s = B.build(storage)
        assert (
            s.parts_deleted == 2
            and key not in storage.keys("rois")
            and key not in storage.keys("points")
        )
    finally:
        storage.replace(
            "frames", key, rows.to_pylist(), cultivar=part["cultivar"], trip=part["trip"]
        )
        B.build(storage)


def test_pepper_model_artefact(built):
    storage, summary = built
    path = artefacts.resolve(storage, PEPPER_MODEL)
    manifest = artefacts.read_manifest(storage, path)
    assert manifest["version"] == summary.pepper_model
    held = manifest["held_out"]
    assert manifest["trained_on"]["frames"] > 0
    # no held-out frame (every recording is training data): no figure, not a precision of 0
    assert 0 <= held["precision"] <= 1 if held["frames"] else "precision" not in held


def test_no_model_and_no_labels_is_a_clear_error(trip, tmp_path):
    storage = Storage(tmp_path)
    ingest_paths([trip / "recordings"], storage, IngestOptions())
    with pytest.raises(B.BuildError, match="fruit-labels"):
        B.build(storage)
    with pytest.raises(B.BuildError, match="no frames"):
        B.build(Storage(tmp_path / "empty"))


def test_fruit_labels_that_are_no_folder_are_refused_even_with_a_pepper_model(built, tmp_path):
    # once: with a pepper model stored, a mistyped --fruit-labels was ignored without a word
    storage, _ = built
    assert artefacts.resolve(storage, PEPPER_MODEL) is not None
    before = sorted((p, p.stat().st_mtime_ns) for p in Path(storage.root).rglob("*"))
    with pytest.raises(FileNotFoundError, match=r"fruit labels .*no-such-folder: no such dir"):
        B.build(storage, fruit_labels=tmp_path / "no-such-folder")
    (tmp_path / "a-file").write_text("")
    with pytest.raises(NotADirectoryError, match=r"fruit labels .*a-file: not a directory"):
        B.build(storage, fruit_labels=tmp_path / "a-file")
    assert sorted((p, p.stat().st_mtime_ns) for p in Path(storage.root).rglob("*")) == before


def test_colour_only_frames_give_rois_but_no_points(built, tmp_path):
    storage, _ = built
    img = np.full((120, 160, 3), (40, 120, 40), np.uint8)
    cv2.circle(img, (80, 80), 25, (30, 30, 200), -1)  # a red fruit (BGR)
    cv2.imwrite(str(tmp_path / "a.png"), img)
    (tmp_path / "labels.csv").write_text(
        "filename,file_size,file_attributes,region_count,region_id,region_shape_attributes,region_attributes\n"
        'a.png,1,{},2,0,"{""name"":""polygon"",""all_points_x"":[55,105,105,55],""all_points_y"":[55,55,105,105]}","{""Type"":""fruit""}"\n'
        'a.png,1,{},2,1,"{""name"":""polygon"",""all_points_x"":[78,82,82,78],""all_points_y"":[30,30,56,56]}","{""Type"":""peduncle""}"\n'
    )
    ingest_images(tmp_path, tmp_path / "labels.csv", storage, cultivar="ducati", trip="images-1")
    s = B.build(storage, trip="images-1")
    assert s.parts_built == 1 and not s.errors and s.rois == 1 and s.rois_with_points == 0
    roi = storage.read("rois", filter=pc.field("trip") == "images-1").to_pylist()[0]
    assert (
        roi["pepper_source"] == "polygons"
        and roi["depth_crop"] is None
        and roi["box3d_centre"] is None
    )
    assert Box(**roi["pepper_box"]) == Box(55, 55, 106, 106)
    assert 1 in np.unique(decode_png(roi["labels_crop"], np.uint8, "labels"))
    assert storage.read("points", filter=pc.field("trip") == "images-1").num_rows == 0


def test_a_forced_split_that_cannot_move_stored_recordings_says_so(built):
    storage, _ = built
    trip = B.frame_parts(storage)[0]["trip"]
    before = storage.read("splits").to_pylist()
    s = B.build(storage, trip=trip, forced_split="test")  # before: "up to date", nothing said
    assert storage.read("splits").to_pylist() == before
    (warning,) = s.warnings
    assert "--split test" in warning and "never changes" in warning
    assert B.build(storage, trip=trip).warnings == []
    # a whole-storage build (the field-trip flow's) forces only new recordings: nothing to say
    assert B.build(storage, forced_split="test").warnings == []


def test_a_dead_depth_sensor_gives_no_rois_with_points(built, tmp_path):
    """Before: "11 RoIs (11 with points, 0 points)" for frames whose depth is all zeros."""
    import shutil

    storage, _ = built
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    key = copy.keys("frames")[0]
    rows = copy.read("frames", filter=pc.field("recording_sha256") == key).to_pylist()
    for r in rows:
        depth = decode_png(r["depth"], np.uint16, "depth")
        r["depth"] = encode_png(np.zeros_like(depth))
    copy.replace("frames", key, rows, cultivar=rows[0]["cultivar"], trip=rows[0]["trip"])
    copy.delete_key("rois", key)  # the same recording bytes: rebuild it by hand
    s = B.build(copy)
    assert s.parts_built == 1 and s.rois > 0 and s.points == 0 and s.rois_with_points == 0


def test_each_part_is_read_alone_not_through_every_parts_footer(tmp_path, monkeypatch):
    """Sweep 3, G6: a build of 3000 small labelled images took 4-6 s an image, growing with
    their number: each part's frames were read by a filter, which opens every part's footer
    (400 images: 286 s, now 11 s). Build, detect and export read a part by its key."""
    from peduncle import detect as D
    from peduncle import train as T
    from peduncle.export import export_trip
    from tests.colour_images import write_labelled_images

    n = 8  # above the wide reads a build makes once whatever the number of parts (6)
    folder = write_labelled_images(tmp_path / "img", n)
    storage = Storage(str(tmp_path / "st"))
    ingest_images(folder, folder / "labels.csv", storage, cultivar="c", trip="t")
    wide: list[str] = []  # datasets opened over every part of a dataset of n
    real = Storage.dataset

    def dataset(self, name, files=None):
        if len(self.part_files(name) if files is None else files) >= n:
            wide.append(name)
        return real(self, name, files)

    monkeypatch.setattr(Storage, "dataset", dataset)
    B.build(storage, with_features=False)
    assert len(wide) < n, wide  # before: one or more per part
    ref = T.train("colour-only", storage, PipelineConfig()).name
    wide.clear()
    D.detect(storage, ref)
    export_trip(storage, "t", ref.split("@")[0])
    assert len(wide) < n, wide  # before: one or more per part


def test_a_lost_splits_part_comes_back_from_the_built_rows_not_a_fresh_draw(built, tmp_path):
    """Sweep 11: a damaged splits part deleted as `trips` advised, then build: the held-out
    recording was drawn again (train), and its next rois were training data."""
    import shutil

    from peduncle.hashing import sha256_text

    storage, _ = built
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    r = copy.read("splits").to_pylist()[0]  # held out: stored as test, rebuilt as test
    key = sha256_text(f"{r['cultivar']}/{r['trip']}", 32)
    _set_split(copy, key, r, "test")
    for name in ("rois", "points"):
        copy.delete_key(name, r["recording_sha256"])
    B.build(copy)
    r["split"] = "test"
    before = {
        (x["cultivar"], x["trip"], x["recording"]): x["split"]
        for x in copy.read("splits").to_pylist()
    }
    (part,) = copy.key_files("splits", key)
    Path(part).write_bytes(Path(part).read_bytes()[:100])  # `trips`' advice must be safe
    with pytest.raises(DatasetError, match="re-run build: each recording's split comes back"):
        copy.read("splits")
    Path(part).unlink()
    B.build(copy)
    after = {
        (x["cultivar"], x["trip"], x["recording"]): x["split"]
        for x in copy.read("splits").to_pylist()
    }
    assert after == before
    assert {
        x["split"]
        for x in copy.read("rois").to_pylist()
        if x["recording"] == r["recording"]
        and x["trip"] == r["trip"]
        and x["cultivar"] == r["cultivar"]
    } == {"test"}
    # a stored split that would move a built held-out recording into train is refused
    _set_split(copy, key, r, "train")
    with pytest.raises(B.BuildError, match=f"{r['recording']} was built as split={r['split']}"):
        B.build(copy)


def test_a_splits_row_edited_to_hold_out_a_built_recording_is_put_back_and_said(built, tmp_path):
    """Sweep 12, T5: a training recording's splits row edited to say test: `trips` counted it
    held out while its RoIs stayed training data (a model may have learnt it), unsaid."""
    import shutil

    from peduncle.hashing import sha256_text

    storage, _ = built
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    r = next(x for x in copy.read("splits").to_pylist() if x["split"] == "train")
    _set_split(copy, sha256_text(f"{r['cultivar']}/{r['trip']}", 32), r, "test")
    s = B.build(copy)
    [said] = [w for w in s.warnings if "edited by hand" in w]
    assert f"{r['recording']} says test, keeps train" in said
    now = {x["recording"]: x["split"] for x in copy.read("splits").to_pylist()}
    assert now[r["recording"]] == "train"
    assert B.build(copy).warnings == []  # put back: said once


def _set_split(storage, key, recording, split):
    """Rewrite one recording's stored split by hand."""
    rows = [
        {k: v for k, v in x.items() if k not in ("cultivar", "trip")}
        | ({"split": split} if x["recording"] == recording["recording"] else {})
        for x in storage.read("splits").to_pylist()
        if (x["cultivar"], x["trip"]) == (recording["cultivar"], recording["trip"])
    ]
    storage.replace("splits", key, rows, cultivar=recording["cultivar"], trip=recording["trip"])


def test_a_frames_part_holding_a_frame_twice_is_refused_naming_it(built, tmp_path):
    """Sweep 11: a frames part rewritten by hand as two copies of its rows: `trips` counted its
    frames twice, build made 16 RoIs of 3 frames, and evaluate's figures doubled."""
    import shutil

    import pyarrow as pa
    import pyarrow.parquet as pq

    from peduncle import catalog

    storage, _ = built
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    key = copy.keys("frames")[0]
    (part,) = copy.key_files("frames", key)
    t = pq.read_table(part)
    pq.write_table(pa.concat_tables([t, t]), part)
    for step in (lambda: B.build(copy), lambda: catalog.trips(copy)):
        with pytest.raises(DatasetError, match="repeated frame") as exc:
            step()
        assert part in str(exc.value) and "re-ingest the recording" in str(exc.value)


def test_other_bytes_under_a_held_out_recordings_name_keep_their_own_split(built, trip, tmp_path):
    """Sweep 12: a recording's name in a trip held bytes built as train; other bytes under the
    name, built elsewhere as validation, replaced them (`ingest --trip`): the train row of the
    replaced bytes was applied to them (build then refused, blaming a hand edit)."""
    import shutil

    from peduncle.hashing import sha256_text

    storage, _ = built
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    files = {p.stem: p for p in (trip / "recordings").glob("*.mcap")}
    ducati = [  # the fixture's recordings (other tests add theirs to the storage)
        r
        for r in copy.read("splits").to_pylist()
        if r["cultivar"] == "ducati" and r["recording"] in files
    ]
    trained, held = sorted(ducati, key=lambda r: r["recording"])[:2]
    _set_split(copy, sha256_text(f"ducati/{held['trip']}", 32), held, "validation")
    for name in ("rois", "points"):  # rebuilt: its bytes are held out
        copy.delete_key(name, held["recording_sha256"])
    B.build(copy)
    held["split"] = "validation"
    # the train recording's bytes under the held-out one's name, into another trip, built
    first = tmp_path / "a" / f"{held['recording']}.mcap"
    first.parent.mkdir()
    shutil.copy(files[trained["recording"]], first)
    ingest_paths([first], copy, IngestOptions(trip="t2"))  # the same bytes: they move to t2
    B.build(copy, trip="t2")
    # now the held-out bytes under that name into t2: they replace the train bytes there
    again = tmp_path / "b" / f"{held['recording']}.mcap"
    again.parent.mkdir()
    shutil.copy(files[held["recording"]], again)
    ingest_paths([again], copy, IngestOptions(trip="t2"))
    B.build(copy)
    now = {
        (r["trip"], r["recording"]): r["split"]
        for r in copy.read("splits").to_pylist()
        if r["trip"] == "t2"
    }
    assert now == {("t2", held["recording"]): held["split"]}
    rois = {r["split"] for r in copy.read("rois").to_pylist() if r["trip"] == "t2"}
    assert rois == {held["split"]}


def test_trained_bytes_moved_onto_a_held_out_name_stay_training_data(built, trip, tmp_path):
    """Sweep 14, V5: a training recording's bytes copied under a held-out recording's name into
    its trip took the name's test split: the model's own training data scored as held out."""
    import shutil

    from peduncle.hashing import sha256_text

    storage, _ = built
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    files = {p.stem: p for p in (trip / "recordings").glob("*.mcap")}
    ducati = sorted(
        (r for r in copy.read("splits").to_pylist() if r["cultivar"] == "ducati"),
        key=lambda r: r["recording"],
    )
    trained, held = [r for r in ducati if r["recording"] in files][:2]
    _set_split(copy, sha256_text(f"ducati/{held['trip']}", 32), held, "test")
    for name in ("rois", "points"):  # rebuilt: its bytes are held out
        copy.delete_key(name, held["recording_sha256"])
    B.build(copy)
    onto = tmp_path / "a" / f"{held['recording']}.mcap"
    onto.parent.mkdir()
    shutil.copy(files[trained["recording"]], onto)
    ingest_paths([onto], copy, IngestOptions(trip=held["trip"]))  # replaces the held-out bytes
    s = B.build(copy)
    [said] = [w for w in s.warnings if "keep the split their bytes were built as" in w]
    assert f"{held['recording']} says test, keeps train" in said
    now = {
        r["recording"]: r["split"]
        for r in copy.read("splits").to_pylist()
        if r["trip"] == held["trip"] and r["cultivar"] == "ducati"
    }
    assert now[held["recording"]] == "train"  # before: test
    rois = {
        r["split"]
        for r in copy.read("rois").to_pylist()
        if r["recording_sha256"] == trained["recording_sha256"]
    }
    assert rois == {"train"}


def test_a_recording_without_any_roi_is_built_once_and_done(built, tmp_path):
    """Sweep 12: a recording in which the pepper detector found nothing (a part of no rows is
    no part) was built again by every build, and `trips` called it "not built"."""
    import shutil
    from dataclasses import replace

    from peduncle import catalog
    from tests.recording import factory as F

    storage, _ = built
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    grey = [replace(f, colour=np.full_like(f.colour, 128)) for f in F.make_frames(2, 64, 48)]
    ingest_paths([F.write(tmp_path / "grey.mcap", grey)], copy, IngestOptions(trip="bare"))
    first = B.build(copy, trip="bare")
    assert first.parts_built == 1 and not first.errors
    assert not [r for r in copy.read("rois").to_pylist() if r["trip"] == "bare"]
    again = B.build(copy, trip="bare")
    assert again.parts_built == 0 and again.parts_up_to_date == 1
    assert catalog.build_states(copy, PipelineConfig(), "bare")["bare"]["state"] == catalog.DONE
    from peduncle import detect as D
    from peduncle import train as T

    model = T.train("colour-only", copy, PipelineConfig()).name
    with pytest.raises(D.DetectError, match="built, and the pepper detector found no fruit"):
        D.plan_detect(copy, model, trip="bare")


def _ingest_new_trip(storage, folder, seed, trip):
    spec = TripSpec(
        cultivars=("ducati",), recordings=1, frames_per_recording=2, seed=seed, trip=f"s{seed}"
    )
    write_trip(folder, spec)  # named by the seed: recordings of one trip, not one name twice
    opts = IngestOptions(annotations=str(folder / "annotations"), trip=trip)
    assert all(s.ok for s in ingest_paths([folder / "recordings"], storage, opts))


def test_a_late_recording_of_a_held_out_trip_is_held_out_too(built, tmp_path):
    """Sweep 16, X3: a recording ingested into a trip built with --split test was drawn into
    training by the next build, unsaid; a retry with --split test could not move it."""
    import shutil

    storage, _ = built
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    _ingest_new_trip(copy, tmp_path / "first", 31, "held")
    assert B.build(copy, trip="held", forced_split="test").warnings == []
    _ingest_new_trip(copy, tmp_path / "late", 32, "held")
    s = B.build(copy)
    splits = {
        r["recording"]: r["split"] for r in copy.read("splits").to_pylist() if r["trip"] == "held"
    }
    assert len(splits) == 2 and set(splits.values()) == {"test"}  # before: the late one train
    [said] = [w for w in s.warnings if "held out too" in w]
    assert "trip(s) held, whose recordings are all held out" in said
    _ingest_new_trip(copy, tmp_path / "more", 33, "held")  # a split given still decides
    B.build(copy, trip="held", forced_split="train")
    splits = [r["split"] for r in copy.read("splits").to_pylist() if r["trip"] == "held"]
    assert sorted(splits) == ["test", "test", "train"]


def test_a_build_that_fails_for_want_of_a_pepper_model_draws_no_splits(tmp_path):
    """Sweep 16, X4: the splits were drawn and stored before the missing pepper model stopped
    the build: the retry with --split test could not hold the trip out ("already have a
    split")."""
    import shutil

    storage = Storage(tmp_path / "st")
    _ingest_new_trip(storage, tmp_path / "t1", 35, "t1")
    B.build(storage, fruit_labels=tmp_path / "t1" / "ground_truth", with_features=False)
    shutil.rmtree(storage.models_path(PEPPER_MODEL))
    _ingest_new_trip(storage, tmp_path / "t3", 34, "t3")
    with pytest.raises(B.BuildError, match="no pepper model"):
        B.build(storage, trip="t3", with_features=False)
    assert [r for r in storage.read("splits").to_pylist() if r["trip"] == "t3"] == []
    labels = tmp_path / "t1" / "ground_truth"
    s = B.build(storage, trip="t3", forced_split="test", fruit_labels=labels, with_features=False)
    assert not any("never changes" in w for w in s.warnings)
    assert {r["split"] for r in storage.read("splits").to_pylist() if r["trip"] == "t3"} == {"test"}


def test_the_pepper_model_trains_only_on_recordings_with_a_split(tmp_path):
    """Sweep 17, Y3: `build --trip t1` trained the pepper model on t2's frames too (no split
    yet: taken as training), then `build --split test --trip t2` held them out: the pepper
    detector's held-out figures were of its own training frames (recall 0.647 -> 0.706)."""
    storage = Storage(tmp_path / "st")
    labels = tmp_path / "labels"
    labels.mkdir()
    for seed, trip in ((35, "t1"), (36, "t2")):
        _ingest_new_trip(storage, tmp_path / trip, seed, trip)
        for f in (tmp_path / trip / "ground_truth").iterdir():
            shutil.copy(f, labels / f.name)
    s = B.build(storage, trip="t1", fruit_labels=labels, with_features=False)
    path = artefacts.resolve(storage, PEPPER_MODEL, s.pepper_model)
    manifest = artefacts.read_manifest(storage, path)
    t1 = {p["recording_sha256"] for p in B.frame_parts(storage, trip="t1")}
    assert set(manifest["trained_on"]["frames_parts"]) == t1  # before: t2's parts too
