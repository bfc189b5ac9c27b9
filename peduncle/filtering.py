"""The study's post-filter, shared by both detectors (blueprint, steps 1-5).

1. threshold the scores; 2. keep what has depth (project to 3D); 3. delete pepper points (the HSV
detector's verdict); 4. delete points outside the 3D peduncle box; 5. Euclidean clustering
(tolerance 3 mm, clusters of 5..25,000 points) and keep the largest cluster.

`filter_peduncle` runs the filter at one threshold with Open3D's DBSCAN (`min_points=1` is
single-linkage Euclidean clustering). `filter_curve` gives the outcome at every threshold of a
grid without redoing what does not depend on the threshold: steps 2-4 are one mask, and the 3 mm
neighbour graph among the surviving points is built once. Its maximum spanning forest, with each
edge weighted by the lower score of its two points, has at every threshold t exactly the
clusters of the points scoring >= t (a property of maximum spanning forests), so each threshold
costs one connected-components pass over at most N - 1 edges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree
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
            forest = (f.row, f.col, top - f.data)
    raw, filtered, sizes = [], [], []
    for t in np.asarray(thresholds, np.float64):
        above = scores >= t
        raw.append(
            Counts(int((above & pos).sum()), int((above & neg).sum()), int((~above & pos).sum()))
        )
        active = s >= t
        members = np.zeros(0, np.int64)
        if active.any():
            if forest is not None:
                keep = forest[2] >= t
                g = coo_matrix(
                    (np.ones(int(keep.sum())), (forest[0][keep], forest[1][keep])),
                    shape=(len(cand),) * 2,
                )
                _, comp = connected_components(g, directed=False)
            else:
                comp = np.arange(len(cand))
            # relabel clusters by their first (lowest-index) point, the order DBSCAN numbers
            # them in, so that ties between equal-size clusters break the same way
            idx = np.flatnonzero(active)
            first = np.full(comp.max() + 1, len(comp))
            np.minimum.at(first, comp[idx], idx)
            rank = np.empty_like(first)
            rank[np.argsort(first, kind="stable")] = np.arange(len(first))
            relabelled = np.where(active, rank[comp], -1)
            best = largest_cluster(relabelled, cfg)
            if best is not None:
                members = cand[relabelled == best]
        tp = int(pos[members].sum())
        filtered.append(Counts(tp, int(neg[members].sum()), n_pos - tp))
        sizes.append(len(members))
    return CurveResult(np.asarray(thresholds, np.float64), raw, filtered, np.asarray(sizes))
