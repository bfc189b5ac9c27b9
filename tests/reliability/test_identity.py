"""A recording is known by its cultivar, trip and name (or its content), never by its name
alone: two trips may both hold a `run_000`, one of them held out for testing."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from peduncle import build as B
from peduncle import evaluation as E
from peduncle.cli import main
from peduncle.datasets import FRAMES, GROUND_TRUTH, ROIS, SPLITS
from peduncle.ingest.images import ingest_images
from peduncle.ingest.recordings import IngestOptions, ingest_paths
from peduncle.sim.trip import COLOUR_TOPIC, DEPTH_TOPIC, TripSpec, write_trip
from peduncle.storage import Storage

from .counts import record


@pytest.fixture(scope="module")
def two_trips(tmp_path_factory):
    """Two simulated trips whose recordings have the same name (same date, other seeds: other
    pixels and stamps), ingested as trips b-train and a-heldout (the held-out one built as test)."""
    base = tmp_path_factory.mktemp("identity")
    trips = {}
    for seed, name in ((1, "b-train"), (2, "a-heldout")):
        spec = TripSpec(cultivars=("ducati",), recordings=1, frames_per_recording=2, seed=seed)
        write_trip(base / name, spec)
        trips[name] = base / name
    storage = Storage(base / "storage")
    for name, split in (("b-train", None), ("a-heldout", "test")):
        folder = trips[name]
        opts = IngestOptions(annotations=str(folder / "annotations"), trip=name)
        assert all(s.ok for s in ingest_paths([folder / "recordings"], storage, opts))
        B.build(storage, fruit_labels=trips["b-train"] / "ground_truth", forced_split=split)
    return storage, trips


def test_the_same_name_in_two_trips_keeps_each_trips_split(two_trips):
    storage, _ = two_trips
    splits = {(r["trip"], r["split"]) for r in storage.read(SPLITS).to_pylist()}
    assert splits == {("b-train", "train"), ("a-heldout", "test")}
    rois = {(r["trip"], r["split"]) for r in storage.read(ROIS).to_pylist()}
    assert rois == splits  # before: every a-heldout RoI said "train" (test data for training)
    record("same-name-two-trips-splits", outcome="ok")


def test_ground_truth_of_two_trips_with_the_same_names_keeps_both(two_trips):
    storage, trips = two_trips
    for folder in trips.values():
        E.ingest_ground_truth(storage, folder / "ground_truth")
    truth = storage.read(GROUND_TRUTH, columns=["trip", "recording", "stamp_ns"]).to_pylist()
    frames = storage.read("frames", columns=["trip", "recording", "stamp_ns"]).to_pylist()
    key = lambda r: (r["trip"], r["recording"], r["stamp_ns"])  # noqa: E731
    # before: one part per name, so the second trip's truth replaced the first's
    assert sorted(map(key, truth)) == sorted(map(key, frames))
    E.ingest_ground_truth(storage, trips["a-heldout"] / "ground_truth", trip="a-heldout")
    again = storage.read(GROUND_TRUTH, columns=["trip", "recording", "stamp_ns"]).to_pylist()
    assert sorted(map(key, again)) == sorted(map(key, truth))  # a rerun replaces, never adds
    record("same-name-two-trips-truth", outcome="ok")


def test_the_same_bytes_under_two_names_are_ingested_once_and_said_so(tmp_path, capsys):
    write_trip(tmp_path / "trip", TripSpec(cultivars=("ducati",), recordings=1, seed=1))
    recordings = tmp_path / "trip" / "recordings"
    [original] = recordings.glob("*.mcap")
    shutil.copy(original, recordings / "zz_backup_copy.mcap")
    storage = tmp_path / "storage"
    args = ["ingest", str(recordings), "--annotations", str(tmp_path / "trip" / "annotations")]
    assert main([*args, "--storage", str(storage)]) == 0
    assert "1 duplicate(s) not ingested again" in capsys.readouterr().out
    frames = Storage(storage).read("frames", columns=["recording", "labels"]).to_pylist()
    # before: the copy's rows replaced the original's, unlabelled, under the copy's name
    assert {r["recording"] for r in frames} == {original.stem}
    assert all(r["labels"] is not None for r in frames)
    assert main([*args, "--storage", str(storage), "--json"]) == 0  # a rerun: the same rule
    said = json.loads(capsys.readouterr().out)
    status = {Path(r["file"]).name: r["status"] for r in said["recordings"]}
    assert status == {original.name: "ok", "zz_backup_copy.mcap": "duplicate"}
    record("same-bytes-two-names", outcome="ok")


def test_of_the_same_bytes_the_file_named_as_stored_is_ingested(tmp_path, capsys):
    """Sweep 14, V4: a backup copy sorting before the stored recording was ingested first and
    renamed it; the real file was then its duplicate, and its corrected masks were never applied
    (the labels kept were the old ones, with no word of the folder unused)."""
    write_trip(tmp_path / "trip", TripSpec(cultivars=("ducati",), recordings=1, seed=1))
    [original] = (tmp_path / "trip" / "recordings").glob("*.mcap")
    storage = str(tmp_path / "storage")
    first = str(tmp_path / "trip" / "annotations")
    assert main(["ingest", str(original), "--annotations", first, "--storage", storage]) == 0
    corrected = tmp_path / "corrected"
    shutil.copytree(first, corrected)
    mask_path = sorted((corrected / original.stem).glob("*.png"))[0]
    mask = cv2.imread(str(mask_path), cv2.IMREAD_UNCHANGED)
    assert set(np.unique(mask)) <= {0, 1, 2}
    fixed = mask.copy()
    fixed[:40, :60] = 1  # one region relabelled
    assert not np.array_equal(fixed, mask)
    assert cv2.imwrite(str(mask_path), fixed)
    both = tmp_path / "both"
    both.mkdir()
    shutil.copy(original, both / original.name)
    shutil.copy(original, both / "backup.mcap")  # the same bytes, sorting first
    capsys.readouterr()
    args = ["ingest", str(both), "--annotations", str(corrected), "--storage", storage, "--json"]
    assert main(args) == 0
    said = json.loads(capsys.readouterr().out)
    status = {Path(r["file"]).name: r["status"] for r in said["recordings"]}
    assert status == {original.name: "ok", "backup.mcap": "duplicate"}
    rows = Storage(storage).read(FRAMES, columns=["recording", "stamp_ns", "labels"]).to_pylist()
    assert {r["recording"] for r in rows} == {original.stem}  # before: backup
    [row] = [r for r in rows if r["stamp_ns"] == int(mask_path.stem)]
    labels = cv2.imdecode(np.frombuffer(row["labels"], np.uint8), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(labels, fixed)  # before: the old mask was kept
    record("same-bytes-stored-name-wins", outcome="ok")


def test_of_the_same_bytes_the_file_with_annotations_is_ingested(tmp_path, capsys):
    """Sweep 15, W4: of two copies (a.mcap, b.mcap) in a fresh storage, masks only under b/:
    a was ingested unlabelled, b's masks dropped without a word."""
    write_trip(tmp_path / "trip", TripSpec(cultivars=("ducati",), recordings=1, seed=1))
    [original] = (tmp_path / "trip" / "recordings").glob("*.mcap")
    both, masks = tmp_path / "both", tmp_path / "masks"
    both.mkdir()
    for name in ("a", "b"):
        shutil.copy(original, both / f"{name}.mcap")
    shutil.copytree(tmp_path / "trip" / "annotations" / original.stem, masks / "b")
    shutil.copytree(masks / "b", masks / "c")  # a third copy's: not applied, said
    shutil.copy(original, both / "c.mcap")
    storage = str(tmp_path / "storage")
    args = ["ingest", str(both), "--annotations", str(masks), "--storage", storage, "--json"]
    assert main(args) == 0
    said = json.loads(capsys.readouterr().out)
    by = {Path(r["file"]).name: r for r in said["recordings"]}
    assert {n: r["status"] for n, r in by.items()} == {
        "a.mcap": "duplicate",
        "b.mcap": "ok",
        "c.mcap": "duplicate",
    }
    assert "annotation folder" not in by["a.mcap"]["error"]
    assert (
        "its annotation folder" in by["c.mcap"]["error"]
        and "is not applied" in by["c.mcap"]["error"]
    )
    rows = Storage(storage).read(FRAMES, columns=["recording", "labels"]).to_pylist()
    assert {r["recording"] for r in rows} == {"b"}
    assert all(r["labels"] is not None for r in rows)  # before: a, 0 labelled
    record("same-bytes-annotated-name-wins", outcome="ok")


