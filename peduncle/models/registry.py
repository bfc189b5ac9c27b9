"""Naming and loading the trained detectors.

An artefact's *name* says what it is: ``<kind>-<cultivar>`` (every training frame) or
``<kind>-<cultivar>-<N>f`` (``--train-frames N``), with kind ``miniinception`` or ``pfh-svm`` and
cultivar ``ducati``, ``mercuno`` or ``all``; e.g. ``miniinception-all-41f``. Its *version* is a
content hash of what it was trained on and with. A reference is ``name`` (the latest version,
by the name's LATEST pointer) or ``name@version``.

``latest_for_cultivar(base, kind, "ducati")`` is "the latest model for cultivar C": the
cultivar's own model when there is one, else the model trained on all cultivars.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .. import artefacts
from ..config import FeatureConfig, MiniInceptionConfig, PipelineConfig
from . import engine
from .miniinception import MiniInception, fold_batchnorm
from .svm import SvmModel

MINIINCEPTION, PFH_SVM = "miniinception", "pfh-svm"
KINDS = (MINIINCEPTION, PFH_SVM)
WEIGHTS_FILE = "weights.pt"
CONFIG_FILE = "config.json"


def model_name(kind: str, cultivar: str = "all", train_frames: int | None = None) -> str:
    if kind not in KINDS:
        raise ValueError(f"unknown model kind {kind!r} (known: {', '.join(KINDS)})")
    return f"{kind}-{cultivar}" + (f"-{train_frames}f" if train_frames else "")


def parse_ref(ref: str) -> tuple[str, str | None]:
    """'name' -> (name, None); 'name@version' -> (name, version)."""
    name, sep, version = ref.partition("@")
    if not name or (sep and not version):
        raise ValueError(f"bad model reference {ref!r} (name or name@version)")
    return name, version or None


def kind_of(name: str) -> str:
    for kind in KINDS:
        if name == kind or name.startswith(kind + "-"):
            return kind
    raise ValueError(f"model {name!r} is none of {', '.join(KINDS)}")


def resolve_ref(storage_base: str, ref: str) -> Path:
    name, version = parse_ref(ref)
    path = artefacts.resolve(storage_base, name, version)
    if path is None:
        raise LookupError(f"no model {ref} in {artefacts.models_root(storage_base)}")
    return path


def latest_for_cultivar(
    storage_base: str, kind: str, cultivar: str, train_frames: int | None = None
) -> str | None:
    """'name@version' of the latest `kind` model for `cultivar` (its own, else 'all')."""
    for c in dict.fromkeys([cultivar, "all"]):
        name = model_name(kind, c, train_frames)
        path = artefacts.resolve(storage_base, name)
        if path is not None:
            return f"{name}@{path.name}"
    return None


def list_models(storage_base: str) -> list[dict[str, Any]]:
    """Every stored detector version: name, version, latest, and its manifest's headline."""
    root = artefacts.models_root(storage_base)
    out = []
    for d in sorted(root.glob("*/")) if root.is_dir() else []:
        try:
            kind_of(d.name)
        except ValueError:
            continue
        latest = artefacts.resolve(storage_base, d.name)
        for v in sorted(p for p in d.iterdir() if p.is_dir() and not p.name.startswith(".")):
            if not (v / "manifest.json").is_file():
                continue
            m = artefacts.read_manifest(v)
            out.append(
                {
                    "name": d.name,
                    "version": v.name,
                    "latest": latest is not None and latest.name == v.name,
                    "validation_f1": m.get("validation", {}).get("f1"),
                    "trained_at": m.get("trained_at"),
                }
            )
    return out


# ------------------------------------------------------------------------------------ loading


@dataclass
class LoadedMiniInception:
    model: MiniInception
    cfg: MiniInceptionConfig
    manifest: dict[str, Any]
    path: Path

    def score_crops(self, crops: list[np.ndarray]) -> list[np.ndarray]:
        """P(peduncle) per pixel of RGB crops (dense mode)."""
        with engine.torch_threads(self.cfg.threads, deterministic=False):
            return engine.score_crops(self.model, crops, self.cfg)

    @property
    def threshold(self) -> float | None:
        return self.manifest.get("validation", {}).get("threshold")


