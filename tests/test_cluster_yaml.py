"""cluster.yaml: valid for Ray's cluster launcher (its own schema), placement resources as Drover
asks for them, dashboard kept on the head's loopback."""

from __future__ import annotations

from pathlib import Path

import yaml
from ray.autoscaler._private.util import prepare_config, validate_config

from app.local_ray import TASK_EVENTS_KEPT
from app.placement import LEARNER_RESOURCE, RUNNER_RESOURCE

CLUSTER_YAML = Path(__file__).resolve().parents[1] / "cluster.yaml"


def _load() -> dict:
    return yaml.safe_load(CLUSTER_YAML.read_text())


def test_cluster_yaml_passes_rays_schema_validation():
    validate_config(prepare_config(_load()))  # what `ray up` runs before it starts anything


def test_schema_validation_catches_a_mistake():
    import jsonschema
    import pytest

    config = _load()
    config["available_node_types"]["cpu_worker"]["min_worker"] = 1  # typo for min_workers
    with pytest.raises(jsonschema.ValidationError):
        validate_config(prepare_config(config))


def test_runner_and_learner_resources_live_on_separate_worker_types():
    types = _load()["available_node_types"]
    head = _load()["head_node_type"]
    runners = [name for name, t in types.items() if RUNNER_RESOURCE in t["resources"]]
    learners = [name for name, t in types.items() if LEARNER_RESOURCE in t["resources"]]
    assert runners == ["cpu_worker"] and learners == ["gpu_worker"] and head not in runners + learners
    assert types["gpu_worker"]["resources"].get("GPU", 0) >= 1
    assert types["cpu_worker"]["resources"][RUNNER_RESOURCE] == types["cpu_worker"]["resources"]["CPU"]


def test_dashboard_is_private_and_drover_is_installed():
    config = _load()
    head_start = " ".join(config["head_start_ray_commands"])
    assert "--dashboard-host=127.0.0.1" in head_start
    assert f"RAY_task_events_max_num_task_in_gcs={TASK_EVENTS_KEPT}" in head_start  # as app/local_ray.py
    assert any("pip install -q torch==2.13.0" in c for c in config["setup_commands"])
    assert any("pip install -q -e ~/drover" in c for c in config["setup_commands"])
