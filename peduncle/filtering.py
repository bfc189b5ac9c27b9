"""The study's post-filter, shared by both detectors (blueprint, steps 1-5).

1. threshold the scores; 2. keep what has depth (project to 3D); 3. delete pepper points (the HSV
detector's verdict); 4. delete points outside the 3D peduncle box; 5. Euclidean clustering
(tolerance 3 mm, clusters of 5..25,000 points) and keep the largest cluster.

`filter_peduncle` runs the filter at one threshold with Open3D's DBSCAN (`min_points=1` is
single-linkage Euclidean clustering). `filter_curve` gives the outcome at every threshold of a
grid without redoing what does not depend on the threshold: steps 2-4 are one mask, and the 3 mm
neighbour graph among the surviving points is built once. Its maximum spanning forest, with each
edge weighted by the lower score of its two points, has at every threshold t exactly the
clusters of the points scoring >= t (a property of maximum spanning forests), so one sweep
from the highest threshold down, joining points and forest edges as they pass it, gives every
threshold's clusters.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import minimum_spanning_tree
from scipy.spatial import cKDTree

from .config import FilterConfig
from .geometry import Box3D
from .metrics import NEGATIVE, POSITIVE, Counts


@dataclass
class FilterResult:
    kept: dict[str, np.ndarray]  # step name -> bool mask over the input points, after that step
    cluster: np.ndarray  # indices of the final cluster's points (empty: nothing survived)

    @property
    def counts(self) -> dict[str, int]:
        return {k: int(v.sum()) for k, v in self.kept.items()}


def static_mask(
    n: int,
    is_pepper: np.ndarray,
    box: Box3D | None,
    xyz: np.ndarray,
    has_depth: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Steps 2-4 as masks that do not depend on the threshold (cumulative)."""
    depth = np.ones(n, bool) if has_depth is None else np.asarray(has_depth, bool)
    not_pepper = depth & ~np.asarray(is_pepper, bool)
    in_box = not_pepper & (box.contains(xyz) if box is not None else np.zeros(n, bool))
    return {"depth": depth, "not_pepper": not_pepper, "in_box": in_box}


def largest_cluster(labels: np.ndarray, cfg: FilterConfig) -> int | None:
    """The label of the largest cluster within the size bounds (ties: the lowest label)."""
    labels = labels[labels >= 0]
    if labels.size == 0:
        return None
    sizes = np.bincount(labels)
    ok = (sizes >= cfg.min_cluster_points) & (sizes <= cfg.max_cluster_points)
    if not ok.any():
        return None
    sizes = np.where(ok, sizes, -1)
    return int(np.argmax(sizes))


def euclidean_clusters(xyz: np.ndarray, tolerance: float) -> np.ndarray:
    """Single-linkage Euclidean clustering with Open3D (DBSCAN, min_points=1): a label per point."""
    if len(xyz) == 0:
        return np.zeros(0, np.int64)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(xyz, np.float64)))
    return np.asarray(
        pcd.cluster_dbscan(eps=tolerance, min_points=1, print_progress=False), np.int64
    )


def filter_peduncle(
    xyz: np.ndarray,
    scores: np.ndarray,
    is_pepper: np.ndarray,
    box: Box3D | None,
    cfg: FilterConfig = FilterConfig(),
    threshold: float | None = None,
    has_depth: np.ndarray | None = None,
) -> FilterResult:
    """Steps 1-5 at one threshold (default cfg.threshold); what survives each step."""
    t = cfg.threshold if threshold is None else threshold
    n = len(scores)
    step1 = np.asarray(scores) >= t
    kept = {"threshold": step1}
    for name, mask in static_mask(n, is_pepper, box, xyz, has_depth).items():
        kept[name] = step1 & mask
    candidates = np.flatnonzero(kept["in_box"])
    labels = euclidean_clusters(xyz[candidates], cfg.cluster_tolerance_m)
    best = largest_cluster(labels, cfg)
    cluster = candidates[labels == best] if best is not None else np.zeros(0, np.int64)
    final = np.zeros(n, bool)
    final[cluster] = True
    kept["cluster"] = final
    return FilterResult(kept, cluster)


