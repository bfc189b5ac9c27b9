"""Fine-tuning MiniInception from a stored artefact (`--init-from`), frozen stages, the learning
rate scale and per-trip loss weights, on a tiny two-trip storage."""

import json
import math
from pathlib import Path

import pytest
import torch

from peduncle import artefacts, detectors, package_version
from peduncle import build as B
from peduncle import train as T
from peduncle import training_data as TD
from peduncle.cli import main
from peduncle.config import PipelineConfig
from peduncle.detectors import miniinception as MI
from peduncle.ingest.recordings import IngestOptions, ingest_paths
from peduncle.models import engine as E
from peduncle.models.miniinception import STAGES
from peduncle.sim.trip import TripSpec, write_trip
from peduncle.storage import Storage

# one optimiser step per epoch (6 training RoIs): a fit is about 2 s here
FAST = ["miniinception.working_size=32", "miniinception.epochs=1", "miniinception.batch_size=8"]
TRIP_A, TRIP_B = "2026-03-02", "2026-03-09"


@pytest.fixture(scope="module")
def cfg():
    return PipelineConfig.load(None, FAST)


@pytest.fixture(scope="module")
def storage(tmp_path_factory):
    """Trip A: 2 recordings of 1 frame; trip B: 1 recording, forced to train. All three are
    training recordings (no validation split: the fits skip validation, the quickest), so the
    training RoIs come from two trips."""
    out = tmp_path_factory.mktemp("finetune-trips")
    spec = TripSpec(("ducati",), ("cleveland", "giru"), recordings=2, frames_per_recording=1)
    write_trip(out / "a", TripSpec(**{**spec.__dict__, "seed": 5, "date": TRIP_A}))
    write_trip(
        out / "b",
        TripSpec(("ducati",), ("giru",), recordings=1, frames_per_recording=1, seed=7, date=TRIP_B),
    )
    s = Storage(tmp_path_factory.mktemp("finetune-storage"))
    for trip, split in (("a", None), ("b", "train")):
        opts = IngestOptions(annotations=str(out / trip / "annotations"))
        ingest_paths([out / trip / "recordings"], s, opts)
        # no FPFH: MiniInception reads colour crops only
        B.build(s, fruit_labels=out / "a" / "ground_truth", forced_split=split, with_features=False)
    return s


@pytest.fixture(scope="module")
def parent(storage, cfg):
    """A MiniInception trained from scratch (the same data, config and seed as the children)."""
    return T.train("miniinception", storage, cfg, TD.TrainRequest(seed=0))