@dataclass
class LoadedSvm:
    model: SvmModel
    features: FeatureConfig
    manifest: dict[str, Any]
    path: Path
    score_batch: int = 8192
    threads: int = 2

    def score(self, features: np.ndarray) -> np.ndarray:
        """Decision values of raw 36-dim features (HSV 0..1 + FPFH)."""
        return self.model.decision_function(features, self.score_batch, self.threads)

    @property
    def threshold(self) -> float | None:
        return self.manifest.get("validation", {}).get("threshold")


def save_miniinception(directory: Path, model: MiniInception, cfg: PipelineConfig) -> None:
    torch.save(model.state_dict(), directory / WEIGHTS_FILE)
    (directory / CONFIG_FILE).write_text(json.dumps(cfg.to_dict(), indent=2))


def save_svm(directory: Path, model: SvmModel, cfg: PipelineConfig) -> None:
    model.save(directory)
    (directory / CONFIG_FILE).write_text(json.dumps(cfg.to_dict(), indent=2))


def load_config(path: Path) -> PipelineConfig:
    data = json.loads((path / CONFIG_FILE).read_text())
    if isinstance(data.get("miniinception"), dict):
        # saved before `resize` existed: those models were trained on stretched crops
        data["miniinception"].setdefault("resize", "stretch")
    return PipelineConfig.from_dict(data)


class ModelLoadError(ValueError):
    """A stored artefact cannot be loaded (missing files, another format, damaged); the
    message names the artefact's directory."""


def load(storage_base: str, ref: str) -> LoadedMiniInception | LoadedSvm:
    """Load a stored detector by 'name' or 'name@version'.

    LookupError when there is no such model; ModelLoadError (a ValueError) when its files are
    missing, damaged or from an incompatible version. Nothing is unpickled: torch weights load
    with ``weights_only=True`` and SVM arrays with ``allow_pickle=False``.
    """
    path = resolve_ref(storage_base, ref)
    manifest = artefacts.read_manifest(path)
    try:
        name = manifest["name"]
        kind = kind_of(name)
        cfg = load_config(path)
    except (KeyError, TypeError, ValueError, OSError) as exc:
        raise ModelLoadError(
            f"model artefact {path}: unusable manifest or config ({type(exc).__name__}: {exc})"
        ) from exc
    if kind == MINIINCEPTION:
        model = MiniInception()
        try:
            state = torch.load(path / WEIGHTS_FILE, map_location="cpu", weights_only=True)
            model.load_state_dict(state)
        except Exception as exc:  # noqa: BLE001 - torch raises many types for a bad file
            raise ModelLoadError(
                f"model artefact {path}: {WEIGHTS_FILE} does not load as MiniInception "
                f"weights (missing, damaged, or from an incompatible version): "
                f"{type(exc).__name__}: {str(exc)[:300]}"
            ) from exc
        # folded once here, not per scoring call (a copy of the weights each time)
        model = fold_batchnorm(model.to(memory_format=torch.channels_last).eval())
        return LoadedMiniInception(model, cfg.miniinception, manifest, path)
    try:
        svm = SvmModel.load(path)
        n = len(svm.support_vectors)
        ok = (
            svm.support_vectors.ndim == 2
            and svm.dual_coef.reshape(-1).shape == (n,)
            and svm.mean.shape == svm.scale.shape == (svm.support_vectors.shape[1],)
            and np.isfinite(svm.gamma)
        )
        if not ok:
            raise ValueError(
                f"array shapes do not fit together: support_vectors "
                f"{svm.support_vectors.shape}, dual_coef {svm.dual_coef.shape}, mean "
                f"{svm.mean.shape}, scale {svm.scale.shape}"
            )
    except Exception as exc:  # noqa: BLE001 - numpy/zipfile raise many types for a bad file
        raise ModelLoadError(
            f"model artefact {path}: the SVM arrays do not load (missing, damaged, or from an "
            f"incompatible version): {type(exc).__name__}: {str(exc)[:300]}"
        ) from exc
    return LoadedSvm(svm, cfg.features, manifest, path, cfg.svm.score_batch, cfg.svm.threads)
