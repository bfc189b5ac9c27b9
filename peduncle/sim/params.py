"""Cultivar and site parameter sets of the synthetic greenhouse (defaults in data/greenhouse.toml)."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np


def load_greenhouse(path: str | Path | None = None) -> dict[str, Any]:
    if path is None:
        text = resources.files("peduncle.data").joinpath("greenhouse.toml").read_text()
    else:
        text = Path(path).read_text()
    data = tomllib.loads(text)
    for key in ("cultivar", "site", "plant"):
        if key not in data:
            raise ValueError(f"greenhouse parameters {path or 'greenhouse.toml'}: missing [{key}]")
    return data


@cache
def _default() -> dict[str, Any]:
    return load_greenhouse()


def cultivar_names() -> tuple[str, ...]:
    return tuple(_default()["cultivar"])


def site_names() -> tuple[str, ...]:
    return tuple(_default()["site"])


@dataclass(frozen=True)
class ParamSet:
    """A named parameter set with sampling helpers over its [low, high] ranges."""

    name: str
    values: dict[str, Any]

    def uniform(self, rng: np.random.Generator, key: str) -> float:
        lo, hi = self.values[key]
        return float(rng.uniform(lo, hi))

    def integer(self, rng: np.random.Generator, key: str) -> int:
        lo, hi = self.values[key]
        return int(rng.integers(lo, hi + 1))

    def choice(self, rng: np.random.Generator, key: str) -> Any:
        options = self.values[key]
        return options[int(rng.integers(len(options)))]

    def hsv(self, rng: np.random.Generator, key: str) -> np.ndarray:
        """A colour drawn from an HSV range (hue may wrap through 0), returned as RGB in 0..1."""
        (h0, s0, v0), (h1, s1, v1) = self.values[key]
        if h1 < h0:
            h1 += 360.0
        h = rng.uniform(h0, h1) % 360.0
        return hsv_to_rgb(np.array([h, rng.uniform(s0, s1), rng.uniform(v0, v1)]))

    def __getitem__(self, key: str) -> Any:
        return self.values[key]


def cultivar(name: str, data: dict[str, Any] | None = None) -> ParamSet:
    table = (data or _default())["cultivar"]
    if name not in table:
        raise ValueError(f"unknown cultivar {name!r} (known: {', '.join(table)})")
    return ParamSet(name, table[name])


def site(name: str, data: dict[str, Any] | None = None) -> ParamSet:
    table = (data or _default())["site"]
    if name not in table:
        raise ValueError(f"unknown site {name!r} (known: {', '.join(table)})")
    return ParamSet(name, table[name])


# [plant] keys with a default here (a greenhouse file may set them; its value wins): the node's
# fork and the 3D calyx, drawn only when a scene's structure asks for them (sim/structure.py;
# docs/simulator.md, "Node fork and 3D calyx (opt-in)"). Lengths in metres, angles in degrees,
# [low, high] sampled uniformly.
PLANT_DEFAULTS: dict[str, Any] = {
    # a pepper shoot forks at every fruit node: besides the branch it hangs from, the node
    # carries this many more shoots (a trained crop's side shoot, kept to a leaf or two) ...
    "fork_shoots": [1, 2],
    "fork_radius": [0.8, 1.25],  # ... as thick as the fruit's own peduncle times this
    "fork_length": [0.05, 0.15],  # to the shoot's pruned tip or its leaf
    "fork_elevation": [-30.0, 45.0],  # above the horizontal (loaded shoots sag below it)
    "fork_leaf_probability": 0.6,  # a leaf at the tip (else a pruned stub)
    # the calyx: a cup clasping the peduncle's base and sepals spread over the fruit's top
    "sepals": [5, 7],
    "calyx_cup_radius": [1.6, 2.4],  # the cup at the fruit, in peduncle radii
    "calyx_cup_height": [0.004, 0.012],  # how far up the peduncle the cup reaches from the hollow
    "sepal_reach": [0.40, 0.70],  # a sepal's tip from the fruit's axis, in fruit radii
    "sepal_width": [0.006, 0.012],  # at its base
    "sepal_lift": [0.001, 0.0025],  # fleshy: it stands this far off the fruit
    "sepal_curl": [0.0, 0.005],  # its tip curls this much further off the fruit
}


def plant(data: dict[str, Any] | None = None) -> ParamSet:
    return ParamSet("plant", {**PLANT_DEFAULTS, **(data or _default())["plant"]})


def _table(name: str, data: dict[str, Any] | None) -> ParamSet:
    table = (data or _default()).get(name)
    if table is None:
        raise ValueError(f"greenhouse parameters: missing [{name}] (needed for this option)")
    return ParamSet(name, table)


def wide(data: dict[str, Any] | None = None) -> ParamSet:
    """The wide view's layout and camera ([wide])."""
    return _table("wide", data)


def appearance(data: dict[str, Any] | None = None) -> ParamSet:
    """The levels of the appearance effects ([appearance])."""
    return _table("appearance", data)


def shifted(params: ParamSet, keys: tuple[str, ...], shift: tuple[float, float, float]) -> ParamSet:
    """`params` with the HSV ranges of `keys` moved: hue + shift[0] (degrees), saturation and
    value times shift[1] and shift[2] (clipped to 0..1)."""
    dh, ks, kv = shift
    values = dict(params.values)
    for key in keys:
        if key in values:
            values[key] = [
                [(h + dh) % 360.0, min(s * ks, 1.0), min(v * kv, 1.0)] for h, s, v in values[key]
            ]
    return ParamSet(params.name, values)


def hsv_to_rgb(hsv: np.ndarray) -> np.ndarray:
    """HSV (H in degrees, S and V in 0..1) to RGB in 0..1; works on (..., 3) arrays."""
    hsv = np.asarray(hsv, dtype=np.float64)
    if hsv.ndim == 1:  # one colour: the same arithmetic without building the table
        h, s, v = hsv[0] / 60.0, hsv[1], hsv[2]
        f = h - np.floor(h)
        p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
        table = ((v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q))
        return np.array(table[int(np.floor(h)) % 6], dtype=np.float64)
    h, s, v = hsv[..., 0] / 60.0, hsv[..., 1], hsv[..., 2]
    i = np.floor(h).astype(int) % 6
    f = h - np.floor(h)
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    table = np.stack(
        [
            np.stack(x, -1)
            for x in ((v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q))
        ]
    )
    return np.take_along_axis(table, i[None, ..., None].repeat(3, -1), 0)[0]
