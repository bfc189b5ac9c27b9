"""Fixtures of the ingest tests."""

from __future__ import annotations

import pytest

from peduncle.storage import Storage


@pytest.fixture
def storage(tmp_path):
    return Storage(str(tmp_path / "storage"))
