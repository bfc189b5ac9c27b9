"""The node's fork and the 3D calyx (opt-in plant structure): parsed and refused, off by default
with no random draw (the default close-up is `test_wide.py`'s, unchanged), on they add their
geometry, and trips, recordings and `sim-hardness` carry the option."""

import hashlib
import json

import numpy as np
import pytest
from mcap.reader import make_reader

from peduncle.cli import main
from peduncle.config import CameraConfig, PipelineConfig
from peduncle.sim import hardness as H
from peduncle.sim import meshes as M
from peduncle.sim import params as P
from peduncle.sim import trip as T
from peduncle.sim.generate import simulate_frame, simulate_recording, view_camera
from peduncle.sim.scene import UP, SceneBuilder, sample_scene
from peduncle.sim.structure import Structure, parse_structure
from peduncle.sim.wide import sample_wide_scene

# `simulate_frame(default_rng(7), "ducati", "giru", structure="all")`: the label digests the
# branch that first built the fork and the calyx (on by default there) recorded for this frame,
# so the opt-in path is the simulator its measurements were made on (docs/simulator.md, "Node
# fork and 3D calyx (opt-in)"). Labels are exact on every CPU (test_wide.py).
WITH_BOTH_DIGESTS = {
    "parts": "25295835bcb21cbc1747791e60036db3b6389b1420bc13d374e0d5e3778b5348",
    "instances": "a6cf5bbbfce00648806c149bb48cfc20afbcc8c6783e6bb70f0e1106203ffae7",
    "annotation": "c80bd0d2aa46875d6f1ca784ba2b55d71dfe5d62b8b19491b088af84f0a81db6",
}


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def builder(seed: int) -> SceneBuilder:
    return SceneBuilder(
        np.random.default_rng(seed), P.cultivar("ducati"), P.site("giru"), P.plant()
    )


def test_structure_options():
    assert parse_structure(None) == parse_structure("none") == Structure()
    assert parse_structure("none").plain and parse_structure("none").describe() == "none"
    assert parse_structure("fork") == Structure(fork=True)
    assert parse_structure(" Calyx ") == Structure(calyx=True)
    both = Structure(fork=True, calyx=True)
    assert parse_structure("fork,calyx") == parse_structure("calyx, fork") == both
    assert parse_structure("all") == both and both.describe() == "fork,calyx"
    assert parse_structure(both) is both
    for bad in ("sepals", "", "fork,leaf", "none,fork", "all,fork"):
        with pytest.raises(ValueError, match="unknown plant structure"):
            parse_structure(bad)


def test_trip_spec_structure():
    default = T.TripSpec()
    assert "structure" not in default.as_dict() and default.metadata() == {}
    assert T.TripSpec(structure="none").as_dict() == default.as_dict()
    spec = T.TripSpec(structure="all")
    assert spec.as_dict()["structure"] == "fork,calyx"
    assert spec.metadata() == {"structure": "fork,calyx"}  # view and appearance stay default
    wide = T.TripSpec(view="wide", structure="calyx")
    assert set(wide.metadata()) == {"view", "appearance", "structure"}
    with pytest.raises(ValueError, match="unknown plant structure"):
        T.TripSpec(structure="sepals")


def counting(monkeypatch) -> dict[str, int]:
    """Count the builder's calls of add_fork, add_calyx and add_peduncle (the fruit with a
    peduncle), each still doing its work, and the triangles each adds (`<name> triangles`)."""
    calls = {"add_fork": 0, "add_calyx": 0, "add_peduncle": 0}
    for name in list(calls):
        calls[f"{name} triangles"] = 0
        original = getattr(SceneBuilder, name)

        def wrapped(self, *a, _original=original, _name=name, **k):
            before = sum(map(len, self.mesh.part))
            calls[_name] += 1
            out = _original(self, *a, **k)
            calls[f"{_name} triangles"] += sum(map(len, self.mesh.part)) - before
            return out

        monkeypatch.setattr(SceneBuilder, name, wrapped)
    return calls


def closeup_scene(seed: int, structure: Structure | None = None):
    rng = np.random.default_rng(seed)
    args = (rng, P.cultivar("mercuno"), P.site("cleveland"), P.plant(), CameraConfig())
    scene = sample_scene(*args) if structure is None else sample_scene(*args, structure=structure)
    return scene, rng


def test_off_draws_nothing_and_builds_the_default_scene(monkeypatch):
    calls = counting(monkeypatch)
    scene, rng = closeup_scene(11, Structure())
    assert calls["add_fork"] == calls["add_calyx"] == 0 and calls["add_peduncle"] >= 1
    default, default_rng = closeup_scene(11)
    assert rng.bit_generator.state == default_rng.bit_generator.state  # the same draws
    for key, array in default.mesh.items():
        assert np.array_equal(scene.mesh[key], array), key


@pytest.mark.parametrize("text", ["fork", "calyx", "fork,calyx"])
def test_each_part_is_built_only_when_asked(monkeypatch, text):
    calls = counting(monkeypatch)
    structure = parse_structure(text)
    with_it, _ = closeup_scene(11, structure)
    fruit = calls["add_peduncle"]  # the target and its neighbours
    assert calls["add_fork"] == (fruit if structure.fork else 0)
    assert calls["add_calyx"] == (fruit if structure.calyx else 0)
    # their geometry: fork shoots (stem tubes, some with a leaf), the calyx's fruit tissue
    for name in ("add_fork", "add_calyx"):
        assert (calls[f"{name} triangles"] >= 100 * calls[name]) and (calls[name] > 0) == (
            getattr(structure, name[4:])
        )
    again, _ = closeup_scene(11, structure)  # deterministic for a seed
    assert np.array_equal(again.mesh["vertices"], with_it.mesh["vertices"])


