"""Shared fixtures: one embedded local Ray for the tests that need it, stopped by its handle."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

import pytest

os.environ.setdefault("RAY_DEDUP_LOGS", "0")
# The checkpoints the tests write are recorded here (and in their subprocesses), not in the user's home; the
# process that made the folder (the pytest controller, whose workers inherit it) removes it at exit.
if "DROVER_STATE_DIR" not in os.environ:
    os.environ["DROVER_STATE_DIR"] = tempfile.mkdtemp(prefix="drover-test-state-")
    atexit.register(shutil.rmtree, os.environ["DROVER_STATE_DIR"], ignore_errors=True)


@pytest.fixture(scope="session")
def ray_local():
    """A local Ray sized for a 2-core machine (a little over-subscribed: runners mostly wait on envs)."""
    import ray

    ray.init(address="local", num_cpus=4, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()


# The modules that hold the longest tests (learning runs, Tune searches, training subprocesses), longest
# first: the Makefile has pytest-xdist hand out one test at a time in this order, so the long tests start
# early on both workers and the short ones fill the end (longest-processing-time-first scheduling). A
# module's tests stay together, so its module-scoped fixtures are built at most once per worker.
LONG_FIRST = (
    "tests/algorithms/vtrace_ppo/test_learning.py",
    "tests/algorithms/vtrace_ppo/test_vtrace_ppo.py",
    "tests/app/test_tune_search.py",
    "tests/app/test_train.py",
    "tests/algorithms/vtrace_ppo/test_multi_learner.py",
    "tests/app/test_any_env.py",
    "tests/app/policy/test_export.py",
    "tests/app/test_ray_job.py",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    rank = {path: i for i, path in enumerate(LONG_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.split("::")[0], len(LONG_FIRST)))
