"""The field-trip run's decisions: inputs of an inbox, new recordings, models to train."""

import shutil

import pytest

from peduncle import fieldtrip as F
from peduncle.ingest.recordings import IngestOptions, ingest_paths
from peduncle.storage import Storage


def test_find_inputs_of_an_inbox(sim_trip, tmp_path):
    (found,) = F.find_trips(str(sim_trip))
    assert len(found.recordings) == 1 and found.recordings[0].endswith(".mcap")
    assert found.annotations == str(sim_trip / "annotations")
    assert found.ground_truth == str(sim_trip / "ground_truth")
    # recordings straight in the inbox, nothing beside them
    flat = tmp_path / "flat"
    flat.mkdir()
    shutil.copy(found.recordings[0], flat)
    (bare,) = F.find_trips(str(flat))
    assert len(bare.recordings) == 1 and bare.annotations is None and bare.ground_truth is None
    with pytest.raises(FileNotFoundError, match="no such directory"):
        F.find_trips(str(tmp_path / "missing"))
    with pytest.raises(ValueError, match="inbox"):
        F.find_trips()


def test_new_recordings_and_their_trips(sim_trip, tmp_path):
    s = Storage(tmp_path / "s")
    hashes = F.content_hashes(F.find_trips(str(sim_trip))[0].recordings)
    assert F.stored_trips(s, hashes) == {}
    assert F.trips_of(s, hashes) == []
    ingest_paths([sim_trip / "recordings"], s, IngestOptions())
    (trip,) = F.trips_of(s, hashes)
    assert F.stored_trips(s, hashes) == dict.fromkeys(hashes, trip)
    assert F.trip_has_frames(s, trip) and not F.trip_has_frames(s, "elsewhere")
    assert F.cultivar_trips(s, "ducati") == [trip] and F.cultivar_trips(s, "mercuno") == []


def test_model_specs_and_what_to_train(tmp_path):
    specs = F.model_specs(None, "all", [41, 74])
    names = [s.name for s in specs]
    assert names == [
        "miniinception-all",
        "pfh-svm-all",
        "miniinception-all-41f",
        "pfh-svm-all-41f",
        "miniinception-all-74f",
        "pfh-svm-all-74f",
    ]
    s = Storage(tmp_path)
    assert F.to_train(s, specs[:2], retrain=False) == specs[:2]  # nothing trained yet
    model = tmp_path / "models" / "pfh-svm-all"
    (model / "v1").mkdir(parents=True)
    (model / "v1" / "manifest.json").write_text('{"name": "pfh-svm-all"}')
    (model / "LATEST").write_text("v1")
    assert F.to_train(s, specs[:2], retrain=False) == specs[:1]
    assert F.to_train(s, specs[:2], retrain=True) == specs[:2]
    assert F.latest_model(s, "pfh-svm", "ducati") == "pfh-svm-all"  # no ducati model: all
    assert F.latest_model(s, "miniinception", "ducati") is None
    with pytest.raises(ValueError, match="unknown detector 'yolo'"):
        F.model_specs(["yolo"])
    # the baseline runs when named
    assert [s.name for s in F.model_specs(["colour-only"], "ducati")] == ["colour-only-ducati"]
    # size variants of some kinds only (the main job's MiniInception pair)
    sized = F.model_specs(["miniinception", "pfh-svm"], "all", [41, 74], ["miniinception"])
    assert [s.name for s in sized] == [
        "miniinception-all",
        "pfh-svm-all",
        "miniinception-all-41f",
        "miniinception-all-74f",
    ]


def _copy_trip(src, dst, annotations=True):
    shutil.copytree(src / "recordings", dst / "recordings")
    if annotations:
        shutil.copytree(src / "annotations", dst / "annotations")
    return dst