@pytest.fixture(scope="module")
def tuned(storage, cfg, parent):
    """A fine-tune of `parent` (not saved), and its model's state before the first step."""
    seen = []
    real = E.train_epoch

    def spy(model, *args, **kwargs):
        if not seen:  # the state before the first optimiser step
            seen.append({k: v.clone() for k, v in model.state_dict().items()})
        return real(model, *args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(E, "train_epoch", spy)
        fitted = fit(storage, cfg, init_from=parent.ref)
    return fitted, seen[0]


def weights(path) -> dict[str, torch.Tensor]:
    return torch.load(Path(path) / MI.WEIGHTS_FILE, weights_only=True)


def trained(fitted: TD.Fitted, tmp: Path) -> dict[str, torch.Tensor]:
    """The weights a fit would store (batch norm unfolded)."""
    tmp.mkdir()
    fitted.save(tmp)
    return weights(tmp)


def manifest(path) -> dict:
    return json.loads((Path(path) / "manifest.json").read_text())


def stage_state(state: dict, stage: str) -> dict:
    return {k: v for k, v in state.items() if k.split(".")[0] == stage}


def same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def version_of(fitted: TD.Fitted) -> str:  # as the train step versions it
    facts = {"kind": MI.KIND, **fitted.version_facts, "code": package_version()}
    return artefacts.content_version(facts)


def fit(storage, cfg, **request) -> TD.Fitted:
    return MI.fit(storage, cfg, TD.TrainRequest(seed=0, **request), TD.TrainProgress())


# ---------------------------------------------------------------------------- without training


def test_the_request_validates_the_fine_tuning_fields():
    r = TD.TrainRequest(init_from="miniinception-all", trip_weights={"b": 2, "a": 0.5})
    assert r.trip_weights == (("a", 0.5), ("b", 2.0)) and r.trip_weight == {"a": 0.5, "b": 2.0}
    assert r.learning_rate_scale == TD.FINE_TUNE_LR_SCALE == 0.1  # the fine-tuning default
    assert TD.TrainRequest().learning_rate_scale == 1.0  # from scratch: the config's lr
    assert TD.TrainRequest(init_from="m-all@v1", lr_scale=0.5).learning_rate_scale == 0.5
    assert TD.TrainRequest(trip_weights=[("a", 3)]).fine_tuning_options() == ["trip_weights"]
    bad = [
        {"init_from": "m", "freeze": -1},
        {"init_from": "m", "freeze": 1.5},
        {"init_from": "m", "lr_scale": 0},
        {"init_from": "m", "lr_scale": -0.1},
        {"init_from": "m", "lr_scale": math.nan},
        {"init_from": "m", "lr_scale": math.inf},
        {"freeze": 2},  # freezing a random network: needs init_from
        {"lr_scale": 0.1},
        {"init_from": "m@"},
        {"trip_weights": {"a": -1}},
        {"trip_weights": {"a": math.nan}},
        {"trip_weights": {"a": math.inf}},
        {"trip_weights": [("a", 1), ("a", 2)]},
        {"trip_weights": [("", 1)]},
        {"trip_weights": ["a=1"]},
        {"epochs": 0},  # before: the config's epochs, silently
        {"epochs": -3},
    ]
    for fields in bad:
        with pytest.raises(ValueError):
            TD.TrainRequest(**fields)


def test_freeze_stops_gradients_and_keeps_frozen_batch_norm_in_eval_mode():
    model = E.new_model(0)
    assert E.freeze(model, 2) == ("conv1", "conv2")
    E.train_mode(model, ("conv1", "conv2"))
    assert not any(m.training for m in model.conv2.modules()) and model.conv3.training
    assert not any(p.requires_grad for p in model.conv1.parameters())
    assert all(p.requires_grad for p in model.conv3.parameters())
    assert len(STAGES) == 9 and STAGES[-1] == "fc"
    E.check_freeze(8)  # every stage but fc
    with pytest.raises(ValueError, match="freeze 0..8"):
        E.check_freeze(9)


def test_the_weighted_loss_counts_each_sample_its_weight_times():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(1, 2, 40, generator=g)
    target = torch.randint(0, 2, (1, 40), generator=g).to(torch.uint8)
    target[0, ::7] = E.IGNORE
    w = torch.tensor([0.7, 4.0])
    ones = torch.ones(1, 40)
    assert torch.allclose(E.weighted_loss_fn(logits, target, w, ones), E.loss_fn(logits, target, w))
    half = torch.cat([torch.full((1, 20), 3.0), torch.zeros(1, 20)], 1)
    t = target[0].long()
    nll = -torch.log_softmax(logits[0], 0)[t.clamp(max=1), torch.arange(40)]
    keep = t != E.IGNORE
    cw = w[t.clamp(max=1)]
    expected = (cw * nll * half[0] * keep).sum() / (cw * keep).sum()
    assert torch.allclose(E.weighted_loss_fn(logits, target, w, half), expected)


# ---------------------------------------------------------------------------- fine-tuning


def test_a_fine_tune_starts_from_the_parents_weights(parent, tuned, cfg, tmp_path):
    fitted, start = tuned
    assert same(start, weights(parent.path))
    end = trained(fitted, tmp_path / "w")
    assert end.keys() == start.keys() and not same(end, start)  # and then it trained
    assert fitted.manifest["fine_tuning"]["lr"] == pytest.approx(cfg.miniinception.lr * 0.1)
    # the same inputs as the parent, but fine-tuned: a version of its own
    assert version_of(fitted) != parent.version


def test_fine_tune_artefact_manifest_version_and_frozen_stages(storage, cfg, parent):
    child = T.train(
        "miniinception", storage, cfg, TD.TrainRequest(seed=0, init_from=parent.name, freeze=3)
    )
    assert child.name == parent.name and child.version != parent.version
    assert child.details["init_from"] == parent.ref
    m, pm = manifest(child.path), manifest(parent.path)
    ft = m["fine_tuning"]
    assert ft["parent"]["ref"] == parent.ref and ft["parent"]["kind"] == "miniinception"
    assert ft["parent"]["version"] == parent.version and ft["parent"]["init_from"] is None
    assert ft["parent"]["datasets"] == pm["datasets"]  # what the parent was trained on
    assert ft["parent"]["train_frames"] == pm["train_frames"]
    assert ft["freeze"] == 3 and ft["frozen"] == ["conv1", "conv2", "conv3"]
    assert ft["lr_scale"] == 0.1 and "trip_weights" not in m["training"]
    assert m["datasets"]["rois"]["rows"] > 0 and m["train_frames"]["used"] == 3  # this run's
    # frozen stages (weights and batch-norm statistics) are the parent's, byte for byte
    cw, pw = weights(child.path), weights(parent.path)
    for stage in STAGES[:3]:
        assert same(stage_state(cw, stage), stage_state(pw, stage)), stage
    for stage in ("inception4", "fc"):
        assert not same(stage_state(cw, stage), stage_state(pw, stage)), stage
    # the fine-tune is now the name's latest; the parent stays loadable by version
    assert detectors.resolve_ref(storage, parent.name) == child.path
    assert detectors.load(storage, parent.ref).manifest["version"] == parent.version


def test_trip_weights_change_the_training_deterministically(storage, cfg, parent, tuned, tmp_path):
    a = fit(storage, cfg, init_from=parent.ref, trip_weights={TRIP_B: 3.0})
    b = fit(storage, cfg, init_from=parent.ref, trip_weights={TRIP_B: 3.0})
    plain = tuned[0]
    state = [trained(f, tmp_path / str(i)) for i, f in enumerate((a, b, plain))]
    assert same(state[0], state[1])  # same inputs and seed: identical weights
    assert a.manifest["training"]["step_losses"] == b.manifest["training"]["step_losses"]
    assert not same(state[0], state[2])
    assert a.manifest["training"]["step_losses"] != plain.manifest["training"]["step_losses"]
    tw = a.manifest["training"]["trip_weights"]
    assert tw["weights"] == {TRIP_B: 3.0} and tw["train_rois_by_trip"].keys() == {TRIP_A, TRIP_B}
    assert version_of(a) != version_of(plain)
    with pytest.raises(ValueError, match="no training RoI comes from that trip"):
        fit(storage, cfg, trip_weights={"2020-01-01": 2.0})
    with pytest.raises(TD.TrainError, match="weight 0"):
        fit(storage, cfg, trip_weights={TRIP_A: 0, TRIP_B: 0})


def test_a_bad_parent_is_a_clear_error(storage, cfg, parent):
    def tune(kind="miniinception", **request):
        return T.train(kind, storage, cfg, TD.TrainRequest(**request))

    with pytest.raises(TD.InitFromError, match="miniinception-nope: no such model"):
        tune(init_from="miniinception-nope")
    with pytest.raises(TD.InitFromError, match=f"{parent.name}@v000: no such model"):
        tune(init_from=f"{parent.name}@v000")
    artefacts.save(storage, "colour-only-all", "v1", lambda d: None, {"kind": "colour-only"})
    with pytest.raises(TD.InitFromError, match="colour-only-all@v1: it is a colour-only model"):
        tune(init_from="colour-only-all@v1")
    for kind in ("pfh-svm", "colour-only"):
        with pytest.raises(ValueError, match="only miniinception can be fine-tuned"):
            tune(kind, init_from=parent.ref)
    with pytest.raises(ValueError, match="only miniinception"):
        tune("pfh-svm", trip_weights={TRIP_A: 2.0})
    with pytest.raises(ValueError, match="freeze 9"):
        tune(init_from=parent.ref, freeze=9)


def test_cli_train_init_from(storage, parent, capsys):
    common = [*sum((["--set", f] for f in FAST), []), "--json", "train", "--model"]
    where = ["--storage", str(storage.root)]
    rc = main(
        [
            *common,
            "miniinception",
            *where,
            "--init-from",
            parent.ref,
            "--freeze",
            "2",
            "--lr-scale",
            "0.5",
            "--trip-weight",
            f"{TRIP_B}=2",
            "--train-frames",
            "3",
        ]
    )
    out = capsys.readouterr()
    assert rc == 0, out.err
    summary = json.loads(out.out)
    assert summary["name"] == "miniinception-all-3f"
    assert summary["details"]["init_from"] == parent.ref
    assert f"fine-tuned from {parent.ref}, conv1, conv2 frozen" in out.err
    m = manifest(summary["path"])
    assert m["fine_tuning"]["lr_scale"] == 0.5 and m["fine_tuning"]["freeze"] == 2
    assert m["training"]["trip_weights"]["weights"] == {TRIP_B: 2.0}
    # a missing parent, a kind that cannot be fine-tuned, a bad option: exit 2, one line
    for args, message in [
        (["miniinception", *where, "--init-from", "miniinception-nope"], "no such model"),
        (["pfh-svm", *where, "--init-from", parent.ref], "only miniinception can be fine-tuned"),
        (["miniinception", *where, "--freeze", "1"], "give init_from too"),
    ]:
        assert main([*common, *args]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("error:") == 1
    with pytest.raises(SystemExit) as exc:
        main([*common, "miniinception", *where, "--trip-weight", "2026-03-09"])
    assert exc.value.code == 2 and "give TRIP=W" in capsys.readouterr().err


def test_a_fine_tune_of_a_fine_tune_records_its_whole_ancestry():
    """Sweep 20, B2: a parent's own parent was recorded by its ref alone, so a fine-tune of a
    fine-tune was scored as held out on its grandparent's training recordings."""
    from peduncle.training_data import learnt_from, training_recordings

    def parent(name, version, manifest):
        return MI.Parent(name, version, f"/m/{name}/{version}", manifest, {})

    grand = {"datasets": {"rois": {"parts": ["g"]}}, "learnt_colours": ["cg"]}
    middle = {"datasets": {"rois": {"parts": ["p"]}}}
    middle["fine_tuning"] = {"parent": parent("m", "v1", grand).facts()}
    child = {"datasets": {"rois": {"parts": ["c"]}}}
    child["fine_tuning"] = {"parent": parent("m", "v2", middle).facts()}
    assert child["fine_tuning"]["parent"]["init_from"] == "m@v1"
    assert training_recordings(child) == {"c", "p", "g"}  # before: no "g"

    class NoFrames:  # learnt_from reads the recordings' digests only when there are frames
        def keys(self, name):
            return []

    assert learnt_from(NoFrames(), child, {"g", "x"}) == {"g"}
