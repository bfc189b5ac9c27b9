import pytest

from peduncle.config import SplitConfig
from peduncle.splits import SPLITS, TEST, TRAIN, VALIDATION, assign_splits


def test_small_sets_train_first():
    assert set(assign_splits(["a"], {}).values()) == {TRAIN}
    assert set(assign_splits(["a", "b"], {}).values()) == {TRAIN}
    s = assign_splits([f"r{i}" for i in range(10)], {})
    counts = {k: list(s.values()).count(k) for k in SPLITS}
    assert counts[VALIDATION] >= 1 and counts[TEST] >= 1 and counts[TRAIN] >= 6


def test_deterministic_and_independent_of_arrival_order():
    names = [f"rec{i}" for i in range(12)]
    assert assign_splits(names, {}) == assign_splits(list(reversed(names)), {})
    assert assign_splits(names, {}, SplitConfig(seed=1)) != assign_splits(
        names, {}, SplitConfig(seed=2)
    )


def test_existing_assignments_never_change():
    first = assign_splits([f"r{i}" for i in range(6)], {})
    more = assign_splits([f"r{i}" for i in range(12)], first)
    assert all(more[k] == v for k, v in first.items())


def test_forced_split_and_bad_values():
    assert set(assign_splits(["x", "y"], {}, forced=TEST).values()) == {TEST}
    with pytest.raises(ValueError, match="unknown split"):
        assign_splits(["x"], {}, forced="holdout")
    with pytest.raises(ValueError, match="unknown values"):
        assign_splits(["x"], {"y": "later"})
