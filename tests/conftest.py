"""Shared fixtures. Prefect's environment is set here, before anything imports prefect."""

from __future__ import annotations

import os
import tempfile

_PREFECT_HOME = tempfile.mkdtemp(prefix="peduncle-prefect-")
os.environ.setdefault("PREFECT_HOME", _PREFECT_HOME)
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "90")
os.environ.setdefault("PREFECT_LOGGING_TO_API_ENABLED", "false")

import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

# property tests draw the same examples on every run (a CI gate must be reproducible);
# HYPOTHESIS_PROFILE=explore searches afresh each time
settings.register_profile("ci", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture(scope="session")
def prefect_harness():
    """One Prefect test server for the whole session; only the flow tests ask for it."""
    from prefect.testing.utilities import prefect_test_harness

    with prefect_test_harness(server_startup_timeout=90):
        yield


@pytest.fixture(scope="session")
def sim_trip(tmp_path_factory):
    """A tiny simulated field trip: one ducati recording of 3 frames, with annotations."""
    from peduncle.sim.trip import TripSpec, write_trip

    out = tmp_path_factory.mktemp("sim-trip")
    write_trip(
        out,
        TripSpec(
            cultivars=("ducati",),
            sites=("cleveland",),
            recordings=1,
            frames_per_recording=3,
            seed=3,
        ),
    )
    return out