def _largest_per_threshold(
    s: np.ndarray,
    forest: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
    thresholds: np.ndarray,
    pos: np.ndarray,
    neg: np.ndarray,
    cfg: FilterConfig,
) -> list[tuple[int, int, int]]:
    """(size, positives, negatives) of the cluster step 5 keeps at each threshold.

    One sweep from the highest threshold down: points join as their score passes it and forest
    edges as their weight does (union-find with each cluster's size, counts and lowest point
    index), so every threshold costs only what changed since the last. The largest cluster
    within the size bounds wins, ties to the one whose first point comes first (DBSCAN's
    numbering); a heap holds the candidates, stale entries dropped as they surface.
    """
    n = len(s)
    parent = list(range(n))
    size, first = [1] * n, list(range(n))
    n_pos, n_neg = pos.astype(int).tolist(), neg.astype(int).tolist()
    by_score = np.argsort(-s, kind="stable").tolist()
    edges: list = []
    if forest is not None:
        order = np.argsort(-forest[2], kind="stable")
        rows, cols, weights = (a[order].tolist() for a in forest)
        edges = list(zip(rows, cols, weights, strict=True))
    heap: list[tuple[int, int, int]] = []  # (-size, first index, root)
    scores = s.tolist()

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    out: dict[int, tuple[int, int, int]] = {}
    p = e = 0
    for k in np.argsort(-thresholds, kind="stable").tolist():
        t = thresholds[k]
        while p < n and scores[by_score[p]] >= t:
            i = by_score[p]
            heapq.heappush(heap, (-1, i, i))
            p += 1
        while e < len(edges) and edges[e][2] >= t:
            a, b = find(edges[e][0]), find(edges[e][1])
            e += 1
            if a == b:
                continue
            if size[a] < size[b]:
                a, b = b, a
            parent[b] = a
            size[a] += size[b]
            first[a] = min(first[a], first[b])
            n_pos[a] += n_pos[b]
            n_neg[a] += n_neg[b]
            heapq.heappush(heap, (-size[a], first[a], a))
        result = (0, 0, 0)
        while heap:
            neg_size, f, r = heap[0]
            if parent[r] != r or size[r] != -neg_size or first[r] != f:
                heapq.heappop(heap)  # merged into another cluster, or grown since
            elif -neg_size > cfg.max_cluster_points:
                heapq.heappop(heap)  # too large, and clusters only grow as t falls
            else:
                if -neg_size >= cfg.min_cluster_points:
                    result = (-neg_size, n_pos[r], n_neg[r])
                break
        out[k] = result
    return [out[k] for k in range(len(thresholds))]


@dataclass
class CurveResult:
    thresholds: np.ndarray
    raw: list[Counts]  # step 1 only, per threshold
    filtered: list[Counts]  # after step 5, per threshold
    cluster_sizes: np.ndarray  # per threshold (0: nothing survived)


def filter_curve(
    xyz: np.ndarray,
    scores: np.ndarray,
    is_pepper: np.ndarray,
    box: Box3D | None,
    labels: np.ndarray,
    thresholds: np.ndarray,
    cfg: FilterConfig = FilterConfig(),
    has_depth: np.ndarray | None = None,
) -> CurveResult:
    """Point counts before and after the filter at every threshold of a grid.

    Counts are against the 0/1/2 labels of all input points (unlabelled ignored): a positive
    point lost at any step is a false negative.
    """
    scores = np.asarray(scores, np.float64)
    labels = np.asarray(labels)
    pos, neg = labels == POSITIVE, labels == NEGATIVE
    n_pos = int(pos.sum())
    cand = np.flatnonzero(static_mask(len(scores), is_pepper, box, xyz, has_depth)["in_box"])
    s = scores[cand]
    # the 3 mm neighbour graph among the candidates, once; its maximum spanning forest by
    # edge weight min(score_u, score_v)
    forest = None
    if len(cand) > 1:
        pairs = cKDTree(xyz[cand]).query_pairs(cfg.cluster_tolerance_m, output_type="ndarray")
        if len(pairs):
            w = np.minimum(s[pairs[:, 0]], s[pairs[:, 1]])
            # minimum spanning tree of (top - w) > 0 is the maximum spanning forest of w
            top = float(w.max()) + 1.0
            g = coo_matrix((top - w, (pairs[:, 0], pairs[:, 1])), shape=(len(cand), len(cand)))
            f = minimum_spanning_tree(g).tocoo()
            # each edge's weight again from its points (top - (top - w) may round past w)
            forest = (f.row, f.col, np.minimum(s[f.row], s[f.col]))
    ts = np.asarray(thresholds, np.float64)
    # raw counts: points scoring >= t, by binary search in the sorted scores of each class
    pos_s, neg_s = np.sort(scores[pos]), np.sort(scores[neg])
    tp_raw = len(pos_s) - np.searchsorted(pos_s, ts, "left")
    fp_raw = len(neg_s) - np.searchsorted(neg_s, ts, "left")
    raw = [Counts(int(a), int(b), n_pos - int(a)) for a, b in zip(tp_raw, fp_raw, strict=True)]
    best = _largest_per_threshold(s, forest, ts, pos[cand], neg[cand], cfg)
    filtered = [Counts(tp, fp, n_pos - tp) for _, tp, fp in best]
    sizes = [n for n, _, _ in best]
    return CurveResult(np.asarray(thresholds, np.float64), raw, filtered, np.asarray(sizes))
