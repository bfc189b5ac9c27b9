"""Whether an ``--annotations`` folder is laid out as ingest reads it, said when it is not.

Ingest reads a recording's masks from ``<annotations>/<recording stem>/<stamp_ns>.png``. A folder
one level off (the trip folder instead of its ``annotations/``, or ``an/x/<recording>/...``) or
an empty one labels nothing: once "0 labelled", exit 0, without a word (sweep 11), because the
check for folders matching no recording (`recordings.stray_annotation_folders`) only looks at
folders that hold masks themselves.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from ..names import listed, shown_path
from .plan import annotation_folder

LAYOUT = "<recording stem>/<stamp_ns>.png"
_HINT_DEPTH = 3  # folder levels below --annotations looked through for one laid out right
_HINT_FOLDERS = 2_000  # folders looked at for the hint, at most (a huge tree is not walked)


def _has_masks(folder: Path | None) -> bool:
    if folder is None:
        return False
    try:
        return any(p.suffix.lower() == ".png" and p.is_file() for p in folder.iterdir())
    except OSError:
        return False


def _subfolders(folder: Path) -> list[Path]:
    try:
        return sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith("."))
    except OSError:
        return []


def _masks_of(root: Path, stems: list[str]) -> bool:
    """Whether `root` holds masks of one of `stems` where ingest reads them."""
    return any(_has_masks(annotation_folder(root, s)) for s in stems)


def _better_folder(root: Path, stems: list[str]) -> Path | None:
    """A folder below `root` laid out right: holding masks of one of `stems` (best), else
    holding folders of masks."""
    fallback = None
    level, seen = [root], 0
    for _ in range(_HINT_DEPTH):
        level = [sub for folder in level for sub in _subfolders(folder)]
        for folder in level:
            seen += 1
            if seen > _HINT_FOLDERS:
                return fallback
            if _masks_of(folder, stems):
                return folder
            if fallback is None and any(_has_masks(sub) for sub in _subfolders(folder)):
                fallback = folder
    return fallback


def unread_annotations(
    annotations: str | os.PathLike[str] | None, stems: Iterable[str]
) -> str | None:
    """A warning when `annotations` is given but holds masks of none of `stems` (the
    recordings of this ingest) where they are read: what it holds instead, the layout wanted,
    and a folder below it that looks right, when there is one. None when some recording has
    masks there (or there is no folder, or no recording)."""
    stems = list(stems)
    if annotations is None or not stems or not Path(annotations).is_dir():
        return None
    root = Path(annotations)
    if _masks_of(root, stems):
        return None
    folders = [sub for sub in _subfolders(root) if _has_masks(sub)]
    if folders:  # the masks are there, under other names (each also a stray folder)
        held = (
            f"its {len(folders)} folder(s) of masks ({listed([f.name for f in folders])}) are "
            f"named after none of this ingest's recordings ({listed(stems)})"
        )
    elif not _subfolders(root) and not any(root.iterdir()):
        held = "it is empty"
    else:
        held = "it holds no masks where they are read"
    better = _better_folder(root, stems)
    return (
        # "unlabelled" was wrong for frames whose stored labels are kept (sweep 15, W6)
        f"--annotations {shown_path(root)}: no masks for any recording of this ingest (their "
        f"frames keep the labels already stored, if any): {held} (masks are read from "
        f"{shown_path(root)}/{LAYOUT})"
        + (f"; {shown_path(better)} looks like the annotations folder" if better else "")
    )
