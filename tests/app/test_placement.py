"""Placement by resources: runners need ``drover_env_runner``, so on a 2-node cluster on loopback they
run on the worker node that advertises it, and training progresses."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from app.placement import LEARNER_RESOURCE, RUNNER_RESOURCE, placement_settings

ROOT = Path(__file__).resolve().parents[2]


def test_placement_settings():
    assert placement_settings("any", 2) == {"env_runners": {}, "learners": {}}
    spec = placement_settings("resources", 2)
    assert spec["env_runners"] == {"custom_resources_per_env_runner": {RUNNER_RESOURCE: 1}}
    assert spec["learners"] == {"custom_resources_per_learner": {LEARNER_RESOURCE: 1}}
    assert placement_settings("resources", 0)["learners"] == {}  # the driver's own learner
    with pytest.raises(ValueError, match="allowed values: any, resources"):
        placement_settings("gpu", 0)


@pytest.mark.slow
def test_runners_go_to_the_node_with_runner_resources():
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.app.two_node_run"],
        cwd=ROOT,
        env=env,
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        out = proc.communicate(timeout=400)[0]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    lines = [line for line in out.splitlines() if line.startswith("REPORT ")]
    assert proc.returncode == 0 and lines, out[-3000:]
    report = json.loads(lines[-1][len("REPORT ") :])
    assert report["worker_node"] != report["head_node"] == report["driver_node"]
    assert report["runner_nodes"] == [report["worker_node"]] * 2
    steps = report["env_steps"]
    assert steps[-1] > steps[0] and steps[-1] > 2000 and report["learner_updates"] > 0
