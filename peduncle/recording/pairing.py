"""Pairing colour with depth by header stamp; calibration and camera pose per frame.

Pure functions over stamps: no assumption about message order, stamp spacing or how many
calibration / transform messages a recording has.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .decode import Calibration, Transform, quaternion_matrix


@dataclass(frozen=True)
class Pairing:
    pairs: list[tuple[int, int]]  # (colour index, depth index), sorted by colour stamp
    unpaired_colour: list[int]
    unpaired_depth: list[int]


def pair_by_stamp(colour: Sequence[int], depth: Sequence[int], tolerance_ns: int) -> Pairing:
    """One-to-one pairs of colour and depth stamps at most `tolerance_ns` apart.

    Closest pairs are taken first (ties: earlier colour, then earlier depth), so a dropped
    message leaves its neighbours paired with their own partners rather than shifting every
    pair by one. Indices refer to the input sequences, which need not be sorted.
    """
    d_order = sorted(range(len(depth)), key=lambda i: (depth[i], i))
    d_sorted = [depth[i] for i in d_order]
    edges = []
    for ci, c in enumerate(colour):
        lo = bisect.bisect_left(d_sorted, c - tolerance_ns)
        hi = bisect.bisect_right(d_sorted, c + tolerance_ns)
        for k in range(lo, hi):
            di = d_order[k]
            edges.append((abs(depth[di] - c), c, depth[di], ci, di))
    edges.sort()
    used_c: set[int] = set()
    used_d: set[int] = set()
    pairs = []
    for _, _, _, ci, di in edges:
        if ci not in used_c and di not in used_d:
            used_c.add(ci)
            used_d.add(di)
            pairs.append((ci, di))
    pairs.sort(key=lambda p: (colour[p[0]], p[0]))
    return Pairing(
        pairs,
        [i for i in range(len(colour)) if i not in used_c],
        [i for i in range(len(depth)) if i not in used_d],
    )


class CalibrationLookup:
    """The nearest calibration at or before a stamp (the earliest one for frames before all)."""

    def __init__(self, calibrations: Sequence[Calibration]) -> None:
        self._items = sorted(calibrations, key=lambda c: c.stamp_ns)
        self._stamps = [c.stamp_ns for c in self._items]

    def __len__(self) -> int:
        return len(self._items)

    def at(self, stamp_ns: int) -> tuple[Calibration | None, bool]:
        """(calibration, preceding?): False when the only ones come after the stamp."""
        if not self._items:
            return None, False
        i = bisect.bisect_right(self._stamps, stamp_ns) - 1
        if i < 0:
            return self._items[0], False
        return self._items[i], True


@dataclass(frozen=True)
class Pose:
    world_frame: str
    rotation: np.ndarray  # 3x3, world from camera
    translation: np.ndarray  # 3


class TransformTree:
    """Transforms by (parent, child) edge over time; the pose of a frame in its tree's root.

    ``/tf_static`` and ``/tf`` look the same here: an edge with a single transform holds at
    every time. For an edge with several, the one nearest in time is used.
    """

    def __init__(self, transforms: Sequence[Transform]) -> None:
        edges: dict[str, dict[str, list[Transform]]] = {}
        for t in transforms:
            if t.child and t.parent and t.child != t.parent:
                edges.setdefault(t.child, {}).setdefault(t.parent, []).append(t)
        self._parent: dict[str, tuple[str, list[Transform], list[int]]] = {}
        for child, by_parent in edges.items():
            # a child with several parents (a broken tree): take the most often published
            parent, items = max(by_parent.items(), key=lambda kv: (len(kv[1]), kv[0]))
            items = sorted(items, key=lambda t: t.stamp_ns)
            self._parent[child] = (parent, items, [t.stamp_ns for t in items])

    def __bool__(self) -> bool:
        return bool(self._parent)

    def _nearest(self, items: list[Transform], stamps: list[int], ns: int) -> Transform:
        i = bisect.bisect_left(stamps, ns)
        if i == 0:
            return items[0]
        if i == len(items):
            return items[-1]
        return items[i] if stamps[i] - ns < ns - stamps[i - 1] else items[i - 1]

    def pose(self, frame: str, stamp_ns: int) -> Pose | None:
        """Root-from-`frame` at `stamp_ns`, or None when `frame` is not in the tree."""
        if frame not in self._parent:
            return None
        rot = np.eye(3)
        trans = np.zeros(3)
        seen = {frame}
        node = frame
        while node in self._parent:
            parent, items, stamps = self._parent[node]
            t = self._nearest(items, stamps, stamp_ns)
            r = quaternion_matrix(t.rotation)
            # parent_from_node composed with node_from_frame
            trans = r @ trans + np.asarray(t.translation)
            rot = r @ rot
            if parent in seen:  # a cycle: no root to speak of
                return None
            seen.add(parent)
            node = parent
        return Pose(node, rot, trans)