def test_an_inbox_of_trip_folders(sim_trip, tmp_path):
    inbox = tmp_path / "inbox"
    _copy_trip(sim_trip, inbox / "trip-a")
    _copy_trip(sim_trip, inbox / "trip-b", annotations=False)
    (inbox / "notes").mkdir()  # no recordings: not a trip
    (inbox / ".partial-upload" / "recordings").mkdir(parents=True)  # hidden: skipped
    (inbox / "README.txt").write_text("uploads")
    trips = F.find_trips(str(inbox))
    assert [t.name for t in trips] == ["trip-a", "trip-b"]
    assert trips[0].annotations == str(inbox / "trip-a" / "annotations")
    assert trips[1].annotations is None and len(trips[1].recordings) == 1
    # a trip folder given directly keeps its recordings' own trip name
    (single,) = F.find_trips(str(inbox / "trip-a"))
    assert single.name is None and single.recordings == trips[0].recordings
    # an empty inbox, and a trip whose recordings have not arrived, are runs with nothing new
    (tmp_path / "empty").mkdir()
    assert F.find_trips(str(tmp_path / "empty")) == []
    (inbox / "trip-c" / "recordings").mkdir(parents=True)
    assert F.find_trips(str(inbox))[-1].recordings == ()
    (inbox / "Trip D" / "recordings").mkdir(parents=True)
    with pytest.raises(ValueError, match="'Trip D' is not a valid name.*'trip-d'"):
        F.find_trips(str(inbox))


def test_an_inbox_is_read_whole_and_never_as_the_wrong_trips(sim_trip, tmp_path):
    """Sweep 8: a link to a trip folder took its recordings into a trip named after the link;
    an inbox of trips with a recording (or an empty recordings/) at its top was read as one
    trip (every folder's labels passed over) or as "nothing new"; recordings beside a trip's
    recordings/ or deeper down were passed over unsaid."""
    inbox = tmp_path / "inbox"
    _copy_trip(sim_trip, inbox / "2026-03-16")
    (inbox / "latest").symlink_to("2026-03-16")
    (inbox / "0-latest").symlink_to("2026-03-16")  # before the folder it links to, by name
    (trip,) = F.find_trips(str(inbox))
    assert trip.name == "2026-03-16" and trip.annotations.endswith("2026-03-16/annotations")
    notes = F.passed_over(str(inbox))
    assert len(notes) == 2 and all("a link to trip folder 2026-03-16" in n for n in notes)
    # an empty recordings/ at the top of an inbox of trips: the trips are read
    (inbox / "recordings").mkdir()
    assert [t.name for t in F.find_trips(str(inbox))] == ["2026-03-16"]
    # a recording at the top as well: which is meant cannot be told, nothing is read
    shutil.copy(trip.recordings[0], inbox / "recordings" / "stray.mcap")
    with pytest.raises(ValueError, match="holds recordings of its own .*stray.mcap.* and trip"):
        F.find_trips(str(inbox))
    # a trip's recordings beside recordings/ and deeper down are its own
    deep = tmp_path / "deep"
    _copy_trip(sim_trip, deep / "2026-03-17" / "usb", annotations=False)
    shutil.copy(trip.recordings[0], deep / "2026-03-17" / "late_run.mcap")
    (found,) = F.find_trips(str(deep))
    assert found.name == "2026-03-17"
    assert sorted(p.rsplit("/", 2)[-2] for p in found.recordings) == ["2026-03-17", "recordings"]


def test_the_same_bytes_in_two_trips_of_one_run_are_read_once(sim_trip, tmp_path):
    """Sweep 8: both plans were made before either trip was ingested, so the second ingest
    moved the recordings of a trip folder copied under another name into the copy's trip."""
    inbox = tmp_path / "inbox"
    _copy_trip(sim_trip, inbox / "trip-a")
    _copy_trip(sim_trip, inbox / "trip-b")
    s = Storage(tmp_path / "s")
    for trip in ("trip-a", "trip-b"):  # unreadable entries share no bytes: each is ingested
        (inbox / trip / "recordings" / "gone.mcap").symlink_to(tmp_path / "nowhere.mcap")
    plans, notes = F.read_once([F.plan_trip(s, t) for t in F.find_trips(str(inbox))])
    assert [len(p.new) for p in plans] == [2, 1]
    assert plans[1].new[0].endswith("trip-b/recordings/gone.mcap")
    (note,) = notes
    assert "trip-b" in note and "the same bytes as a recording of trip trip-a" in note


