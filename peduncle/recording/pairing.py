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


def slerp(q0: Sequence[float], q1: Sequence[float], f: float) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions (x, y, z, w), the short way round."""
    a = np.asarray(q0, float) / np.linalg.norm(q0)
    b = np.asarray(q1, float) / np.linalg.norm(q1)
    dot = float(a @ b)
    if dot < 0:  # q and -q are one rotation: take the nearer
        b, dot = -b, -dot
    if dot > 0.9995:  # nearly equal: a normalised lerp is exact to float precision
        q = a + f * (b - a)
        return q / np.linalg.norm(q)
    theta = np.arccos(dot)
    return (np.sin((1 - f) * theta) * a + np.sin(f * theta) * b) / np.sin(theta)


@dataclass(frozen=True)
class Pose:
    world_frame: str
    rotation: np.ndarray  # 3x3, world from camera
    translation: np.ndarray  # 3


class TransformTree:
    """Transforms by (parent, child) edge over time; the pose of a frame in its tree's root.

    ``/tf_static`` and ``/tf`` look the same here: an edge with a single transform holds at
    every time. For an edge with several, the transform at a stamp is interpolated between the
    two around it (the camera moves between /tf messages, often 10-50 ms apart); before the
    first or after the last it is that one.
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

    def _at(self, items: list[Transform], stamps: list[int], ns: int):
        """(rotation 3x3, translation) of an edge at `ns`: interpolated between the transforms
        before and after it (translation linearly, rotation by slerp), the first or last one
        outside their span (no extrapolation)."""
        i = bisect.bisect_left(stamps, ns)
        if i == len(items) or i == 0 or stamps[i] == ns:
            t = items[min(i, len(items) - 1)]
            return quaternion_matrix(t.rotation), np.asarray(t.translation, float)
        a, b = items[i - 1], items[i]
        f = (ns - stamps[i - 1]) / (stamps[i] - stamps[i - 1])
        trans = (1 - f) * np.asarray(a.translation, float) + f * np.asarray(b.translation, float)
        return quaternion_matrix(slerp(a.rotation, b.rotation, f)), trans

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
            r, t = self._at(items, stamps, stamp_ns)
            # parent_from_node composed with node_from_frame
            trans = r @ trans + t
            rot = r @ rot
            if parent in seen:  # a cycle: no root to speak of
                return None
            seen.add(parent)
            node = parent
        return Pose(node, rot, trans)
