"""``VTracePPO``: RLlib's IMPALA data flow (asynchronous env runners → learner queue → V-trace PPO
learner → weight broadcast) and a restore that puts the checkpointed connector state (observation
filter) and weights into every remote env runner and the env-runner state server. The driver does not
spin: ``VTracePPOConfig`` requires ``timeout_s_sampler_manager > 0``, so ``ray.wait`` on in-flight
samples blocks when none is ready.
"""

from __future__ import annotations

from typing import Any

import ray
from ray.rllib.algorithms.impala.impala import IMPALA
from ray.rllib.core import (
    COMPONENT_ENV_TO_MODULE_CONNECTOR,
    COMPONENT_LEARNER,
    COMPONENT_MODULE_TO_ENV_CONNECTOR,
    COMPONENT_RL_MODULE,
)
from ray.rllib.utils.metrics import WEIGHTS_SEQ_NO

from algorithms.config import VTracePPOConfig


class VTracePPO(IMPALA):
    """Asynchronous actor-learner PPO with V-trace off-policy correction; see ``algorithms.config``."""

    @classmethod
    def get_default_config(cls) -> VTracePPOConfig:
        return VTracePPOConfig()

    def restore_from_path(self, path, *args, **kwargs) -> None:
        super().restore_from_path(path, *args, **kwargs)
        self.push_restored_state_to_env_runners()

    def set_state(self, state: dict[str, Any]) -> None:
        super().set_state(state)
        self.push_restored_state_to_env_runners()

    def push_restored_state_to_env_runners(self) -> None:
        """Make the restored connector state and weights win over anything the runners hold.

        Runners apply a pulled state only when its ``WEIGHTS_SEQ_NO`` is newer than theirs, and the
        state server may still hold the pre-restore state. So the restored state gets a sequence
        number above every one seen (the learners continue from it), goes to the state server, and is
        set on every remote runner with a blocking call (fire-and-forget calls can be skipped).
        """
        group = self.env_runner_group
        if group is None or group.num_remote_env_runners() == 0:
            return
        components = [COMPONENT_ENV_TO_MODULE_CONNECTOR, COMPONENT_MODULE_TO_ENV_CONNECTOR]
        if self.env_runner is not None:
            state = self.env_runner.get_state(components=components)
        else:
            state = {
                COMPONENT_ENV_TO_MODULE_CONNECTOR: self.env_to_module_connector.get_state(),
                COMPONENT_MODULE_TO_ENV_CONNECTOR: self.module_to_env_connector.get_state(),
            }
        learner_state = self.learner_group.get_state(
            components=COMPONENT_LEARNER + "/" + COMPONENT_RL_MODULE, inference_only=True
        )[COMPONENT_LEARNER]
        server = getattr(self, "_env_runner_state_server", None)
        seen = [learner_state.get(WEIGHTS_SEQ_NO, 0)]
        seen += group.foreach_env_runner(lambda runner: runner._weights_seq_no, local_env_runner=False)
        if server is not None:
            seen.append(ray.get(server.get_version.remote()))
        seq_no = max(seen) + 1
        self.learner_group.foreach_learner(lambda learner, s=seq_no: setattr(learner, "_weights_seq_no", s))
        state[COMPONENT_RL_MODULE] = learner_state[COMPONENT_RL_MODULE]
        state[WEIGHTS_SEQ_NO] = seq_no
        if server is not None:
            ray.get(server.push.remote(state))
        group.foreach_env_runner(lambda runner, s=state: runner.set_state(s), local_env_runner=False)