@pytest.mark.parametrize("name", ["x-3f", "ducati-41f"])
def test_a_cultivar_named_like_a_size_variant_is_refused(name, tmp_path):
    """Before: cultivar x-3f's model and cultivar x's 3-frame model were both colour-only-x-3f."""
    from peduncle.names import check_slug

    with pytest.raises(ValueError, match="ends like a training-set size"):
        check_slug("cultivar", name)
    assert check_slug("cultivar", "x-3") == "x-3" and check_slug("site", name) == name
    images = tmp_path / "img"
    images.mkdir()
    with pytest.raises(ValueError, match="training-set size"):
        ingest_images(
            images, images / "labels.csv", Storage(tmp_path / "s"), cultivar=name, trip="t"
        )


def test_a_held_out_recording_moved_to_another_trip_stays_held_out(sim_trip, tmp_path, capsys):
    """Sweep 3, G1: the splits were keyed by (cultivar, trip, name) alone, so a test recording
    re-ingested into another trip came back as new and went to training (its old test row left)."""
    store = str(tmp_path / "st")
    write_trip(tmp_path / "train", TripSpec(cultivars=("ducati",), recordings=1, seed=7))
    train = ["--storage", store, "--annotations", str(tmp_path / "train" / "annotations")]
    assert main(["ingest", str(tmp_path / "train" / "recordings"), "--trip", "t", *train]) == 0
    truth = str(tmp_path / "train" / "ground_truth")
    assert main(["build", "--fruit-labels", truth, "--storage", store]) == 0  # the pepper model
    common = ["--storage", store, "--annotations", str(sim_trip / "annotations")]
    recordings = str(sim_trip / "recordings")
    assert main(["ingest", recordings, "--trip", "held", *common]) == 0
    assert main(["build", "--trip", "held", "--split", "test", "--storage", store]) == 0
    capsys.readouterr()
    assert main(["ingest", recordings, "--trip", "moved", *common]) == 0
    # sweep 12: the move was unsaid (the old trip lost the recording without a word)
    assert "moved from ducati/held to ducati/moved" in " ".join(capsys.readouterr().err.split())
    assert main(["build", "--storage", store]) == 0
    storage = Storage(store)
    splits = {(r["trip"], r["split"]) for r in storage.read(SPLITS).to_pylist()}
    assert ("moved", "test") in splits and ("moved", "train") not in splits
    rois = {(r["trip"], r["split"]) for r in storage.read(ROIS).to_pylist()}
    assert rois == {("t", "train"), ("moved", "test")}
    # sweep 4, H1: a re-export (other bytes, the same frames) into yet another trip went to
    # training (test F1 0.353 -> 0.448 in the sweep): its name and stamps keep the split
    from .test_reingest import reexport

    [rec] = (sim_trip / "recordings").glob("*.mcap")
    again = reexport(rec, tmp_path / "reexp" / rec.name)
    assert main(["ingest", str(again), "--trip", "again", "--storage", store]) == 0
    assert main(["build", "--storage", store]) == 0
    rois = {(r["trip"], r["split"]) for r in storage.read(ROIS).to_pylist()}
    assert rois == {("t", "train"), ("moved", "test"), ("again", "test")}
    # a trimmed copy (its first frame cut) under another name: neither its bytes nor its name and
    # stamps match, but its frames are the held-out recording's: they stay held out
    frames = storage.read(FRAMES, columns=["trip", "stamp_ns"]).to_pylist()
    stamps = sorted(r["stamp_ns"] for r in frames if r["trip"] == "again")
    trimmed = reexport(rec, tmp_path / "trim" / "renamed_copy.mcap", since_ns=stamps[1] - 1)
    assert main(["ingest", str(trimmed), "--trip", "trimmed", "--storage", store]) == 0
    assert main(["build", "--storage", store]) == 0
    rois = {(r["trip"], r["split"]) for r in storage.read(ROIS).to_pylist()}
    assert ("trimmed", "test") in rois and ("trimmed", "train") not in rois
    # another scene on the same clock (stamps repeat on a simulated clock): a new recording
    other = reexport(
        rec, tmp_path / "other" / "other_scene.mcap", other_pixels=(COLOUR_TOPIC, DEPTH_TOPIC)
    )
    assert main(["ingest", str(other), "--trip", "other", "--storage", store]) == 0
    assert main(["build", "--storage", store]) == 0
    rois = {(r["trip"], r["split"]) for r in storage.read(ROIS).to_pylist()}
    assert ("other", "train") in rois and ("other", "test") not in rois
    # sweep 7, N2: a renamed copy whose colour was re-encoded (to JPEG): its depth is the same
    jpeg = reexport(rec, tmp_path / "jpeg" / "jpeg_copy.mcap", other_pixels=(COLOUR_TOPIC,))
    assert main(["ingest", str(jpeg), "--trip", "jpeg", "--storage", store]) == 0
    assert main(["build", "--storage", store]) == 0
    rois = {(r["trip"], r["split"]) for r in storage.read(ROIS).to_pylist()}
    assert ("jpeg", "test") in rois and ("jpeg", "train") not in rois
    record("held-out-moved-to-another-trip", outcome="ok")


