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
    from ..storage import Storage, check_persistent

    # a command's output on an in-memory root would vanish when it exits: refused (exit 2)
    return check_persistent(Storage(args.storage))


def check_known(storage: Storage, args: argparse.Namespace) -> None:
    """ValueError (exit 2) when `--trip` or `--cultivar` names nothing in the frames dataset,
    naming the known ones (a typo would otherwise read as "run build first" or "no data")."""
    from ..datasets import FRAMES

    asked = {
        what: getattr(args, what, None)
        for what in ("trip", "cultivar")
        if getattr(args, what, None) not in (None, "all")
    }
    if not asked:
        return
    rows = storage.read(FRAMES, columns=["trip", "cultivar"]).to_pylist()
    for what, value in asked.items():
        known = sorted({r[what] for r in rows})
        if value not in known:
            raise ValueError(
                f"no {what} {value!r} in {storage.root} ({what}s: {', '.join(known) or 'none'})"
            )


def slug(what: str, also: tuple[str, ...] = ()):  # noqa: ANN201 - an argparse type
    """An argparse type: a name that must be a slug (`peduncle.names`), or one of `also`
    (``all`` where every cultivar is meant), checked before any work starts."""
    from ..names import check_slug

    def parse(value: str) -> str:
        if value in also:
            return value
        try:
            return check_slug(what, value)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from exc

    parse.__name__ = what  # argparse names the type in its errors
    return parse


def date(value: str) -> str:
    """An argparse type: a calendar date written YYYY-MM-DD (`peduncle.names.check_date`, which
    also checks the dates of recordings' metadata)."""
    from ..names import check_date

    try:
        return check_date("date", value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a date written YYYY-MM-DD") from None


def count(minimum: int, meaning: str = ""):  # noqa: ANN201 - an argparse type
    """An argparse type: a whole number >= `minimum` (`meaning`: what a special value means,
    e.g. ``0: one per core``, said in the error); a negative thread count would otherwise reach
    the thread pool ("max_workers must be greater than 0", or a traceback)."""

    def parse(value: str) -> int:
        try:
            n = int(value)
        except ValueError:
            n = None
        if n is None or n < minimum:
            raise argparse.ArgumentTypeError(
                f"{value!r} is not a whole number >= {minimum}"
                + (f" ({meaning})" if meaning else "")
            )
        return n

    parse.__name__ = "count"
    return parse


def seed(value: str) -> int:
    """An argparse type: a random seed numpy takes (0 .. 2**32 - 1); -1 once failed after the
    data had loaded, with numpy's message and no option named."""
    try:
        n = int(value)
    except ValueError:
        n = -1
    if not 0 <= n < 2**32:
        raise argparse.ArgumentTypeError(f"{value!r} is not a seed (a whole number 0 .. 2**32 - 1)")
    return n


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
