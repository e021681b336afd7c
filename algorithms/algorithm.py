"""``VTracePPO``: RLlib's IMPALA data flow (asynchronous env runners → learner queue → V-trace PPO
learner → weight broadcast) and a restore that puts the checkpointed connector state (observation
filter) into every remote env runner. The driver does not spin: ``VTracePPOConfig`` requires
``timeout_s_sampler_manager > 0``, so ``ray.wait`` on in-flight samples blocks when none is ready.
"""

from __future__ import annotations

from typing import Any

from ray.rllib.algorithms.impala.impala import IMPALA
from ray.rllib.core import COMPONENT_ENV_TO_MODULE_CONNECTOR, COMPONENT_MODULE_TO_ENV_CONNECTOR

from algorithms.config import VTracePPOConfig


class VTracePPO(IMPALA):
    """Asynchronous actor-learner PPO with V-trace off-policy correction; see ``algorithms.config``."""

    @classmethod
    def get_default_config(cls) -> VTracePPOConfig:
        return VTracePPOConfig()

    def restore_from_path(self, path, *args, **kwargs) -> None:
        super().restore_from_path(path, *args, **kwargs)
        self.push_connector_state_to_env_runners()

    def set_state(self, state: dict[str, Any]) -> None:
        super().set_state(state)
        self.push_connector_state_to_env_runners()

    def push_connector_state_to_env_runners(self) -> None:
        """Set the local connector state (e.g. MeanStdFilter statistics) on every remote runner, blocking."""
        group = self.env_runner_group
        if group is None or group.num_remote_env_runners() == 0 or self.env_runner is None:
            return
        components = [COMPONENT_ENV_TO_MODULE_CONNECTOR, COMPONENT_MODULE_TO_ENV_CONNECTOR]
        state = self.env_runner.get_state(components=components)
        group.foreach_env_runner(lambda runner, s=state: runner.set_state(s), local_env_runner=False)