def test_images_re_imported_with_other_bytes_replace_the_earlier_ones(tmp_path, capsys):
    """Sweep 4, H4: ingest-images of the same names with new bytes (edited, or only re-saved)
    in the same cultivar and trip kept both: every image twice in frames, RoIs, detections."""
    from tests.colour_images import write_labelled_images

    store = str(tmp_path / "st")
    for seed in (0, 1):  # the same names, other pixels
        folder = write_labelled_images(tmp_path / f"img{seed}", 3, seed=seed)
        argv = ["ingest-images", str(folder), "--labels", str(folder / "labels.csv")]
        assert main([*argv, "--cultivar", "c", "--trip", "t", "--storage", store]) == 0
    err = " ".join(capsys.readouterr().err.split())
    assert "replaces the earlier bytes of 3 image(s) of the same name (im0; im1; im2)" in err
    frames = Storage(store).read("frames", columns=["recording", "colour"]).to_pylist()
    assert sorted(r["recording"] for r in frames) == ["im0", "im1", "im2"]  # before: 6 rows
    new = {p.stem: p.read_bytes() for p in (tmp_path / "img1").glob("*.png")}
    assert all(r["colour"] == new[r["recording"]] for r in frames)
    assert main([*argv, "--cultivar", "c", "--trip", "t", "--storage", store]) == 0  # again
    assert "replaces" not in capsys.readouterr().err  # the same bytes: nothing replaced
    assert Storage(store).read("frames", columns=["trip"]).num_rows == 3
    record("images-reimported-replace", outcome="ok")


def test_two_files_of_one_ingest_under_one_name_never_replace_each_other(tmp_path, capsys):
    """Sweep 5, K9: `ingest a/run_000.mcap b/run_000.mcap --trip t` (two robots' SD cards) said
    both "ok" and "6 frames written"; the second replaced the first: 3 frames stored, exit 0."""
    for seed, name in ((1, "a"), (2, "b")):
        write_trip(
            tmp_path / f"trip{seed}", TripSpec(cultivars=("ducati",), recordings=1, seed=seed)
        )
        [rec] = (tmp_path / f"trip{seed}" / "recordings").glob("*.mcap")
        (tmp_path / name).mkdir()
        shutil.copy(rec, tmp_path / name / "run_000.mcap")
    store = str(tmp_path / "st")
    files = [str(tmp_path / n / "run_000.mcap") for n in ("a", "b")]
    assert main(["--json", "ingest", *files, "--trip", "t", "--storage", store]) == 1
    said = {
        Path(r["file"]).parent.name: r for r in json.loads(capsys.readouterr().out)["recordings"]
    }
    assert said["a"]["status"] == "ok" and said["b"]["status"] == "failed"
    assert "was ingested from" in said["b"]["error"] and "rename one" in said["b"]["error"]
    frames = Storage(store).read("frames", columns=["recording_sha256"]).to_pylist()
    assert len(frames) == said["a"]["frames"]  # the first file's frames are all there
    # a later run with the second file is a re-export or a new recording of that name: replaced
    assert main(["ingest", files[1], "--trip", "t", "--storage", store]) == 0
    record("two-files-one-name-one-run", outcome="error")


