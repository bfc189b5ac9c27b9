import numpy as np

from peduncle.metrics import Counts, counts


def test_counts_ignore_unlabelled():
    labels = np.array([1, 1, 2, 2, 0, 0])
    pred = np.array([1, 0, 1, 0, 1, 0], bool)
    c = counts(pred, labels)
    assert c == Counts(tp=1, fp=1, fn=1)
    assert c.precision == 0.5 and c.recall == 0.5 and c.f1 == 0.5


def test_degenerate_cases():
    assert Counts(0, 0, 0).f1 == 0.0
    all_unlabelled = counts(np.ones(4, bool), np.zeros(4))
    assert all_unlabelled == Counts(0, 0, 0)
    all_negative = counts(np.ones(3, bool), np.full(3, 2))
    assert all_negative.precision == 0.0 and all_negative.fp == 3
    assert Counts(1, 2, 3) + Counts(1, 1, 1) == Counts(2, 3, 4)
