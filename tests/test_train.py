"""Training entry points on a small built trip: artefacts, manifests, naming, loading, CLI."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pytest
import torch

from peduncle import artefacts, detectors
from peduncle import build as B
from peduncle import metrics as M
from peduncle import train as T
from peduncle import training_data as TD
from peduncle.cli import main
from peduncle.codecs import decode_colour, decode_png
from peduncle.config import PipelineConfig
from peduncle.detectors import common as DC
from peduncle.detectors import miniinception as MI
from peduncle.detectors import pfh_svm as PS
from peduncle.ingest.recordings import IngestOptions, ingest_paths
from peduncle.models import engine as E
from peduncle.sim.trip import TripSpec, write_trip
from peduncle.storage import Storage

FAST = [
    "miniinception.working_size=32",
    "miniinception.epochs=1",
    "miniinception.batch_size=4",
    "svm.c_grid=[1.0, 10.0]",
    "svm.gamma_grid=[0.03, 0.1]",
    "svm.cv_sample_per_class=100",
    "svm.sample_per_class=300",
]


@pytest.fixture(scope="module")
def cfg():
    return PipelineConfig.load(None, FAST)


@pytest.fixture(scope="module")
def trip(tmp_path_factory):
    out = tmp_path_factory.mktemp("train-trip")
    # 3 recordings: two go to training, one to validation
    write_trip(
        out,
        TripSpec(
            cultivars=("ducati",),
            sites=("cleveland", "giru"),
            recordings=3,
            frames_per_recording=2,
            seed=5,
        ),
    )
    return out


@pytest.fixture(scope="module")
def storage(trip, tmp_path_factory):
    s = Storage(tmp_path_factory.mktemp("train-storage"))
    ingest_paths([trip / "recordings"], s, IngestOptions(annotations=str(trip / "annotations")))
    B.build(s, fruit_labels=trip / "ground_truth")
    return s


def train(kind, storage, cfg, **request):
    return T.train(kind, storage, cfg, TD.TrainRequest(**request))


def folder(storage, ref):
    return Path(detectors.resolve_ref(storage, ref))


@pytest.fixture(scope="module")
def svm_result(storage, cfg):
    return train("pfh-svm", storage, cfg, seed=0)


@pytest.fixture(scope="module")
def cnn_result(storage, cfg):
    return train("miniinception", storage, cfg, seed=0)


def test_select_frames_is_seeded_and_nested():
    keys = [("ducati", "t", f"r{i % 5}", i) for i in range(100)]
    a = TD.select_frames(keys, 41, seed=0)
    b = TD.select_frames(keys, 74, seed=0)
    assert len(a) == 41 and len(b) == 74 and set(a) < set(b)
    assert TD.select_frames(list(reversed(keys)), 41, seed=0) == a  # input order does not matter
    assert TD.select_frames(keys, 41, seed=1) != a
    assert TD.select_frames(keys, None, seed=0) == sorted(keys)
    with pytest.raises(TD.TrainError, match="only 100"):
        TD.select_frames(keys, 101, seed=0)


def test_svm_artefact_and_manifest_record_the_data(storage, svm_result):
    r = svm_result
    assert r.name == "pfh-svm-all" and r.kind == "pfh-svm"
    m = json.loads((folder(storage, r.name) / "manifest.json").read_text())
    pts = storage.read("points", columns=["recording", "recording_sha256", "split", "build_hash"])
    rows = [p for p in pts.to_pylist() if p["split"] in ("train", "validation")]
    assert m["datasets"]["points"]["parts"] == sorted({p["recording_sha256"] for p in rows})
    assert m["datasets"]["points"]["build_hashes"] == sorted({p["build_hash"] for p in rows})
    assert len(m["datasets"]["points"]["content_sha256"]) == 64
    train_recs = sorted({p["recording"] for p in rows if p["split"] == "train"})
    assert m["split"]["train"]["recordings"] == train_recs
    assert m["split"]["validation"]["recordings"] == sorted(
        {p["recording"] for p in rows if p["split"] == "validation"}
    )
    assert m["train_frames"]["used"] == m["train_frames"]["available"] == 4
    assert m["seed"] == 0 and m["versions"]["peduncle"] and m["training_seconds"] > 0
    assert m["svm"]["best_params"]["C"] in (1.0, 10.0) and m["svm"]["support_vectors"] > 0
    assert 0 <= m["validation"]["f1"] <= 1 and m["validation"]["positives"] > 0
    assert r.path and (folder(storage, r.ref) / "svm.npz").is_file()
    assert PipelineConfig.from_dict(
        json.loads((folder(storage, r.ref) / "config.json").read_text())
    ).svm.c_grid == (1.0, 10.0)


def test_svm_loaded_scores_reproduce_validation(storage, svm_result, cfg):
    loaded = detectors.load(storage, svm_result.ref)
    x, y, _, _ = PS.load_points(storage, pc.field("split") == "validation", cfg)
    keep = (y == 1) | (y == 2)
    s = loaded.decision(x[keep])
    assert np.array_equal(s, detectors.load(storage, svm_result.name).decision(x[keep]))
    assert M.pr_summary(s, y[keep])["f1"] == pytest.approx(svm_result.validation["f1"])


def test_retraining_on_the_same_data_gives_the_same_version(storage, svm_result, cfg):
    again = train("pfh-svm", storage, cfg, seed=0)
    assert again.version == svm_result.version
    other = train("pfh-svm", storage, cfg, seed=1)
    assert other.version != svm_result.version
    assert folder(storage, "pfh-svm-all").name == other.version  # LATEST moved
    assert folder(storage, svm_result.ref).name == svm_result.version


def test_miniinception_artefact_and_exact_reload(storage, cnn_result, cfg):
    r = cnn_result
    path = folder(storage, r.ref)
    m = json.loads((path / "manifest.json").read_text())
    assert m["architecture"] == {
        "parameters": 5_078_386,
        "receptive_field": 102,
        "output_stride": 8,
        "working_size": 32,
        "resize": "fit",
    }
    rois = storage.read("rois", columns=["recording_sha256", "split", "labels_crop"])
    used = {r_["recording_sha256"] for r_ in rois.to_pylist() if r_["split"] != "test"}
    assert set(m["datasets"]["rois"]["parts"]) == used
    assert m["split"]["train"]["rois"] == r.train_items > 0
    assert len(m["training"]["history"]) == 1 and m["training"]["step_losses"]
    assert set(m["validation"]) >= {"f1", "precision", "recall", "threshold", "ap"}
    state = torch.load(path / MI.WEIGHTS_FILE, weights_only=True)
    assert (
        sum(v.numel() for k, v in state.items() if "running" not in k and "num_batches" not in k)
        == 5_078_386
    )
    # the stored model scores the validation crops exactly as in training's own evaluation
    loaded = detectors.load(storage, r.name)
    t = storage.read(
        "rois",
        columns=["colour_crop", "labels_crop", "split"],
        filter=pc.field("split") == "validation",
    ).to_pylist()
    crops = [decode_colour(x["colour_crop"]) for x in t]
    labels = [decode_png(x["labels_crop"], np.uint8, "l") for x in t]
    scores = loaded.score_crops(crops)
    again = detectors.load(storage, r.ref).score_crops(crops)
    assert all(np.array_equal(a, b) for a, b in zip(scores, again, strict=True))
    pr = M.pr_summary(
        np.concatenate([s.ravel() for s in scores]), np.concatenate([lab.ravel() for lab in labels])
    )
    assert pr["f1"] == pytest.approx(r.validation["f1"], abs=1e-9)


def save_miniinception(directory, model, cfg):
    torch.save(model.state_dict(), directory / MI.WEIGHTS_FILE)
    DC.save_config(directory, cfg)


def test_save_load_gives_bit_identical_scores(tmp_path):
    model = E.new_model(4).eval()
    with torch.no_grad():
        for mod in model.modules():
            if isinstance(mod, torch.nn.BatchNorm2d):
                mod.running_var.uniform_(0.5, 1.5)
    cfg = PipelineConfig.load(None, ["miniinception.working_size=32"])
    artefacts.save(
        Storage(tmp_path),
        "miniinception-all",
        "v1",
        lambda d: save_miniinception(d, model, cfg),
        {"kind": "miniinception"},
    )
    crops = [np.random.default_rng(i).integers(0, 256, (30 + i, 41, 3), np.uint8) for i in range(3)]
    loaded = detectors.load(Storage(tmp_path), "miniinception-all@v1")
    with E.torch_threads(2, deterministic=False):
        ref = E.score_crops(model, crops, cfg.miniinception)
    assert all(np.array_equal(a, b) for a, b in zip(ref, loaded.score_crops(crops), strict=True))


def test_a_model_saved_before_resize_existed_keeps_its_stretched_crops(tmp_path):
    cfg = PipelineConfig.load(None, ["miniinception.working_size=32"])

    def save_old(d):
        save_miniinception(d, E.new_model(0).eval(), cfg)
        old = json.loads((d / DC.CONFIG_FILE).read_text())
        del old["miniinception"]["resize"]
        (d / DC.CONFIG_FILE).write_text(json.dumps(old))

    store = Storage(tmp_path)
    artefacts.save(store, "miniinception-all", "v0", save_old, {"kind": "miniinception"})
    assert detectors.load(store, "miniinception-all@v0").cfg.resize == "stretch"
    assert cfg.miniinception.resize == "fit"  # what new models get


def test_train_frames_and_names(storage, cfg, svm_result):  # svm_result: pfh-svm-all stored
    r = train("miniinception", storage, cfg, train_frames=2, seed=0, cultivar="ducati")
    assert r.name == "miniinception-ducati-2f" and r.train_frames == 2
    m = detectors.load(storage, r.ref).manifest
    assert m["train_frames"]["requested"] == 2 and len(m["train_frames"]["frames"]) == 2
    assert detectors.latest_for_cultivar(storage, "miniinception", "ducati", 2) == r.ref
    # no mercuno model: the model for all cultivars stands in
    assert detectors.latest_for_cultivar(storage, "pfh-svm", "mercuno").startswith("pfh-svm-all@")
    assert detectors.latest_for_cultivar(storage, "pfh-svm", "mercuno", 3) is None
    with pytest.raises(TD.TrainError, match="only 4"):
        train("pfh-svm", storage, cfg, train_frames=5)
    # any cultivar name is valid; one with no data in storage says so
    with pytest.raises(TD.TrainError, match="no annotated training frames for cultivar 'bell'"):
        train("pfh-svm", storage, cfg, cultivar="bell")
    with pytest.raises(LookupError):
        detectors.load(storage, "pfh-svm-all@v000")
    with pytest.raises(ValueError):
        detectors.parse_ref("pfh-svm-all@")


def test_points_built_without_features_are_computed(trip, tmp_path, cfg, svm_result):
    s = Storage(tmp_path)
    ingest_paths([trip / "recordings"], s, IngestOptions(annotations=str(trip / "annotations")))
    B.build(s, fruit_labels=trip / "ground_truth", with_features=False)
    assert s.read("points", columns=["fpfh"]).column(0).null_count > 0
    r = train("pfh-svm", s, cfg, seed=0)
    # the same features as the cached ones: the same model and validation figures
    assert r.validation["f1"] == pytest.approx(svm_result.validation["f1"], abs=1e-9)


def test_cli_train(storage, capsys):
    rc = main(
        [
            "--set",
            "svm.sample_per_class=200",
            *sum((["--set", f] for f in FAST), []),
            "train",
            "--model",
            "pfh-svm",
            "--storage",
            str(storage.root),
            "--seed",
            "2",
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert "trained pfh-svm-all@" in out and "validation F1" in out and "artefact:" in out
    rc = main(
        [
            *sum((["--set", f] for f in FAST), []),
            "train",
            "--model",
            "miniinception",
            "--storage",
            str(storage.root),
            "--train-frames",
            "99",
        ]
    )
    assert rc == 1 and "only 4" in capsys.readouterr().err


def test_the_filtered_threshold_is_chosen_on_validation_through_the_filter(
    storage, svm_result, cfg
):
    from peduncle import detect as D

    v = svm_result.validation
    assert 0.0 <= v["filtered_threshold"] <= 1.0 and 0.0 <= v["filtered_f1"] <= 1.0
    # the same choice from detection's own curves over the validation RoIs
    D.detect(storage, svm_result.ref, cfg)
    rows = [
        r
        for r in storage.read("detections").to_pylist()
        if r["model"] == "pfh-svm-all" and r["split"] == "validation" and r["n_points"]
    ]
    grid = np.asarray(rows[0]["grid"])
    sums = [np.sum([r[f"filtered_{c}"] for r in rows], axis=0) for c in ("tp", "fp", "fn")]
    curve = M.pr_curve(grid, *sums)
    assert curve.best_threshold == pytest.approx(v["filtered_threshold"])
    assert curve.best_f1 == pytest.approx(v["filtered_f1"])
    # detection keeps the raw threshold in its rows and runs the filter at the filtered one
    model = detectors.load(storage, svm_result.ref)
    raw, filtered = D.operating_thresholds(model, cfg)
    assert rows[0]["threshold"] == pytest.approx(raw) and filtered == v["filtered_threshold"]


def test_miniinception_records_its_bf16_check_and_detection_follows_it(storage, cfg, monkeypatch):
    forced = dataclasses.replace(
        cfg, miniinception=dataclasses.replace(cfg.miniinception, score_bf16=True)
    )
    r = train("miniinception", storage, forced, seed=0)
    check = json.loads((folder(storage, r.ref) / "manifest.json").read_text())["scoring"]["bf16"]
    assert 0 <= check["max_score_difference"] <= 1 and check["crops"] > 0
    assert check["within_tolerance"] is (check["max_score_difference"] <= 0.02)
    loaded = detectors.load(storage, r.ref)
    assert loaded.bf16 is True  # forced in the model's own config
    monkeypatch.setattr(E, "native_bf16", lambda: True)
    auto = MI.MiniInceptionDetector(loaded.model, cfg.miniinception, loaded.manifest, "")
    assert auto.bf16 is check["within_tolerance"]  # unset: the check decides where native


def _train_until_checkpointed(storage, tmpdir):
    """`peduncle train --model miniinception` in a subprocess whose temporary folder is
    `tmpdir`, once its checkpoint folder holds the best epoch's weights."""
    import os
    import subprocess
    import sys
    import time

    tmpdir.mkdir()
    argv = [sys.executable, "-m", "peduncle.cli", *sum((["--set", f] for f in FAST), [])]
    argv += ["train", "--model", "miniinception", "--epochs", "2000"]
    argv += ["--storage", str(storage.root)]
    proc = subprocess.Popen(
        argv,
        env={**os.environ, "TMPDIR": str(tmpdir)},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 180
    while not list(tmpdir.glob(f"{MI.CHECKPOINT_PREFIX}*/best.pt")):
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            out, err = proc.communicate()
            pytest.fail(f"no checkpoint (exit {proc.returncode}): {err[-2000:]}")
        time.sleep(0.05)
    return proc


def test_sigterm_during_training_removes_the_checkpoint_and_exits_143(storage, tmp_path):
    # once: SIGTERM ended the process at once (exit -15), its peduncle-ckpt-* folder left in
    # the temporary folder for good; now it unwinds as Ctrl-C does
    import signal

    tmpdir = tmp_path / "tmp"
    proc = _train_until_checkpointed(storage, tmpdir)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err[-2000:]
    assert "terminated:" in err and "Traceback" not in err
    assert not list(tmpdir.glob(f"{MI.CHECKPOINT_PREFIX}*"))


def test_a_checkpoint_a_killed_training_left_is_removed_by_the_next(
    storage, cfg, tmp_path, monkeypatch
):
    # SIGKILL: nothing of the process runs, the folder stays (once: in the temporary folder for
    # good); the trainer's flock on it goes with the process, and the next training removes it
    import fcntl
    import os
    import signal
    import subprocess
    import sys
    import tempfile
    import time

    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    code = (
        "import time\n"
        "from peduncle.detectors import miniinception as MI\n"
        "with MI.checkpoint_folder() as ckpt:\n"
        "    (ckpt / 'best.pt').write_bytes(b'weights')\n"
        "    print(ckpt, flush=True)\n"
        "    time.sleep(600)\n"
    )
    env = {**os.environ, "TMPDIR": str(tmpdir)}
    proc = subprocess.Popen(
        [sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, text=True
    )
    killed = proc.stdout.readline().strip()
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    assert [str(p) for p in tmpdir.glob(f"{MI.CHECKPOINT_PREFIX}*")] == [killed]
    old = time.time() - 2 * MI.STALE_CHECKPOINT_S
    os.utime(killed, (old, old))
    live = tmpdir / f"{MI.CHECKPOINT_PREFIX}live"  # another training, still running
    live.mkdir()
    os.utime(live, (old, old))
    held = os.open(live, os.O_RDONLY)
    fcntl.flock(held, fcntl.LOCK_EX)
    young = tmpdir / f"{MI.CHECKPOINT_PREFIX}young"  # just made, not locked yet
    young.mkdir()
    seen = {}

    class Stop(Exception):
        pass

    def fit(train, val, mcfg, seed, epochs, checkpoint_dir, **kw):
        seen["checkpoint"] = checkpoint_dir
        seen["left"] = sorted(p.name for p in tmpdir.glob(f"{MI.CHECKPOINT_PREFIX}*"))
        raise Stop  # the sweep has run; and a failed training removes its own folder

    monkeypatch.setattr(E, "fit", fit)
    monkeypatch.setattr(tempfile, "tempdir", str(tmpdir))
    try:
        with pytest.raises(Stop):
            train("miniinception", storage, cfg, seed=0)
    finally:
        os.close(held)
    mine = seen["checkpoint"].name
    assert seen["left"] == sorted([live.name, young.name, mine])
    assert sorted(p.name for p in tmpdir.glob(f"{MI.CHECKPOINT_PREFIX}*")) == [
        live.name,
        young.name,
    ]


def test_a_cultivar_whose_frames_are_all_held_out_says_so_not_build_first(tmp_path, capsys):
    """Sweep 10, R15: `train --cultivar X` with X's frames all in the test split said "build
    the rois/points datasets first", which a build cannot change (a split never changes)."""
    spec = TripSpec(("ducati", "mercuno"), ("cleveland",), 1, 2, seed=3)
    write_trip(tmp_path / "trip", spec)
    s = Storage(tmp_path / "root")
    opts = IngestOptions(annotations=str(tmp_path / "trip" / "annotations"))
    ingest_paths([tmp_path / "trip" / "recordings"], s, opts)
    # mercuno's frames train the pepper model; ducati's trip is held out
    B.build(s, cultivar="mercuno", fruit_labels=tmp_path / "trip" / "ground_truth")
    B.build(s, cultivar="ducati", with_features=False, forced_split="test")
    rc = main(["train", "--model", "colour-only", "--cultivar", "ducati", "--storage", str(s.root)])
    err = " ".join(capsys.readouterr().err.split())
    assert rc == 1 and "build the rois/points datasets first" not in err, err
    assert "for cultivar 'ducati': its annotated frames are all held out" in err
    assert "train 0, validation 0, test 2 frame(s), in 1 recording(s)" in err
    assert "ingest and build another trip of ducati without --split test" in err


def test_a_model_trained_on_a_stale_build_says_so(tmp_path):
    """Sweep 21's note and sweep 23, E1: images imported again with other labels (the same
    pixels) or other pixels, then train without a build: the model learnt the old RoIs and
    labels, unsaid (the same version as before the labels changed)."""
    from peduncle.ingest.images import ingest_images
    from tests.colour_images import write_labelled_images

    folder = write_labelled_images(tmp_path / "img", 6)
    s = Storage(tmp_path / "root")
    ingest_images(folder, folder / "labels.csv", s, cultivar="c", trip="t")
    B.build(s, with_features=False)
    assert T.train("colour-only", s, PipelineConfig()).warnings == []
    for change in ({"shift": 6}, {"seed": 1}):  # other labels, then other pixels
        write_labelled_images(folder, 6, **change)
        ingest_images(folder, folder / "labels.csv", s, cultivar="c", trip="t")
        (said,) = T.train("colour-only", s, PipelineConfig()).warnings
        assert said.startswith("trip t: its build is stale (")
        assert said.endswith(
            "this model learnt the labels of the RoIs and points as they were built; run build first"
        )
        B.build(s, with_features=False)
        assert T.train("colour-only", s, PipelineConfig()).warnings == []
    # images ingested since and never built: left out of training, once unsaid (sweep 24, F1)
    more = write_labelled_images(tmp_path / "more", 2, prefix="new", seed=2)
    ingest_images(more, more / "labels.csv", s, cultivar="c", trip="t")
    (said,) = T.train("colour-only", s, PipelineConfig()).warnings
    assert "(2 recording(s) ingested since and not built yet)" in said