def test_a_stored_image_copied_under_another_name_keeps_its_name_and_labels(tmp_path, capsys):
    """Sweep 6b, M5: backup_0.png (the bytes of the stored, labelled im0.png) ingested in a later
    call replaced im0 and its labels (exit 0); the same bytes into another trip left the first
    trip one image short without a word."""
    from tests.colour_images import write_labelled_images

    folder = write_labelled_images(tmp_path / "img", 2)
    store = str(tmp_path / "st")
    argv = ["ingest-images", str(folder), "--labels", str(folder / "labels.csv")]
    assert main([*argv, "--cultivar", "c", "--trip", "t", "--storage", store]) == 0
    copies = tmp_path / "copies"
    copies.mkdir()
    shutil.copy(folder / "im0.png", copies / "backup_0.png")
    shutil.copy(folder / "im1.png", copies / "im1.png")
    labels = copies / "labels.csv"  # the copy labelled under its own name
    labels.write_text((folder / "labels.csv").read_text().replace("im0.png", "backup_0.png"))
    more = ["--json", "ingest-images", str(copies), "--labels", str(labels)]
    capsys.readouterr()
    assert main([*more, "--cultivar", "c", "--trip", "t", "--storage", store]) == 1
    # N6: the refused copy is not counted (it once counted among the labelled)
    summary = json.loads(capsys.readouterr().out)
    assert (summary["images"], summary["labelled"], summary["unlabelled"]) == (1, 1, 0)
    rows = Storage(store).read(FRAMES, columns=["recording", "labels"]).to_pylist()
    assert sorted((r["recording"], r["labels"] is not None) for r in rows) == [
        ("im0", True),
        ("im1", True),
    ]
    reasons = " ".join(r["reason"] for r in Storage(store).read("ingest_errors").to_pylist())
    assert "the same bytes as the stored image 'im0': not ingested again" in reasons
    capsys.readouterr()
    assert main([*argv, "--cultivar", "c", "--trip", "u", "--storage", store]) == 0
    said = " ".join(capsys.readouterr().err.split())
    assert "2 image(s) were stored under another cultivar or trip and move here" in said
    record("stored-image-copied-under-another-name", outcome="error")


def test_ground_truth_follows_a_recording_moved_or_renamed(sim_trip, tmp_path, capsys):
    """Sweep 13, U2/U6: a recording moved to another trip (or copied under another name and
    ingested again) left its ground truth behind: the new trip said it had no truth, and the
    rename was unsaid."""
    store = tmp_path / "st"
    common = ["--storage", str(store), "--annotations", str(sim_trip / "annotations")]
    [rec] = (sim_trip / "recordings").glob("*.mcap")
    assert main(["ingest", str(rec), "--trip", "held", *common]) == 0
    storage = Storage(store)
    E.ingest_ground_truth(storage, sim_trip / "ground_truth")

    def truth():
        rows = storage.read(GROUND_TRUTH, columns=["trip", "recording", "stamp_ns"]).to_pylist()
        return sorted((r["trip"], r["recording"], r["stamp_ns"]) for r in rows)

    before = truth()
    assert {t for t, _, _ in before} == {"held"} and len(before) == 3
    capsys.readouterr()
    assert main(["ingest", str(rec), "--trip", "moved", *common]) == 0
    assert truth() == [("moved", name, stamp) for _, name, stamp in before]
    copy = tmp_path / "copy" / "renamed_run.mcap"
    copy.parent.mkdir()
    shutil.copy(rec, copy)
    assert main(["ingest", str(copy), "--trip", "moved", "--storage", str(store)]) == 0
    said = " ".join(capsys.readouterr().err.split())
    assert "moved from ducati/held to ducati/moved" in said
    assert f"renamed from {rec.stem} to renamed_run" in said
    assert truth() == [("moved", "renamed_run", stamp) for _, _, stamp in before]
    labelled = storage.read(FRAMES, columns=["recording", "labels"]).to_pylist()
    assert {r["recording"] for r in labelled} == {"renamed_run"}
    assert all(r["labels"] is not None for r in labelled)
    record("moved-or-renamed-recording-truth", outcome="ok")


@pytest.fixture(scope="module")
def trained_and_held_out(sim_trip, tmp_path_factory):
    """A store of two trips: `trained` (seed 11, built as train) and `heldout` (`sim_trip`,
    built as test); each test copies it."""
    base = tmp_path_factory.mktemp("held-out-store")
    write_trip(base / "other", TripSpec(cultivars=("ducati",), recordings=1, seed=11))
    store = str(base / "st")
    for trip, folder, split in (
        ("trained", base / "other", "train"),  # first: the pepper model trains on it
        ("heldout", sim_trip, "test"),
    ):
        argv = ["ingest", str(folder / "recordings"), "--trip", trip]
        assert main([*argv, "--annotations", str(folder / "annotations"), "--storage", store]) == 0
        gt = ["--fruit-labels", str(folder / "ground_truth")]
        assert main(["build", "--trip", trip, "--split", split, *gt, "--storage", store]) == 0
    return base


def _copy_store(base: Path, tmp_path: Path) -> tuple[str, Storage]:
    store = shutil.copytree(base / "st", tmp_path / "st")
    return str(store), Storage(store)


def _write_images(folder: Path, frames: list[dict], level: int = 9, jpeg: int = 0) -> Path:
    """Each of `frames` (rows with `name` and `colour`) written out as `<name>.png` by another
    PNG encoder (other bytes, the same pixels; `level`: its compression), or as `<name>.jpg` at
    quality `jpeg` (other pixels too), with a VIA labels file of one fruit box each."""
    from tests.colour_images import HEADER, _csv_json

    folder.mkdir(parents=True)
    rows = [HEADER]
    for r in frames:
        pixels = cv2.imdecode(np.frombuffer(r["colour"], np.uint8), cv2.IMREAD_COLOR)
        name = f"{r['name']}.jpg" if jpeg else f"{r['name']}.png"
        options = [cv2.IMWRITE_JPEG_QUALITY, jpeg] if jpeg else [cv2.IMWRITE_PNG_COMPRESSION, level]
        cv2.imwrite(str(folder / name), pixels, options)
        assert (folder / name).read_bytes() != r["colour"]  # not byte for byte
        box = {"name": "rect", "x": 200, "y": 150, "width": 120, "height": 120}
        rows.append(f"{name},1,{{}},1,0,{_csv_json(box)},{_csv_json({'Type': 'fruit'})}\n")
    (folder / "labels.csv").write_text("".join(rows))
    return folder


def _late_images(tmp_path: Path) -> list[dict]:
    """A new recording simulated into `tmp_path/late` (3 frames, not stored) and its first two
    frames as rows to write out as images `frame_0`, `frame_1`."""
    spec = TripSpec(cultivars=("ducati",), recordings=1, frames_per_recording=3, seed=13)
    write_trip(tmp_path / "late", spec)
    scratch = Storage(tmp_path / "scratch")
    ingest_paths([tmp_path / "late" / "recordings"], scratch, IngestOptions())
    frames = scratch.read(FRAMES, columns=["colour"]).to_pylist()[:2]
    return [{**f, "name": f"frame_{i}"} for i, f in enumerate(frames)]