def test_wide_views_take_the_structure_too(monkeypatch):
    calls = counting(monkeypatch)
    args = (P.cultivar("ducati"), P.site("giru"), P.plant(), view_camera("wide"))
    scene = sample_wide_scene(np.random.default_rng(3), *args, structure=Structure(True, True))
    assert calls["add_calyx"] == len(scene.fruits)  # every fruit
    assert calls["add_fork"] == sum(f.row == 0 for f in scene.fruits) > 0  # the front row's nodes
    calls.update(add_fork=0, add_calyx=0)
    sample_wide_scene(np.random.default_rng(3), *args)
    assert calls["add_fork"] == calls["add_calyx"] == 0


def test_the_calyx_is_fruit_tissue_over_the_fruit_top():
    b = builder(5)
    inst, shape, top, rot, _ = b.add_fruit(np.zeros(3), UP)
    curve, radius = b.peduncle_curve(top, UP, shape, np.array([1.0, 0.0, 0.0]), False)
    b.add_peduncle(curve, radius)
    k = len(b.mesh.part)
    b.add_calyx(inst, shape, top, rot, curve, radius)
    part, instance = np.concatenate(b.mesh.part[k:]), np.concatenate(b.mesh.instance[k:])
    assert (part == M.FRUIT).all() and (instance == inst).all()  # the fruit's own tissue
    assert (np.concatenate(b.mesh.material[k:]) == M.MATTE).all()
    n_ring, sides = b.calyx_cup_grid
    cup = 2 * (n_ring - 1) * sides
    sepal = len(M.grid_triangles(*b.sepal_grid))
    assert len(b.mesh.part) - k == 1 + (len(part) - cup) // sepal
    assert 5 <= (len(part) - cup) // sepal <= 7 and (len(part) - cup) % sepal == 0
    verts = np.concatenate(b.mesh.vertices[k:])
    assert verts[:, 2].min() > 0.0  # on the fruit's upper half (centre at 0, axis up)
    assert np.linalg.norm(verts[:, :2], axis=1).max() < 0.8 * shape.radius  # over the top


def test_the_fork_adds_shoots_of_the_peduncle_thickness_at_the_node():
    b = builder(6)
    node, radius = np.array([0.02, 0.04, 0.09]), 0.004
    k, first = len(b.mesh.part), b.mesh._next_instance
    b.add_fork(node, radius, np.zeros(3))
    shoots = [i for i in range(k, len(b.mesh.part)) if b.mesh.part[i][0] == M.STEM]
    assert 1 <= len(shoots) <= 2
    assert {int(b.mesh.instance[i][0]) for i in shoots} <= set(range(first, b.mesh._next_instance))
    lo, hi = P.plant()["fork_radius"]
    for i in shoots:
        ring = b.mesh.vertices[i][:10]  # the first ring of the tube (10 sides), at the node
        r = np.linalg.norm(ring - node, axis=1)
        assert np.all((r > 0.99 * 1.15 * lo * radius) & (r < 1.01 * 1.15 * hi * radius))


def test_the_frame_with_both_is_the_branch_s_scene():
    f = simulate_frame(np.random.default_rng(7), "ducati", "giru", structure="all")
    got = {
        "parts": sha(f.rendered.parts.tobytes()),
        "instances": sha(f.rendered.instances.tobytes()),
        "annotation": sha(f.annotation.tobytes()),
    }
    assert got == WITH_BOTH_DIGESTS


def test_a_trip_records_its_structure(tmp_path):
    spec = T.TripSpec(("mercuno",), ("giru",), 1, 1, seed=3, structure="calyx")
    T.write_trip(tmp_path, spec)
    assert json.loads((tmp_path / "trip.json").read_text())["spec"]["structure"] == "calyx"
    stem = T.recording_stem("mercuno", "giru", spec, 0)
    with open(tmp_path / "recordings" / f"{stem}.mcap", "rb") as fh:
        meta = {m.name: dict(m.metadata) for m in make_reader(fh).iter_metadata()}
    assert meta["field_trip"]["structure"] == "calyx" and "view" not in meta["field_trip"]
    ann = sorted((tmp_path / "annotations" / stem).glob("*.png"))
    frame = next(simulate_recording(3, "mercuno", "giru", 0, 1, structure="calyx"))
    assert len(ann) == 1 and ann[0].read_bytes() == T.png_bytes(frame.annotation)
    with pytest.raises(ValueError, match="unknown plant structure"):
        next(simulate_recording(3, "mercuno", "giru", 0, 1, structure="sepals"))


def test_sim_hardness_simulates_with_the_structure(monkeypatch):
    calls = counting(monkeypatch)
    frames = list(H.sim_frames(777, "ducati", ["giru"], 1, 1, PipelineConfig(), structure="fork"))
    assert len(frames) == 1 and calls["add_fork"] >= 1 and calls["add_calyx"] == 0
    with pytest.raises(ValueError, match="unknown plant structure"):
        H.hardness(("ducati",), ["giru"], 1, 1, 777, PipelineConfig(), structure="sepals")


def test_the_commands_refuse_a_bad_structure_before_simulating(tmp_path):
    out = tmp_path / "trip"
    assert main(["simulate", str(out), "--structure", "sepals", "--frames-per-recording", "1"]) == 2
    assert not out.exists()
    assert main(["sim-hardness", "--structure", "fork,leaf", "--frames", "1"]) == 2
