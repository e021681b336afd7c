"""``ray job submit`` end to end against a local ``ray start --head`` on loopback, and the training
metrics on the node's Prometheus endpoint while the job runs."""

from __future__ import annotations

import json
import os
import re
import subprocess
import time
import urllib.request
import uuid
from pathlib import Path

import pytest
from ray.job_submission import JobStatus, JobSubmissionClient

from app.dashboard_metrics import GAUGES
from tests.ray_head import RayHead

ROOT = Path(__file__).resolve().parents[2]
RUNTIME_ENV = ROOT / "app" / "job_runtime_env.json"

pytestmark = pytest.mark.slow


def _scrape(url: str, headers: dict[str, str]) -> str:
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=5) as response:
            return response.read().decode()
    except OSError:
        return ""


def test_job_submit_trains_and_exports_metrics(tmp_path):
    out = tmp_path / "job-run"
    job_id = f"drover-test-{uuid.uuid4().hex[:8]}"
    name = f"jobtest{uuid.uuid4().hex[:6]}"
    with RayHead(num_cpus=3) as head:
        ray_cli = str(Path(head.env["PATH"].split(os.pathsep)[0]) / "ray")
        submit = [
            ray_cli,
            "job",
            "submit",
            "--no-wait",
            "--address",
            head.dashboard_url,
            "--submission-id",
            job_id,
            "--working-dir",
            ".",
            "--runtime-env",
            str(RUNTIME_ENV),
            "--",
            # A time budget, not a step budget: the job must outlive a few of Ray's metric exports (every
            # 10 s); 12k steps took 4 s of training on a fast VM, one export at best.
            "python",
            "-m",
            "app",
            "train",
            "--env",
            "CartPole-v1",
            "--stop-time-s",
            "25",
            "--output",
            str(out),
            "--name",
            name,
            "--checkpoint-every",
            "0",
            "--set",
            "model.actor_hiddens=[16]",
            "model.critic_hiddens=[16]",
        ]
        deadline = time.time() + 90
        while True:  # the node's job agent registers with the dashboard a few seconds after it starts
            submitted = subprocess.run(submit, cwd=ROOT, env=head.env, capture_output=True, text=True, timeout=120)
            if submitted.returncode == 0 or "No available agent" not in submitted.stderr or time.time() > deadline:
                break
            time.sleep(3)
        assert submitted.returncode == 0, submitted.stdout + submitted.stderr
        found: set[str] = set()
        headers = head.auth_header()
        client = JobSubmissionClient(head.dashboard_url, headers=headers)
        status = None
        deadline = time.time() + 400
        while time.time() < deadline:
            text = _scrape(head.metrics_url, headers)
            for gauge in GAUGES:
                if re.search(rf'^ray_{gauge}\{{[^}}]*experiment="{name}"', text, re.MULTILINE):
                    found.add(gauge)
            status = client.get_job_status(job_id)
            if status.is_terminal():
                break
            time.sleep(2)
        logs = subprocess.run(
            [ray_cli, "job", "logs", "--address", head.dashboard_url, job_id],
            env=head.env,
            capture_output=True,
            text=True,
            timeout=60,
        ).stdout
    assert status == JobStatus.SUCCEEDED, logs[-3000:] + str(status)
    assert "iter 1 |" in logs
    result = json.loads((out / "result.json").read_text())
    assert result["env_steps"] >= 12000 and Path(result["checkpoint"]).is_dir()
    # Gauges only get a value once measured; these are set from the first iterations on.
    expected = {
        "drover_env_steps_per_s",
        "drover_env_steps_total",
        "drover_policy_lag_mean",
        "drover_learner_queue_depth",
        "drover_rho_clip_fraction",
        "drover_learner_updates_per_s",
        "drover_episode_return_mean",
        "drover_dropped_steps",
    }
    assert expected <= found, f"missing on {head.metrics_url}: {sorted(expected - found)}"