def _ingest_images(folder: Path, trip: str, store: str) -> None:
    argv = ["ingest-images", str(folder), "--labels", str(folder / "labels.csv")]
    assert main([*argv, "--cultivar", "ducati", "--trip", trip, "--storage", store]) == 0


def _splits(storage: Storage, trip: str) -> dict[str, str]:
    return {
        r["recording"]: r["split"] for r in storage.read(SPLITS).to_pylist() if r["trip"] == trip
    }


def test_frames_written_out_as_images_keep_their_recordings_split(
    trained_and_held_out, tmp_path, capsys
):
    """Sweep 15, W1: a held-out trip's frames written out as PNGs (other bytes: another
    encoder), labelled and ingested with ingest-images into another trip, were split as new
    recordings: some went to training, and the held-out report still said "held out"; a
    training trip's frames drawn into test the same way."""
    store, storage = _copy_store(trained_and_held_out, tmp_path)
    frames = storage.read(FRAMES, columns=["trip", "stamp_ns", "colour"]).to_pylist()
    for r in frames:
        r["name"] = f"{r['trip']}_{r['stamp_ns']}"
    _ingest_images(_write_images(tmp_path / "images", frames), "labelled", store)
    capsys.readouterr()
    assert main(["build", "--trip", "labelled", "--storage", store]) == 0
    said = " ".join(capsys.readouterr().err.split())
    assert f"{len(frames)} new recording(s) or image(s) hold frames of stored recordings" in said
    assert "takes test from ducati/heldout/" in said
    split_of = {r["name"]: "test" if r["trip"] == "heldout" else "train" for r in frames}
    assert _splits(storage, "labelled") == split_of  # before: drawn afresh, some into train
    record("frames-written-out-as-images", outcome="ok")


def test_a_held_out_name_given_a_training_frames_pixels_becomes_training_data(
    trained_and_held_out, tmp_path, capsys
):
    """Sweep 17, Y1: img_a, written out from a held-out frame, took test; re-exported under
    the same name from a training frame (numbered exports of two trips), it stayed test, unsaid:
    a frame the models learnt from was scored as held out."""
    store, storage = _copy_store(trained_and_held_out, tmp_path)
    frames = storage.read(FRAMES, columns=["trip", "colour"]).to_pylist()
    held = next(r for r in frames if r["trip"] == "heldout")
    trained = next(r for r in frames if r["trip"] == "trained")
    _ingest_images(_write_images(tmp_path / "a", [{**held, "name": "img_a"}]), "t3", store)
    assert main(["build", "--trip", "t3", "--storage", store]) == 0
    assert _splits(storage, "t3") == {"img_a": "test"}
    _ingest_images(_write_images(tmp_path / "b", [{**trained, "name": "img_a"}]), "t3", store)
    capsys.readouterr()
    assert main(["build", "--trip", "t3", "--storage", store]) == 0
    said = " ".join(capsys.readouterr().err.split())
    assert "ducati/t3/img_a says test, keeps train" in said
    assert _splits(storage, "t3") == {"img_a": "train"}  # before: test
    record("held-out-name-given-training-pixels", outcome="ok")


def test_a_held_out_recording_whose_frames_trained_as_jpeg_copies_is_said_not_held_out(
    trained_and_held_out, tmp_path, capsys
):
    """Sweep 22, D3: frames of a recording saved as JPEG (quality 97, as labelling tools take
    them), labelled and trained on, then the recording held out: its pixels are not the
    copies', and everything called the figures held out. A perceptual hash of each frame
    (`frames.colour_phash`) finds such copies."""
    store, storage = _copy_store(trained_and_held_out, tmp_path)
    images = _late_images(tmp_path)
    _ingest_images(_write_images(tmp_path / "img", images, jpeg=97), "t3", store)
    assert main(["build", "--trip", "t3", "--split", "train", "--storage", store]) == 0
    assert main(["train", "--model", "colour-only", "--storage", store]) == 0
    late = ["--annotations", str(tmp_path / "late" / "annotations")]
    argv = ["ingest", str(tmp_path / "late" / "recordings"), "--trip", "t4", *late]
    assert main([*argv, "--storage", store]) == 0
    assert main(["build", "--trip", "t4", "--split", "test", "--storage", store]) == 0
    assert main(["detect", "--model", "colour-only-all", "--trip", "t4", "--storage", store]) == 0
    capsys.readouterr()
    gt = ["--ground-truth", str(tmp_path / "late" / "ground_truth")]
    assert main(["evaluate", "--trip", "t4", *gt, "--storage", store]) == 0
    said = " ".join(capsys.readouterr().err.split())
    assert "1 of the 1 test recording(s) were in this model's training or validation" in said
    # trained again, now that the recording is stored: train says so too
    assert main(["train", "--model", "colour-only", "--seed", "1", "--storage", store]) == 0
    said = " ".join(capsys.readouterr().err.split())
    assert "hold frames this model trained on, pixel for pixel or nearly (lossy copies)" in said
    record("jpeg-copies-of-held-out-frames-trained-on", outcome="ok")


def test_a_jpeg_copy_of_a_training_recording_under_a_held_out_name_stays_training_data(
    trained_and_held_out, tmp_path, capsys
):
    """Sweep 17, Y2: a training recording re-exported with JPEG colour (its depth byte for
    byte) and named as a held-out recording replaced it and was scored as test data (filtered
    F1 0.305 -> 0.389), unsaid: the fourteenth sweep's V5 fix covered identical bytes only."""
    store, storage = _copy_store(trained_and_held_out, tmp_path)
    spec = TripSpec(cultivars=("ducati",), recordings=1, seed=11, colour="jpeg")
    write_trip(tmp_path / "jpeg", spec)
    [copy] = (tmp_path / "jpeg" / "recordings").glob("*.mcap")
    [held] = _splits(storage, "heldout")
    (tmp_path / "late").mkdir()
    shutil.copy(copy, tmp_path / "late" / f"{held}.mcap")
    assert main(["ingest", str(tmp_path / "late"), "--trip", "heldout", "--storage", store]) == 0
    capsys.readouterr()
    assert main(["build", "--storage", store]) == 0
    said = " ".join(capsys.readouterr().err.split())
    assert f"ducati/heldout/{held} says test, keeps train" in said
    assert _splits(storage, "heldout") == {held: "train"}  # before: test
    record("jpeg-copy-of-training-under-held-out-name", outcome="ok")


