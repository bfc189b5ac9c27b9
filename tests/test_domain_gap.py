"""The domain gap: a colour model scored on another domain's labelled frames, against the same
figures computed the pipeline's way (detect, then evaluate), and the colour distance."""

import json

import pytest

from peduncle import build as B
from peduncle import domain_gap as G
from peduncle.cli import main
from peduncle.config import PipelineConfig
from peduncle.detect import detect
from peduncle.evaluation import evaluate
from peduncle.ingest.images import ingest_images
from peduncle.storage import Storage
from peduncle.train import train
from peduncle.training_data import TrainRequest

from .colour_images import write_labelled_images

CFG = PipelineConfig.load(
    None,
    ["miniinception.working_size=32", "miniinception.epochs=2", "miniinception.batch_size=2"],
)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A 'simulated' trip (green leaves) the model trains on, a 'real' one (yellowish leaves,
    held out) it is scored on."""
    root = tmp_path_factory.mktemp("gap")
    storage = Storage(root / "st")
    sim = write_labelled_images(root / "sim", 6)
    real = write_labelled_images(root / "real", 3, leaf_bgr=(70, 150, 150), prefix="real", seed=1)
    ingest_images(sim, sim / "labels.csv", storage, cultivar="simgreen", trip="sim")
    ingest_images(real, real / "labels.csv", storage, cultivar="greenhouse", trip="real")
    B.build(storage, CFG, trip="sim")
    B.build(storage, CFG, trip="real", forced_split="test")
    model = train("miniinception", storage, CFG, TrainRequest(cultivar="simgreen")).ref
    return storage, model


def test_the_figures_are_evaluations_own_on_that_trip(store):
    storage, model = store
    gap = G.measure(storage, model, "real", CFG)
    assert gap.frames == 3 and gap.rois == 3 and gap.positives > 0 and not gap.trained_on_trip
    detect(storage, model, CFG, trip="real")
    (row,) = [r for r in evaluate(storage, CFG, trip="real") if r["cultivar"] == "greenhouse"]
    assert gap.best_f1 == pytest.approx(row["pixel_best_f1"])
    assert gap.ap == pytest.approx(row["pixel_ap"])
    assert gap.f1 == pytest.approx(row["pixel_f1_at_operating"])
    assert gap.threshold == row["operating_threshold"]
    lo, hi = gap.f1_ci95
    assert lo <= gap.f1 <= hi
    # the trivial baseline: every labelled pixel called peduncle
    assert gap.baseline_f1 == pytest.approx(row["pixel_f1"][0])
    # the real trip's leaves are another colour: farther than the training RoIs among themselves
    colour = gap.colour
    assert colour["training_vs_trip"]["mean"] > 3 * colour["within_training"]["mean"]
    assert 0 <= colour["within_training"]["mean"] and colour["training_vs_trip"]["hue"] <= 1


def test_the_training_trip_is_flagged_and_bad_requests_are_one_line_errors(store, capsys):
    storage, model = store
    assert G.measure(storage, model, "sim", CFG).trained_on_trip
    with pytest.raises(G.DomainGapError, match="no labelled RoIs"):
        G.measure(storage, model, "elsewhere", CFG)
    with pytest.raises(G.DomainGapError, match="no model"):
        G.measure(storage, "miniinception-nothing", "real", CFG)
    rc = main(
        ["--storage", storage.root, "--json", "domain-gap", "--model", model, "--trip", "real"]
    )
    summary = json.loads(capsys.readouterr().out)
    assert rc == 0 and summary["model"] == model and summary["positives"] > 0


def test_each_image_is_scored_with_its_own_scores(store, tmp_path):
    """Sweep 6b, M7: RoI scores were keyed by (stamp, pepper index), the same for every image
    (stamp 0): every frame was counted with the last image's scores (F1 0.000 against
    evaluate's 0.400), and RoIs of other sizes failed to reshape."""
    storage, model = store
    folder = write_labelled_images(tmp_path / "mixed", 3, leaf_bgr=(60, 150, 120), seed=2)
    labels = folder / "labels.csv"  # im1's and im2's stalks labelled as leaves: no positive
    lines = labels.read_text().splitlines(keepends=True)
    labels.write_text(
        "".join(
            line.replace("peduncle", "leaf") if line.startswith(("im1.png", "im2.png")) else line
            for line in lines
        )
    )
    ingest_images(folder, folder / "labels.csv", storage, cultivar="mixed", trip="mixed")
    B.build(storage, CFG, trip="mixed", forced_split="test")
    gap = G.measure(storage, model, "mixed", CFG)
    detect(storage, model, CFG, trip="mixed")
    (row,) = [r for r in evaluate(storage, CFG, trip="mixed") if r["cultivar"] == "mixed"]
    assert gap.frames == 3 and gap.positives == row["pixel_positives"] > 0
    assert gap.best_f1 == pytest.approx(row["pixel_best_f1"])
    assert gap.ap == pytest.approx(row["pixel_ap"])


def test_a_fine_tune_whose_parent_learnt_the_trip_is_flagged(store, tmp_path):
    """Sweep 6b, M14: only the model's own training parts were checked, not its parent's."""
    storage, model = store
    other = write_labelled_images(tmp_path / "other", 4, leaf_bgr=(50, 130, 60), seed=3)
    ingest_images(other, other / "labels.csv", storage, cultivar="other", trip="other")
    B.build(storage, CFG, trip="other", forced_split="train")
    child = train(
        "miniinception", storage, CFG, TrainRequest(cultivar="other", init_from=model)
    ).ref
    assert G.measure(storage, child, "sim", CFG).trained_on_trip  # the parent learnt "sim"
    assert not G.measure(storage, child, "real", CFG).trained_on_trip


def test_a_stale_build_is_said_and_no_positive_has_no_precision(store, tmp_path, monkeypatch):
    """Sweep 25: G1, images ingested into the trip since its build were left out of the
    figures unsaid; G2, "precision 1.000" where no pixel was called peduncle."""
    import shutil

    import numpy as np

    from peduncle.detectors.miniinception import MiniInceptionDetector

    storage, model = store
    copy = Storage(shutil.copytree(storage.root, tmp_path / "copy"))
    assert G.measure(copy, model, "real", CFG).warnings == []
    more = write_labelled_images(tmp_path / "more", 2, prefix="late", seed=4)
    ingest_images(more, more / "labels.csv", copy, cultivar="greenhouse", trip="real")
    (said,) = G.measure(copy, model, "real", CFG).warnings
    assert said.startswith("trip real: its build is stale (2 recording(s) ingested since")
    monkeypatch.setattr(
        MiniInceptionDetector,
        "score_crops",
        lambda self, crops: [np.zeros(c.shape[:2], np.float32) for c in crops],
    )
    gap = G.measure(copy, model, "real", CFG)
    assert gap.recall == 0.0 and gap.precision is None
