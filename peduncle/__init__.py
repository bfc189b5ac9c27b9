"""peduncle: field recordings of a sweet-pepper harvesting robot to datasets, peduncle detectors,
detections with cutting poses, and per-cultivar reports (docs/architecture.md)."""

from importlib.metadata import PackageNotFoundError, version


def package_version() -> str:
    """The installed distribution's version (model versions hash it; `peduncle --version`)."""
    try:
        return version("peduncle")
    except PackageNotFoundError:  # running from a source tree that is not installed
        return "0+unknown"