def test_a_late_recording_of_a_held_out_trip_stays_held_out_when_an_image_of_it_trained(
    trained_and_held_out, tmp_path, capsys
):
    """Sweep 17, Y4: a frame of a recording written out as an image and drawn into training,
    then the recording ingested into the all-test trip: it took the image's train split over
    the trip's test (the sixteenth sweep's X3 rule lost to a random draw)."""
    store, storage = _copy_store(trained_and_held_out, tmp_path)
    spec = TripSpec(cultivars=("ducati",), recordings=1, seed=13, trip="late")
    write_trip(tmp_path / "late", spec)
    scratch = Storage(tmp_path / "scratch")
    ingest_paths([tmp_path / "late" / "recordings"], scratch, IngestOptions())
    frame = scratch.read(FRAMES, columns=["colour"]).to_pylist()[0]
    _ingest_images(_write_images(tmp_path / "img", [{**frame, "name": "frame_0001"}]), "t3", store)
    assert main(["build", "--trip", "t3", "--storage", store]) == 0
    assert _splits(storage, "t3") == {"frame_0001": "train"}  # one image: drawn train
    argv = ["ingest", str(tmp_path / "late" / "recordings"), "--trip", "heldout"]
    assert main([*argv, "--storage", store]) == 0
    capsys.readouterr()
    assert main(["build", "--storage", store]) == 0
    said = " ".join(capsys.readouterr().err.split())
    assert "are held out too" in said
    assert set(_splits(storage, "heldout").values()) == {"test"}  # before: the late one train
    record("late-recording-with-a-trained-image", outcome="ok")


def test_a_held_out_trip_whose_frames_trained_as_images_stays_held_out_and_is_said(
    trained_and_held_out, tmp_path, capsys
):
    """Sweep 18, Z1: frames of a recording written out as images and drawn into training, then
    the recording ingested into a new trip built with `--split test`: it went to train ("already
    have a split ... ingest them into another trip"). Z2: held out instead, a model trained on
    those images scored it as held out (`not_held_out: []`, evaluate silent)."""
    store, storage = _copy_store(trained_and_held_out, tmp_path)
    images = _late_images(tmp_path)
    _ingest_images(_write_images(tmp_path / "img", images), "t3", store)
    assert main(["build", "--trip", "t3", "--storage", store]) == 0
    assert _splits(storage, "t3") == {"frame_0": "train", "frame_1": "train"}
    late = ["--annotations", str(tmp_path / "late" / "annotations")]
    argv = ["ingest", str(tmp_path / "late" / "recordings"), "--trip", "t4", *late]
    assert main([*argv, "--storage", store]) == 0
    capsys.readouterr()
    assert main(["build", "--trip", "t4", "--split", "test", "--storage", store]) == 0
    said = " ".join(capsys.readouterr().err.split())
    assert set(_splits(storage, "t4").values()) == {"test"}  # before: train
    assert "already have a split" not in said
    assert "1 new recording(s) or image(s) hold frames of less held-out recordings" in said
    # every image holding its frames (sweep 19, A5: the first only)
    assert "(test) holds frames of ducati/t3/frame_0, ducati/t3/frame_1" in said
    # a model trained on the images: its figures on t4 are not held out, and said (by train
    # too: sweep 19, A7)
    capsys.readouterr()
    assert main(["train", "--model", "colour-only", "--storage", store]) == 0
    said = " ".join(capsys.readouterr().err.split())
    assert "1 held-out recording(s) hold frames this model trained on, pixel for pixel" in said
    assert "ducati/t4/ducati_cleveland_2026-03-02_r00 (test)" in said
    assert main(["detect", "--model", "colour-only-all", "--trip", "t4", "--storage", store]) == 0
    capsys.readouterr()
    gt = ["--ground-truth", str(tmp_path / "late" / "ground_truth")]
    assert main(["evaluate", "--trip", "t4", *gt, "--storage", store]) == 0
    said = " ".join(capsys.readouterr().err.split())
    assert "were in this model's training or validation data (the same bytes or frames" in said
    assert main(["report", "--trip", "t4", "--storage", store]) == 0
    summary = json.loads((Path(store) / "reports" / "t4" / "summary.json").read_text())
    [line] = summary["not_held_out"]
    assert line.startswith(
        "colour-only-all's figures are not held out: 1 of the 1 recording(s) of the test split"
    )
    # and marked beyond the trip's pages (sweep 20, B3: the index, trends, headline.csv)
    assert summary["not_held_out_models"] == ["colour-only-all"]
    reports = Path(store) / "reports"
    headline = (reports / "t4" / "headline.csv").read_text().splitlines()
    assert headline[0].endswith(",not_held_out")
    assert all(r.endswith(",yes") for r in headline[1:] if ",colour-only-all," in r)
    assert "colour-only-all (not held out: see its report)" in (reports / "index.html").read_text()
    trend = (reports / "_trends" / "all.html").read_text()
    assert "(not held out: it learnt from some of these frames)" in trend
    # retrained (another version) and scored again, the trip not reported since: its trend row
    # is still marked (sweep 21, C2: the mark came from the older report alone)
    from peduncle.report.trends import trend_rows

    assert main(["train", "--model", "colour-only", "--seed", "3", "--storage", store]) == 0
    assert main(["detect", "--model", "colour-only-all", "--trip", "t4", "--storage", store]) == 0
    assert main(["evaluate", "--trip", "t4", *gt, "--storage", store]) == 0
    summaries = {"t4": summary}  # the report of the first version
    [row] = [r for r in trend_rows(storage, "test", summaries)["all"]["colour-only-all"]]
    assert row["not_held_out"] is True  # before: False, unmarked
    # the images saved again (other bytes, the same pixels) and re-imported: the model still
    # learnt those frames (sweep 19, A1: evaluate and the report said nothing once the bytes it
    # trained on were gone)
    again = _write_images(tmp_path / "again", images, level=1)
    assert (again / "frame_0.png").read_bytes() != (tmp_path / "img" / "frame_0.png").read_bytes()
    _ingest_images(again, "t3", store)
    capsys.readouterr()
    assert main(["evaluate", "--trip", "t4", *gt, "--storage", store]) == 0
    said = " ".join(capsys.readouterr().err.split())
    assert "were in this model's training or validation data (the same bytes or frames" in said
    assert main(["report", "--trip", "t4", "--storage", store]) == 0
    summary = json.loads((Path(store) / "reports" / "t4" / "summary.json").read_text())
    assert len(summary["not_held_out"]) == 1
    # the model's folder gone: unknown, not held out (C4: shown as held out)
    shutil.move(Path(store) / "models" / "colour-only-all", tmp_path / "gone")
    [row] = [r for r in trend_rows(storage, "test", summaries)["all"]["colour-only-all"]]
    assert row["not_held_out"] is None
    assert main(["report", "--trip", "t4", "--storage", store]) == 0
    summary = json.loads((Path(store) / "reports" / "t4" / "summary.json").read_text())
    assert summary["held_out_unknown_models"] == ["colour-only-all"]
    headline = (reports / "t4" / "headline.csv").read_text().splitlines()
    assert all(r.endswith(",unknown") for r in headline[1:] if ",colour-only-all," in r)
    index = (reports / "index.html").read_text()
    assert "colour-only-all (held out: unknown, the model is no longer stored)" in index
    record("held-out-trip-whose-frames-trained-as-images", outcome="ok")


