"""The field-trip run's decisions, as plain functions the flows call: what a trip's inputs are,
which recordings are new, which trips a run touched, which models to train and use.

A field trip on disk (what `peduncle simulate` writes, and what the robot's upload leaves in the
inbox): ``recordings/*.mcap``, optionally ``annotations/`` (label PNGs) and, for a simulated
trip, ``ground_truth/*.parquet``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from . import artefacts, detectors
from .datasets import FRAMES
from .hashing import file_sha256
from .ingest.recordings import expand_paths
from .storage import Storage


@dataclass(frozen=True)
class TripInputs:
    recordings: tuple[str, ...]
    annotations: str | None
    ground_truth: str | None


def find_inputs(
    inbox: str | None = None,
    paths: list[str] | None = None,
    annotations: str | None = None,
    ground_truth: str | None = None,
) -> TripInputs:
    """Recordings under `inbox` (its recordings/ folder, or itself) and any `paths`; the
    annotations and ground truth beside them unless given."""
    if not inbox and not paths:
        raise ValueError("give an inbox directory or recording paths")
    roots = []
    if inbox:
        root = Path(inbox)
        if not root.is_dir():
            raise FileNotFoundError(f"inbox {root}: no such directory")
        roots.append(root / "recordings" if (root / "recordings").is_dir() else root)
        if annotations is None and (root / "annotations").is_dir():
            annotations = str(root / "annotations")
        if ground_truth is None and (root / "ground_truth").is_dir():
            ground_truth = str(root / "ground_truth")
    files = expand_paths([*roots, *(paths or [])])
    return TripInputs(tuple(str(f) for f in files), annotations, ground_truth)


def _ingested(storage: Storage) -> dict[str, str]:
    """recording_sha256 -> trip of every ingested recording."""
    if not storage.keys(FRAMES):
        return {}
    t = storage.read(FRAMES, columns=["recording_sha256", "trip"])
    return dict(zip(t.column(0).to_pylist(), t.column(1).to_pylist(), strict=True))


def content_hashes(files: tuple[str, ...]) -> dict[str, str]:
    """file -> sha256 of its bytes (what the frames dataset keys recordings by)."""
    return {f: file_sha256(f) for f in files}


def pending_recordings(storage: Storage, hashes: dict[str, str]) -> tuple[list[str], list[str]]:
    """(new, already ingested) of {file: sha256}: a recording whose bytes are in the frames
    dataset is done, so a rerun after a crash goes on with the rest."""
    done = _ingested(storage)
    new = [f for f, sha in hashes.items() if sha not in done]
    return new, [f for f in hashes if f not in new]


def trips_of(storage: Storage, hashes: dict[str, str]) -> list[str]:
    """The trips the given recordings ({file: sha256}) were ingested into."""
    done = _ingested(storage)
    return sorted({done[s] for s in hashes.values() if s in done})


def cultivar_trips(storage: Storage, cultivar: str) -> list[str]:
    if not storage.keys(FRAMES):
        return []
    t = storage.read(FRAMES, columns=["cultivar", "trip"]).to_pylist()
    return sorted({r["trip"] for r in t if r["cultivar"] == cultivar})


@dataclass(frozen=True)
class ModelSpec:
    kind: str
    cultivar: str = "all"
    train_frames: int | None = None

    @property
    def name(self) -> str:
        return detectors.model_name(self.kind, self.cultivar, self.train_frames)


def model_specs(
    kinds: list[str] | None,
    cultivar: str = "all",
    train_frames: list[int] | None = None,
    size_kinds: list[str] | None = None,
) -> list[ModelSpec]:
    """Each kind (default: the registry's default detectors) on every training frame, plus each
    of `size_kinds` (default: the same kinds) at each of `train_frames` (the training-set-size
    comparison, e.g. MiniInception at 41 and 74 frames)."""
    kinds = [detectors.get(k).kind for k in kinds or detectors.default_kinds()]
    sized = [detectors.get(k).kind for k in size_kinds] if size_kinds else kinds
    specs = [ModelSpec(k, cultivar) for k in kinds]
    specs += [ModelSpec(k, cultivar, n) for n in train_frames or [] for k in sized]
    return specs


def to_train(storage: Storage, specs: list[ModelSpec], retrain: bool) -> list[ModelSpec]:
    """The models to train now: all of them when asked, else those with no version yet."""
    return [s for s in specs if retrain or artefacts.resolve(storage, s.name) is None]


def latest_model(storage: Storage, kind: str, cultivar: str) -> str | None:
    """The name of the model to use for `cultivar`: its own if trained, else the all-cultivar
    one; None if neither exists."""
    ref = detectors.latest_for_cultivar(storage, kind, cultivar)
    return ref.split("@")[0] if ref else None