def test_links_and_nested_trip_folders_never_take_other_trips_recordings(sim_trip, tmp_path):
    """Sweep 9: a link to the inbox itself (`0-all -> .`) or into another trip folder
    (`0-usb/recordings -> ../2026-03-09/recordings`) took every trip's recordings into the
    link's trip, without their labels; a trip folder inside another was read into it, its own
    masks and truth passed over."""
    inbox = tmp_path / "inbox"
    _copy_trip(sim_trip, inbox / "2026-03-09")
    (inbox / "0-all").symlink_to(".")
    (inbox / "0-usb").mkdir()
    (inbox / "0-usb" / "recordings").symlink_to("../2026-03-09/recordings")
    s = Storage(tmp_path / "s")
    assert any("a folder that holds this inbox's trips" in n for n in F.passed_over(str(inbox)))
    trips = F.find_trips(str(inbox))
    assert [t.name for t in trips] == ["0-usb", "2026-03-09"]
    plans, notes = F.read_once([F.plan_trip(s, t) for t in trips])
    assert [(p.name, len(p.new)) for p in plans] == [("0-usb", 0), ("2026-03-09", 1)]
    assert "read once, into 2026-03-09" in notes[0]
    # a trip folder inside another
    nested = tmp_path / "nested"
    _copy_trip(sim_trip, nested / "2026-03-09")
    _copy_trip(sim_trip, nested / "2026-03-09" / "2026-03-16")
    with pytest.raises(ValueError, match="holds another trip folder, .*2026-03-16"):
        F.find_trips(str(nested))


def test_misnamed_annotations_and_truth_folders_are_said(sim_trip, tmp_path):
    # sweep 10: `Annotations/` and `Ground_Truth/` were passed over without a word
    trip = tmp_path / "inbox" / "2026-03-30"
    shutil.copytree(sim_trip / "recordings", trip / "recordings")
    shutil.copytree(sim_trip / "annotations", trip / "Annotations")
    shutil.copytree(sim_trip / "ground_truth", trip / "Ground_Truth")
    for inbox in (trip.parent, trip):  # an inbox of trips, and one trip folder
        (found,) = F.find_trips(str(inbox))
        assert found.annotations is None and found.ground_truth is None
        notes = F.passed_over(str(inbox))
        assert any("Annotations: not read as annotations/" in n for n in notes)
        assert any("Ground_Truth: not read as ground_truth/" in n for n in notes)


def test_a_relabelled_recording_that_moves_trips_is_said(sim_trip, tmp_path):
    """Sweep 9: a copy of an ingested trip folder with corrected masks moved the relabelled
    recording into the copy's trip without a word (the unchanged ones were warned of as kept)."""
    s = Storage(tmp_path / "s")
    trip = _copy_trip(sim_trip, tmp_path / "inbox" / "2026-03-09")
    ingest_paths([trip / "recordings"], s, IngestOptions(annotations=str(trip / "annotations")))
    fixed = _copy_trip(sim_trip, tmp_path / "inbox2" / "2026-03-09-fixed")
    sorted(fixed.rglob("*.png"))[0].unlink()
    (plan,) = [F.plan_trip(s, t) for t in F.find_trips(str(fixed.parent))]
    (rec,) = plan.relabel
    stored = F.stored_trips(s, {rec: plan.hashes[rec]})[rec]
    assert F.moved_by_labels(plan, "2026-03-09-fixed") == {rec: stored}
    assert F.kept_elsewhere(plan, "2026-03-09-fixed") == {}


def test_annotations_that_arrive_later_are_found(sim_trip, tmp_path):
    s = Storage(tmp_path / "s")
    trip = _copy_trip(sim_trip, tmp_path / "trip", annotations=False)
    (rec,) = F.find_trips(str(trip))[0].recordings
    ingest_paths([rec], s, IngestOptions())  # the night before: no labels yet
    hashes = F.content_hashes((rec,))
    assert F.relabelled(s, hashes, None) == []  # a run without annotations changes nothing
    shutil.copytree(sim_trip / "annotations", trip / "annotations")
    plan = F.plan_trip(s, F.find_trips(str(trip))[0])
    assert plan.new == [] and plan.relabel == [rec] and plan.done == [rec]
    ingest_paths([rec], s, IngestOptions(annotations=str(trip / "annotations")))
    assert F.relabelled(s, hashes, str(trip / "annotations")) == []
    # a corrected mask is a change too
    mask = sorted((trip / "annotations").rglob("*.png"))[0]
    import cv2

    m = cv2.imread(str(mask), cv2.IMREAD_UNCHANGED)
    m[0, 0] = 2 if m[0, 0] != 2 else 1
    cv2.imwrite(str(mask), m)
    assert F.relabelled(s, hashes, str(trip / "annotations")) == [rec]