def test_a_late_recording_of_a_held_out_trip_whose_splits_part_is_lost_is_held_out(
    trained_and_held_out, tmp_path, capsys
):
    """Sweep 18, Z4: the splits part of an all-test trip deleted (as `trips` advises for a
    damaged one), then a late recording ingested into it: drawn afresh (into validation or
    train), unsaid; the stored recordings' split, restored from their rows, did not count."""
    store, storage = _copy_store(trained_and_held_out, tmp_path)
    for f in (Path(store) / "datasets" / "splits").glob("*/trip=heldout/*.parquet"):
        f.unlink()
    spec = TripSpec(("ducati",), recordings=3, frames_per_recording=1, seed=17, trip="late")
    write_trip(tmp_path / "late", spec)
    argv = ["ingest", str(tmp_path / "late" / "recordings"), "--trip", "heldout"]
    assert main([*argv, "--storage", store]) == 0
    capsys.readouterr()
    assert main(["build", "--storage", store]) == 0
    said = " ".join(capsys.readouterr().err.split())
    assert "are held out too" in said
    assert set(_splits(storage, "heldout").values()) == {"test"}  # before: some drawn afresh
    record("late-recording-of-a-held-out-trip-without-its-splits", outcome="ok")


def test_a_training_recording_copied_into_a_held_out_trip_stays_training_data(
    trained_and_held_out, tmp_path, capsys
):
    """The bytes of a training recording under a new name in a new trip built with `--split
    test`: the whole recording was trained on, so it keeps train (unlike a recording of which
    only some frames were images, above), said as taking it from where it is stored."""
    store, storage = _copy_store(trained_and_held_out, tmp_path)
    [name] = _splits(storage, "trained")
    (tmp_path / "copy").mkdir()
    src = next(Path(trained_and_held_out).glob("other/recordings/*.mcap"))
    shutil.copy(src, tmp_path / "copy" / "renamed.mcap")
    argv = ["ingest", str(tmp_path / "copy"), "--trip", "t9", "--storage", store]
    assert main(argv) == 0  # the same bytes: moved and renamed
    capsys.readouterr()
    assert main(["build", "--trip", "t9", "--split", "test", "--storage", store]) == 0
    said = " ".join(capsys.readouterr().err.split())
    assert _splits(storage, "t9") == {"renamed": "train"}
    # one recording moved and renamed, not another's frames (sweep 22, D5)
    assert (
        f"ducati/t9/renamed takes train from ducati/trained/{name} (the same bytes, moved" in said
    )


def test_an_image_and_a_recording_of_one_name_in_one_trip_are_refused(
    trained_and_held_out, tmp_path, capsys
):
    """Sweep 19, A3: an image named as a recording of its cultivar and trip was kept beside it,
    and the two shared one splits row (a split is known by the name): build refused with a
    false message, and after its advice the image took the recording's test split. Whichever
    comes second is refused, naming the other."""
    store, storage = _copy_store(trained_and_held_out, tmp_path)
    [held] = _splits(storage, "heldout")
    frame = storage.read(FRAMES, columns=["colour"]).to_pylist()[0]
    folder = _write_images(tmp_path / "img", [{**frame, "name": held}])
    argv = ["ingest-images", str(folder), "--labels", str(folder / "labels.csv")]
    capsys.readouterr()
    main([*argv, "--cultivar", "ducati", "--trip", "heldout", "--storage", store])
    said = " ".join(capsys.readouterr().err.split())
    assert f"'{held}' is the name of a recording stored in ducati/heldout: not ingested" in said
    names = [
        r["recording"]
        for r in storage.read(FRAMES, columns=["recording", "source"]).to_pylist()
        if r["source"] == "images"
    ]
    assert names == []  # before: the image beside the recording
    # the other way round: an image first, then a recording of its name
    assert main([*argv, "--cultivar", "ducati", "--trip", "t7", "--storage", store]) == 0
    (tmp_path / "rec").mkdir()
    src = next(Path(trained_and_held_out).glob("other/recordings/*.mcap"))
    shutil.copy(src, tmp_path / "rec" / f"{held}.mcap")
    capsys.readouterr()
    assert main(["ingest", str(tmp_path / "rec"), "--trip", "t7", "--storage", store]) != 0
    said = " ".join(capsys.readouterr().err.split())
    assert "is the name of an image stored there by ingest-images: not ingested" in said


