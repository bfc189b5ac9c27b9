"""Write a trip's reports and screenshot each HTML page in headless Chromium (a rendering check).

    .venv/bin/python scripts/check_report.py --storage /tmp/reportstore --trip 2026-03-02 \
        [--out /tmp/report-shots] [--height 6000]

Prints each page's screenshot path, size and pixel spread; exits 1 when a screenshot is missing
or blank, 2 when Chromium is not installed.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2

from peduncle.config import PipelineConfig
from peduncle.report import ReportError, write_reports
from peduncle.storage import Storage


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--storage", default=None)
    ap.add_argument("--trip", required=True)
    ap.add_argument("--config", default=None)
    ap.add_argument("--out", default=None, help="screenshot folder (default: a temporary one)")
    ap.add_argument("--height", type=int, default=6000, help="window height in pixels")
    args = ap.parse_args()
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        print("chromium is not installed: cannot check the rendering", file=sys.stderr)
        return 2
    try:
        paths = write_reports(Storage(args.storage), PipelineConfig.load(args.config), args.trip)
    except ReportError as exc:
        print(exc, file=sys.stderr)
        return 1
    out = Path(args.out or tempfile.mkdtemp(prefix="report-shots-"))
    out.mkdir(parents=True, exist_ok=True)
    bad = 0
    with tempfile.TemporaryDirectory() as profile:
        # the trip's pages, the storage's index and one trend page
        for html in [*paths.html, paths.index, *paths.trends[:1]]:
            shot = out / f"{Path(html).parent.name}-{Path(html).stem}.png"
            subprocess.run(
                [browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                 f"--user-data-dir={profile}", f"--screenshot={shot}",
                 f"--window-size=1280,{args.height}", Path(html).as_uri()],
                check=False, capture_output=True, timeout=120,
            )  # fmt: skip
            img = cv2.imread(str(shot)) if shot.exists() else None
            spread = 0.0 if img is None else float(img.std())
            ok = img is not None and spread > 10.0
            bad += not ok
            size = shot.stat().st_size if shot.exists() else 0
            print(f"{'ok  ' if ok else 'BAD '}{shot}  {size:,} bytes  pixel std {spread:.1f}")
    print(f"summary: {paths.summary_json}\nheadline: {paths.csv}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
