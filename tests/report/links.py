"""Reading a page's links (the tests of the index, the trends and the trip pages share it)."""

from __future__ import annotations

import re
from pathlib import Path

HREF = re.compile(r'href="([^"]*)"')


def hrefs(page: Path) -> list[str]:
    """Every link of a page but those to its own sections (``#...``)."""
    return [h for h in HREF.findall(page.read_text()) if not h.startswith("#")]


def broken_links(page: Path, root: Path) -> list[str]:
    """The page's links that are not relative, leave `root`, or name no file."""
    bad = []
    for h in hrefs(page):
        target = (page.parent / h).resolve()
        if h.startswith("/") or ":" in h or not target.is_relative_to(root.resolve()):
            bad.append(h)
        elif not target.is_file():
            bad.append(h)
    return bad