def test_a_late_recording_joins_its_cultivars_held_out_split_in_a_mixed_trip(
    trained_and_held_out, tmp_path, capsys
):
    """Sweep 19, A8: a trip whose ducati recordings are test and mercuno's train (built with
    --cultivar and --split each): a late ducati recording was drawn into train, unsaid (the
    trip's splits were mixed). It joins its cultivar's."""
    store, storage = _copy_store(trained_and_held_out, tmp_path)
    write_trip(tmp_path / "m", TripSpec(cultivars=("mercuno",), recordings=1, seed=19))
    assert (
        main(
            ["ingest", str(tmp_path / "m" / "recordings"), "--trip", "heldout", "--storage", store]
        )
        == 0
    )
    argv = ["build", "--trip", "heldout", "--cultivar", "mercuno", "--split", "train"]
    assert main([*argv, "--storage", store]) == 0
    spec = TripSpec(("ducati",), recordings=1, frames_per_recording=1, seed=23, trip="late")
    write_trip(tmp_path / "late", spec)
    argv = ["ingest", str(tmp_path / "late" / "recordings"), "--trip", "heldout"]
    assert main([*argv, "--storage", store]) == 0
    capsys.readouterr()
    assert main(["build", "--storage", store]) == 0
    said = " ".join(capsys.readouterr().err.split())
    assert "are held out too" in said
    splits = {
        (r["cultivar"], r["split"])
        for r in storage.read(SPLITS).to_pylist()
        if r["trip"] == "heldout"
    }
    assert splits == {("ducati", "test"), ("mercuno", "train")}  # before: a ducati one train


def test_a_model_is_not_said_to_have_learnt_what_it_did_not_score(
    trained_and_held_out, tmp_path, capsys
):
    """Sweep 19, A6: a frame of PFH-SVM's training recording written out as an image into a
    test trip: PFH-SVM passes over images (no depth) and evaluate said nothing, but the report
    called its figures not held out, naming the image (it checked every RoI of the split)."""
    store, storage = _copy_store(trained_and_held_out, tmp_path)
    frame = next(
        r
        for r in storage.read(FRAMES, columns=["trip", "colour"]).to_pylist()
        if r["trip"] == "trained"
    )
    _ingest_images(_write_images(tmp_path / "img", [{**frame, "name": "img_0"}]), "t4", store)
    spec = TripSpec(("ducati",), recordings=1, frames_per_recording=2, seed=29, trip="late")
    write_trip(tmp_path / "late", spec)
    late = ["--annotations", str(tmp_path / "late" / "annotations")]
    assert (
        main(
            [
                "ingest",
                str(tmp_path / "late" / "recordings"),
                "--trip",
                "t4",
                *late,
                "--storage",
                store,
            ]
        )
        == 0
    )
    assert main(["build", "--trip", "t4", "--split", "test", "--storage", store]) == 0
    svm = ["--set", "svm.c_grid=[10.0]", "--set", "svm.gamma_grid=[0.1]"]
    svm += ["--set", "svm.cv_sample_per_class=100", "--set", "svm.sample_per_class=300"]
    assert main([*svm, "train", "--model", "pfh-svm", "--storage", store]) == 0
    assert main([*svm, "detect", "--model", "pfh-svm-all", "--trip", "t4", "--storage", store]) == 0
    gt = ["--ground-truth", str(tmp_path / "late" / "ground_truth")]
    assert main([*svm, "evaluate", "--trip", "t4", *gt, "--storage", store]) == 0
    assert main([*svm, "report", "--trip", "t4", "--storage", store]) == 0
    summary = json.loads((Path(store) / "reports" / "t4" / "summary.json").read_text())
    assert summary["not_held_out"] == []  # before: "... 1 of the 2 test recording(s) ... img_0"


def test_a_recording_replaced_under_its_name_in_another_unicode_form_keeps_its_split(
    trained_and_held_out, tmp_path, capsys
):
    """Sweep 21, C1: ingest knows `récolte` in NFD and in NFC as one recording (the NFC file
    replaced the NFD one's frames), build compared names exactly: the replacement was drawn
    afresh (into train in a trip of mixed splits) and the test row was left behind."""
    import unicodedata

    store, storage = _copy_store(trained_and_held_out, tmp_path)
    spec = TripSpec(("ducati",), recordings=1, frames_per_recording=1, seed=31, trip="late")
    write_trip(tmp_path / "a", spec)
    write_trip(
        tmp_path / "b",
        TripSpec(("ducati",), recordings=1, frames_per_recording=1, seed=37, trip="late"),
    )
    nfd, nfc_ = (unicodedata.normalize(f, "récolte") for f in ("NFD", "NFC"))
    for folder, name in (("a", nfd), ("b", nfc_)):
        [src] = (tmp_path / folder / "recordings").glob("*.mcap")
        (tmp_path / f"in-{folder}").mkdir()
        shutil.copy(src, tmp_path / f"in-{folder}" / f"{name}.mcap")
    argv = ["ingest", str(tmp_path / "in-a"), "--trip", "t6", "--storage", store]
    assert main(argv) == 0
    assert main(["build", "--trip", "t6", "--split", "test", "--storage", store]) == 0
    argv = ["ingest", str(tmp_path / "in-b"), "--trip", "t6", "--storage", store]
    assert main(argv) == 0
    capsys.readouterr()
    assert main(["build", "--trip", "t6", "--storage", store]) == 0
    assert _splits(storage, "t6") == {nfc_: "test"}  # before: the NFD row beside the NFC one
