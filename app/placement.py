"""Where env runners and learners run on a cluster: by Ray resources.

``--placement resources`` makes every env runner ask for one unit of ``drover_env_runner`` and every
remote learner for one unit of ``drover_learner``. Nodes advertise them (``ray start
--resources='{"drover_env_runner": 16}'``, or ``resources:`` in ``cluster.yaml``), so runners land on
the CPU worker type and learners on the GPU worker type; with ``num_gpus_per_learner=1`` (``--set
num_gpus_per_learner=1``) a learner also needs a GPU and trains with NCCL. ``--placement any`` (the
default) lets Ray put them wherever CPUs are free, as on a laptop.
"""

from __future__ import annotations

from typing import Any

RUNNER_RESOURCE = "drover_env_runner"
LEARNER_RESOURCE = "drover_learner"
PLACEMENTS = ("any", "resources")


def placement_settings(placement: str, num_learners: int) -> dict[str, dict[str, Any]]:
    """``env_runners(...)`` and ``learners(...)`` keyword arguments for ``placement``."""
    if placement not in PLACEMENTS:
        raise ValueError(f"--placement {placement!r}; allowed values: {', '.join(PLACEMENTS)}")
    if placement == "any":
        return {"env_runners": {}, "learners": {}}
    learners = {"custom_resources_per_learner": {LEARNER_RESOURCE: 1}} if num_learners > 0 else {}
    return {"env_runners": {"custom_resources_per_env_runner": {RUNNER_RESOURCE: 1}}, "learners": learners}
