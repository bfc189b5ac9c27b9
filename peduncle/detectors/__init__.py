"""Peduncle detectors behind one interface, found by kind.

A detector is one module of this package: it trains from the datasets (``fit``), loads from its
stored artefact (``load``) and, loaded, fills the `Detector` protocol (scores for a recording's
RoIs, the operating threshold chosen on validation). The registry below names each one; the rest
of the pipeline asks the registry and never tests a kind's name. This module stays light (no
torch, no Open3D): reports and the command line read names and display names from it, and a
detector's module is imported only when it is trained or loaded.

Artefact names say what a model is: ``<kind>-<cultivar>`` (every training frame) or
``<kind>-<cultivar>-<N>f`` (``--train-frames N``), e.g. ``miniinception-all-41f``; a reference is
``name`` (its latest version) or ``name@version``.
"""

from __future__ import annotations

import importlib
import re
from dataclasses import dataclass
from types import ModuleType
from typing import Any, ClassVar, Protocol

import numpy as np

from .. import artefacts
from ..storage import Storage

ALL_CULTIVARS = "all"
_FRAMES_SUFFIX = re.compile(r"^(?P<cultivar>.+)-(?P<frames>[1-9][0-9]*)f$")


@dataclass(frozen=True)
class DetectorSpec:
    """What the pipeline knows of a detector without importing it."""

    kind: str  # the artefact names' prefix, e.g. "pfh-svm"
    display_name: str  # for people: reports, tables
    module: str  # the module that implements fit / load
    needs_depth: bool  # scores 3D points only (no score for a RoI without depth)
    scores: str  # "pixels" or "points": what its validation figures count
    default: bool = True  # trained and run by the field trip unless models are named
    # `points` columns its scoring reads beyond those every detection reads (`detect.POINT_BASE`)
    point_columns: tuple[str, ...] = ()

    def implementation(self) -> ModuleType:
        return importlib.import_module(self.module)


REGISTRY: dict[str, DetectorSpec] = {}


def register(spec: DetectorSpec) -> DetectorSpec:
    if spec.kind in REGISTRY:
        raise ValueError(f"detector kind {spec.kind!r} is registered twice")
    REGISTRY[spec.kind] = spec
    return spec


register(
    DetectorSpec("miniinception", "MiniInception", f"{__name__}.miniinception", False, "pixels")
)
register(
    DetectorSpec(
        "pfh-svm", "PFH-SVM", f"{__name__}.pfh_svm", True, "points", point_columns=("hsv", "fpfh")
    )
)
register(
    DetectorSpec(
        "colour-only", "Colour only (HSV naive Bayes)", f"{__name__}.colour", False, "pixels", False
    )
)


def get(kind: str) -> DetectorSpec:
    try:
        return REGISTRY[kind]
    except KeyError:
        raise ValueError(f"unknown detector {kind!r} (known: {', '.join(REGISTRY)})") from None


def kinds() -> tuple[str, ...]:
    return tuple(REGISTRY)


def default_kinds() -> tuple[str, ...]:
    """The detectors a field trip trains and runs when none are named (the study's two)."""
    return tuple(k for k, s in REGISTRY.items() if s.default)


def display_name(kind: str) -> str:
    """A kind as people read it (an unknown kind, from an old artefact, as itself)."""
    spec = REGISTRY.get(kind)
    return spec.display_name if spec else kind


# ------------------------------------------------------------------------------ artefact names


@dataclass(frozen=True)
class ModelName:
    kind: str
    cultivar: str = ALL_CULTIVARS
    train_frames: int | None = None

    def __post_init__(self) -> None:
        get(self.kind)
        if not self.cultivar:
            raise ValueError("a model name needs a cultivar (or 'all')")
        if self.train_frames is not None and self.train_frames < 1:
            raise ValueError(f"train_frames must be >= 1, got {self.train_frames}")

    def __str__(self) -> str:
        return f"{self.kind}-{self.cultivar}" + (
            f"-{self.train_frames}f" if self.train_frames else ""
        )

    @classmethod
    def parse(cls, name: str) -> ModelName:
        """``<kind>-<cultivar>[-<N>f]``; ValueError when no registered kind starts it."""
        for kind in sorted(REGISTRY, key=len, reverse=True):  # "a-b" before "a"
            rest = name.removeprefix(kind + "-")
            if rest == name or not rest:
                continue
            match = _FRAMES_SUFFIX.match(rest)
            if match:
                return cls(kind, match["cultivar"], int(match["frames"]))
            return cls(kind, rest)
        raise ValueError(f"model {name!r} is none of {', '.join(REGISTRY)} (<kind>-<cultivar>)")


def model_name(kind: str, cultivar: str = ALL_CULTIVARS, train_frames: int | None = None) -> str:
    return str(ModelName(kind, cultivar, train_frames))


class ModelRefError(ValueError):
    """A model reference that is not `name` or `name@version` (the caller's input is at fault)."""


