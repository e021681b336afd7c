"""Shared fixtures: one embedded local Ray for the tests that need it, stopped by its handle."""

from __future__ import annotations

import os
import tempfile

import pytest

os.environ.setdefault("RAY_DEDUP_LOGS", "0")
# The checkpoints the tests write are recorded here (and in their subprocesses), not in the user's home.
os.environ.setdefault("DROVER_STATE_DIR", tempfile.mkdtemp(prefix="drover-test-state-"))


@pytest.fixture(scope="session")
def ray_local():
    """A local Ray sized for a 2-core machine (a little over-subscribed: runners mostly wait on envs)."""
    import ray

    ray.init(num_cpus=4, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()
