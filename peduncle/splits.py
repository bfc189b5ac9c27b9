"""Train / validation / test splits by recording.

Frames of one recording are correlated (same row, same light), so whole recordings go to one
split. A recording's split, once assigned and stored, never changes; new recordings are taken in
a seeded order (sha256 of seed and name, not the order they arrive in) and each goes to the split
furthest below its share.
"""

from __future__ import annotations

from collections import Counter

from .config import SplitConfig
from .hashing import sha256_text

TRAIN, VALIDATION, TEST = "train", "validation", "test"
SPLITS = (TRAIN, VALIDATION, TEST)


def split_key(cultivar: str, trip: str, recording: str) -> str:
    """A recording's identity in a split assignment: a name is unique only within its cultivar
    and trip (two trips may both hold a run_000, one of them held out for testing)."""
    return f"{cultivar}/{trip}/{recording}"


def _order(seed: int, name: str) -> str:
    return sha256_text(f"{seed}:{name}")


def assign_splits(
    recordings: list[str],
    existing: dict[str, str],
    cfg: SplitConfig = SplitConfig(),
    forced: str | None = None,
) -> dict[str, str]:
    """Splits of `recordings` (plus the `existing` ones, unchanged).

    With few recordings, training comes first: a validation recording from 3 on, a test
    recording from 4 on. `forced` puts every new recording in that split (a held-out trip).
    """
    if forced is not None and forced not in SPLITS:
        raise ValueError(f"unknown split {forced!r} (known: {', '.join(SPLITS)})")
    bad = {r: s for r, s in existing.items() if s not in SPLITS}
    if bad:
        raise ValueError(f"stored splits hold unknown values: {bad}")
    result = dict(existing)
    for name in sorted(set(recordings) - set(existing), key=lambda r: _order(cfg.seed, r)):
        if forced is not None:
            result[name] = forced
            continue
        n = len(result) + 1
        have = Counter(result.values())
        want = {
            VALIDATION: max(1 if n >= 3 else 0, round(cfg.validation_fraction * n)),
            TEST: max(1 if n >= 4 else 0, round(cfg.test_fraction * n)),
        }
        deficits = {s: want[s] - have[s] for s in (VALIDATION, TEST)}
        best = max(deficits, key=lambda s: (deficits[s], s == VALIDATION))
        result[name] = best if deficits[best] > 0 else TRAIN
    return result