def model_cultivar(name: str) -> str | None:
    """The cultivar a model detects: its name's (``<kind>-<cultivar>``), None for a model of
    every cultivar ("all") or a name that is no detector's. A cultivar model is judged on its
    cultivar's recordings only (detect runs it on those, the catalog plans it so)."""
    try:
        cultivar = ModelName.parse(name).cultivar
    except ValueError:
        return None
    return None if cultivar == ALL_CULTIVARS else cultivar


def parse_ref(ref: str) -> tuple[str, str | None]:
    """'name' -> (name, None); 'name@version' -> (name, version). ModelRefError otherwise."""
    name, sep, version = ref.partition("@")
    if not name:
        why = "the model name before '@' is empty" if sep else "it is empty"
    elif sep and not version:
        why = "the version after '@' is empty"
    else:
        return name, version or None
    raise ModelRefError(
        f"bad model reference {ref!r}: {why} (give name or name@version; `peduncle models` "
        "lists them)"
    )


# ------------------------------------------------------------------------------ the interface


class ScoringError(ValueError):
    """A detector cannot score a recording's RoIs (an input it needs is missing); the message
    names the recording and says what to do."""


@dataclass
class Scores:
    """A recording's RoIs scored, by RoI key (stamp_ns, pepper_index), on a 0..1 scale."""

    points: dict[tuple[int, int], np.ndarray]  # per 3D point of the RoI (RoIs with points)
    pixels: dict[tuple[int, int], np.ndarray]  # per pixel of the crop, for RoIs without points
    seconds: dict[tuple[int, int], float]  # scoring time spent on each RoI


class Detector(Protocol):
    """A loaded detector. Scores are on a 0..1 scale (a monotone map of the model's own score,
    so PR curves and rankings are unchanged), so one threshold grid serves every detector."""

    kind: ClassVar[str]
    manifest: dict[str, Any]  # what it was trained on and how well it did on validation
    path: str  # its artefact's folder in the storage root

    @property
    def threshold(self) -> float | None:
        """The raw operating threshold chosen on validation (0..1 scale), if any."""
        ...

    @property
    def filtered_threshold(self) -> float | None:
        """The operating threshold after the filter, chosen on validation (0..1), if any."""
        ...

    def score(self, rois: list[dict], points: dict[tuple[int, int], dict]) -> Scores:
        """Score one recording's RoIs (rows of ``rois``; ``points`` rows by RoI key)."""
        ...


# ------------------------------------------------------------------------------ stored detectors


def resolve_ref(storage: Storage, ref: str) -> str:
    """The artefact folder of 'name' (its latest version) or 'name@version'; LookupError when
    there is none."""
    name, version = parse_ref(ref)
    path = artefacts.resolve(storage, name, version)
    if path is None:
        stored = sorted(
            i.base_name
            for i in storage.list_dir(storage.models_path(name))
            if storage.is_file(f"{i.path}/{artefacts.MANIFEST}")
        )
        where = storage.location(storage.models_path())
        if not stored:
            raise LookupError(f"no model {ref} in {where}")
        latest = storage.models_path(name, artefacts.LATEST)
        why = (
            f"version {version} is not stored"
            if version
            else f"its LATEST names {storage.read_bytes(latest).decode().strip()!r}, which is not stored"
            if storage.is_file(latest)
            else "it has no LATEST"
        )
        raise LookupError(
            f"model {name} in {where}: {why} (stored versions: {', '.join(stored)}; "
            f"give {name}@VERSION)"
        )
    return path


def latest_for_cultivar(
    storage: Storage, kind: str, cultivar: str, train_frames: int | None = None
) -> str | None:
    """'name@version' of the latest `kind` model for `cultivar` (its own, else 'all')."""
    for c in dict.fromkeys([cultivar, ALL_CULTIVARS]):
        name = model_name(kind, c, train_frames)
        path = artefacts.resolve(storage, name)
        if path is not None:
            return f"{name}@{path.rsplit('/', 1)[-1]}"
    return None


def load(storage: Storage, ref: str) -> Detector:
    """Load a stored detector by 'name' or 'name@version'.

    LookupError when there is no such model; `ModelLoadError` (a ValueError) when its files are
    missing, damaged or from an incompatible version. Nothing is unpickled: torch weights load
    with ``weights_only=True`` and arrays with ``allow_pickle=False``.
    """
    from .common import ModelLoadError

    path = resolve_ref(storage, ref)
    manifest = artefacts.read_manifest(storage, path)
    damaged = artefacts.damaged_files(storage, path, manifest)
    if damaged:  # a truncated file once loaded as far as it went, or failed in numpy's words
        raise ModelLoadError(f"model artefact {path}: {'; '.join(damaged)}: train it again")
    try:
        spec = get(ModelName.parse(manifest["name"]).kind)
        with storage.local_folder(path) as folder:
            return spec.implementation().load(folder, manifest, path)
    except ModelLoadError:
        raise
    except (KeyError, TypeError, ValueError, OSError) as exc:
        raise ModelLoadError(
            f"model artefact {path}: unusable manifest or config ({type(exc).__name__}: {exc})"
        ) from exc
