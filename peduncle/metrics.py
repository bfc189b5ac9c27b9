"""Evaluation metrics: point-wise (pixel-wise) detection counts, precision, recall, F1."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

POSITIVE, NEGATIVE, UNLABELLED = 1, 2, 0  # annotation mask values


class Counts(NamedTuple):
    tp: int
    fp: int
    fn: int

    def __add__(self, other: Counts) -> Counts:  # type: ignore[override]
        return Counts(self.tp + other.tp, self.fp + other.fp, self.fn + other.fn)

    @property
    def precision(self) -> float:
        d = self.tp + self.fp
        return self.tp / d if d else 0.0

    @property
    def recall(self) -> float:
        d = self.tp + self.fn
        return self.tp / d if d else 0.0

    @property
    def f1(self) -> float:
        d = 2 * self.tp + self.fp + self.fn
        return 2 * self.tp / d if d else 0.0


def counts(predicted: np.ndarray, labels: np.ndarray) -> Counts:
    """Counts of a boolean prediction against 0/1/2 labels; unlabelled (0) is ignored."""
    predicted = np.asarray(predicted, dtype=bool)
    labels = np.asarray(labels)
    pos, neg = labels == POSITIVE, labels == NEGATIVE
    return Counts(
        int(np.sum(predicted & pos)), int(np.sum(predicted & neg)), int(np.sum(~predicted & pos))
    )