def test_relabelled_finds_an_annotation_folder_named_in_nfd(sim_trip, tmp_path):
    # once: the folder was looked up by its exact name, so masks corrected in a folder copied
    # from macOS (NFD: "o" + a combining accent) never counted as relabelled, while ingest
    # (which compares names in NFC) did read them
    import unicodedata

    import cv2

    nfc = unicodedata.normalize("NFC", "pimentón_000")
    nfd = unicodedata.normalize("NFD", nfc)
    assert nfc != nfd
    (src,) = (sim_trip / "recordings").glob("*.mcap")
    (tmp_path / "recordings").mkdir()
    rec = str(tmp_path / "recordings" / f"{nfc}.mcap")
    shutil.copy(src, rec)
    annotations = tmp_path / "annotations"
    shutil.copytree(sim_trip / "annotations" / src.stem, annotations / nfd)
    s = Storage(tmp_path / "s")
    (summary,) = ingest_paths([rec], s, IngestOptions(annotations=str(annotations)))
    assert summary.labelled > 0  # ingest found the NFD folder
    hashes = F.content_hashes((rec,))
    assert F.relabelled(s, hashes, str(annotations)) == []
    mask = sorted((annotations / nfd).glob("*.png"))[0]
    m = cv2.imread(str(mask), cv2.IMREAD_UNCHANGED)
    m[0, 0] = 2 if m[0, 0] != 2 else 1
    cv2.imwrite(str(mask), m)
    assert F.relabelled(s, hashes, str(annotations)) == [rec]


def test_a_recording_in_a_second_trips_folder_stays_where_it_was_unless_relabelled():
    plan = F.TripPlan(
        name="trip-b",
        folder="inbox/trip-b",
        recordings=["a.mcap", "b.mcap", "c.mcap"],
        hashes={"a.mcap": "1", "b.mcap": "2", "c.mcap": "3"},
        unnamed={},
        new=["c.mcap"],
        relabel=["b.mcap"],
        done=["a.mcap", "b.mcap"],
        stored_in={"a.mcap": "trip-a", "b.mcap": "trip-a"},
        annotations="inbox/trip-b/annotations",
        ground_truth=None,
    )
    assert F.kept_elsewhere(plan, "trip-b") == {"a.mcap": "trip-a"}  # b moves: relabelled
    assert F.kept_elsewhere(plan, "trip-a") == {}
    assert F.kept_elsewhere(plan, None) == {}  # loose paths name their own trip


@pytest.mark.parametrize(
    "labels, truth",
    [("annotation", "ground_truths"), ("masks", "gt"), ("labels", "truth")],
)
def test_near_miss_label_and_truth_folders_are_said(sim_trip, tmp_path, labels, truth):
    """Sweep 11, finding 1b: a real run's `annotation/` and `ground_truths/` exited 0 with the
    trip unlabelled and without truth, said only as INFO "has no annotations yet"; so did
    `masks/`, `labels/`, `gt/`, `truth/`, an `annotations.zip`, and any folder of PNGs."""
    trip = tmp_path / "inbox" / "2026-03-30"
    shutil.copytree(sim_trip / "recordings", trip / "recordings")
    shutil.copytree(sim_trip / "annotations", trip / labels)
    shutil.copytree(sim_trip / "ground_truth", trip / truth)
    shutil.make_archive(str(trip / "annotations"), "zip", sim_trip / "annotations")
    shutil.copytree(sim_trip / "annotations", trip / "scans" / "pngs")
    for inbox in (trip.parent, trip):  # an inbox of trips, and one trip folder
        (found,) = F.find_trips(str(inbox))
        assert found.annotations is None and found.ground_truth is None
        notes = F.passed_over(str(inbox))
        assert any(f"{labels}: not read as annotations/" in n for n in notes), notes
        assert any(f"{truth}: not read as ground_truth/" in n for n in notes), notes
        assert any("annotations.zip: an archive, not read as annotations/" in n for n in notes)
        assert any("scans: holds 3 PNG file(s) but no recordings: not read" in n for n in notes)
        assert any("<recording stem>/<stamp_ns>.png" in n for n in notes)


def test_recordings_under_another_spelling_are_read_and_not_said_otherwise(sim_trip, tmp_path):
    """Sweep 11, finding 1c: `Recordings/` was said "not read as recordings/" while its
    recordings were ingested (a trip folder's recordings are read wherever they lie)."""
    trip = tmp_path / "inbox" / "2026-03-30"
    shutil.copytree(sim_trip / "recordings", trip / "Recordings")
    shutil.copytree(sim_trip / "annotations", trip / "annotations")
    (found,) = F.find_trips(str(trip.parent))
    assert len(found.recordings) == len(list((sim_trip / "recordings").iterdir()))
    assert found.annotations == str(trip / "annotations")
    assert F.passed_over(str(trip.parent)) == []
