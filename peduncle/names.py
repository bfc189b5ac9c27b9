"""Names that users choose and that become folder names: cultivars, sites, trips.

They come from a recording's metadata, a trip folder or the command line, so the vocabulary is
open (any cultivar a team grows), but each must be a *slug*: lowercase letters, digits, ``-``
and ``_``, starting with a letter or digit. One spelling per name means "California Wonder",
"california-wonder" and "California-Wonder" cannot become three cultivars (or collide on a
case-insensitive disk), and a name is always a safe path segment.
"""

from __future__ import annotations

import os
import re
import unicodedata
from collections.abc import Sequence
from pathlib import Path

_SLUG = re.compile(r"[a-z0-9][a-z0-9_-]*")
MAX_SLUG_CHARS = 64
# names that mean something already: "all" is every cultivar together (the all-cultivar models,
# the reports' aggregate page and metrics rows), so no cultivar may be called that; "study" is
# the study's reports folder (reports/study/), which a trip's reports would share
RESERVED = {
    "cultivar": {"all": "it means every cultivar together (models, reports)"},
    "trip": {"study": "reports/study/ holds the study's report"},
}
# a cultivar ending like a training-set size ("x-3f") would name the same model as cultivar x's
# 3-frame variant (`<kind>-<cultivar>[-<N>f]`)
_SIZE_SUFFIX = re.compile(r".*-[0-9]+f")
_DATE = re.compile(r"[0-9]{4}-[0-9]{2}-[0-9]{2}")


def slugify(value: str) -> str:
    """The slug a user most likely meant: lowercased, other characters runs -> '-'."""
    return re.sub(r"[^a-z0-9_]+", "-", str(value).strip().lower()).strip("-_")[:MAX_SLUG_CHARS]


def is_slug(value: object) -> bool:
    return isinstance(value, str) and len(value) <= MAX_SLUG_CHARS and bool(_SLUG.fullmatch(value))


def check_slug(what: str, value: object) -> str:
    """`value` if it is a slug (and not a name `RESERVED` for `what`), else ValueError naming
    `what` and a suggestion."""
    if isinstance(value, str) and value in RESERVED.get(what, {}):
        raise ValueError(f"{what} {value!r} is reserved: {RESERVED[what][value]}")
    if what == "cultivar" and isinstance(value, str) and _SIZE_SUFFIX.fullmatch(value):
        raise ValueError(
            f"cultivar {value!r} ends like a training-set size (-<N>f): its models would take the "
            "names of another cultivar's size variants; rename it (e.g. without the 'f')"
        )
    if is_slug(value):
        return value
    hint = slugify(value) if value is not None else ""
    raise ValueError(
        f"{what} {value!r} is not a valid name: use lowercase letters, digits, '-' and '_' "
        f"(starting with a letter or digit, at most {MAX_SLUG_CHARS} characters)"
        + (f", e.g. {hint!r}" if hint and hint != value else "")
    )


def check_date(what: str, value: object) -> str:
    """`value` if it is a calendar date written YYYY-MM-DD (``2026-03-02``), else ValueError
    naming `what` (the option or field it came from). The frames' ``date`` column holds it."""
    from datetime import datetime

    try:
        if not (isinstance(value, str) and _DATE.fullmatch(value)):
            raise ValueError
        datetime.strptime(value, "%Y-%m-%d")
    except ValueError:
        raise ValueError(f"{what} {value!r} is not a date written YYYY-MM-DD") from None
    return value


def shown_path(path: str | Path) -> str:
    """A path as text any encoder takes (Parquet, JSON, Prefect's API): bytes of the file name
    that are not UTF-8, which Python keeps as surrogates, as ``\\xNN`` escapes."""
    return os.fsencode(path).decode("utf-8", "backslashreplace")


def listed(items: Sequence[str], shown: int = 3, sep: str = ", ") -> str:
    """The first `shown` of `items` and how many more there are ("a, b, c and 2 more"): the
    shape every message naming a few of many recordings, frames or files takes."""
    more = len(items) - shown
    return sep.join(items[:shown]) + (f" and {more} more" if more > 0 else "")


def check_directory(path: str | os.PathLike[str], what: str) -> Path:
    """`path` if it is a directory, else FileNotFoundError / NotADirectoryError naming `what`
    (how the caller calls it: ``--annotations``, ``--fruit-labels``) and the path: a folder
    given by mistake must be said, not read as one holding nothing."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{what} {shown_path(str(p))}: no such directory")
    if not p.is_dir():
        raise NotADirectoryError(f"{what} {shown_path(str(p))}: not a directory")
    return p


def utf8_path(path: str | Path) -> bool:
    return shown_path(path) == str(path)


def unicode_form(name: str) -> str:
    """ "NFC" or "NFD" (or "mixed"): how `name` spells its accented letters."""
    if unicodedata.is_normalized("NFC", name):
        return "NFC"
    return "NFD" if unicodedata.is_normalized("NFD", name) else "mixed"


def nfc(name: str) -> str:
    """`name` in Unicode NFC: how recording names and annotation folders are compared (a folder
    copied from macOS spells "é" as "e" and a combining accent, NFD)."""
    return unicodedata.normalize("NFC", name)
