"""The study's vocabulary that every part of the pipeline shares: the filter's steps in order and
the published figures (real greenhouse data, the yardstick our own figures are compared with).

Plain constants, importable without Open3D or torch (the reports need them, not the filter).
"""

from __future__ import annotations

# the post-filter's steps, in order (blueprint: threshold, depth, not pepper, 3D box, cluster)
STEPS = ("threshold", "depth", "not_pepper", "in_box", "cluster")

PUBLISHED = [
    {
        "system": "PFH-SVM",
        "kind": "pfh-svm",
        "train_frames": None,
        "raw_f1": 0.132,
        "filtered_f1": 0.302,
        "points_per_s": 1248.0,
    },
    {
        "system": "MiniInception (41 training images)",
        "kind": "miniinception",
        "train_frames": 41,
        "raw_f1": 0.313,
        "filtered_f1": 0.564,
        "points_per_s": 1704.0,
    },
    {
        "system": "MiniInception-Extended (74 training images)",
        "kind": "miniinception",
        "train_frames": 74,
        "raw_f1": 0.452,
        "filtered_f1": 0.631,
        "points_per_s": None,
    },
]
