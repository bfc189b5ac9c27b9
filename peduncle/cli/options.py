"""From parsed arguments to the values the pipeline takes: the config, the storage, lists."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from ..config import PipelineConfig

if TYPE_CHECKING:
    from ..storage import Storage


def config(args: argparse.Namespace) -> PipelineConfig:
    """The pipeline config: the defaults, `--config`'s TOML, then every `--set`."""
    return PipelineConfig.load(args.config, args.set)


def storage(args: argparse.Namespace) -> Storage:
    """The storage at `--storage` (default $PEDUNCLE_STORAGE, else storage/)."""
    from ..storage import Storage

    return Storage(args.storage)


def comma_list(value: str) -> tuple[str, ...]:
    """``"a, b,,c"`` -> ``("a", "b", "c")``."""
    return tuple(v.strip() for v in value.split(",") if v.strip())


def choices(value: str, known: tuple[str, ...], what: str) -> tuple[str, ...]:
    """A comma list of `known` names, or ``all`` for every one; SystemExit naming the unknown."""
    if value == "all":
        return known
    items = comma_list(value)
    bad = [v for v in items if v not in known]
    if bad:
        raise SystemExit(f"unknown {what} {', '.join(bad)} (known: {', '.join(known)}, or all)")
    return items
