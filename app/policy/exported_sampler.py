"""Sampling with an exported stochastic policy, into episodes the V-trace learner can train on.

The external actor (``app/external_actor.py --policy FILE.onnx``) acts with the exported graph instead of
an RLModule. What the learner needs from each step, and where it comes from in the graph's outputs:

- the observation the learner trains on: ``observation`` (flattened and normalised with the frozen
  filter statistics, as the runners' connectors would);
- the action in module space: ``module_action{leaf}`` (the Gaussian sample before unsquashing, the
  category index);
- the behaviour log-probability ``log μ(a|s)``: ``action_logp``, for V-trace's ratios ``π/μ``; it is exact
  because the graph itself draws the action from the ``noise`` input (``a = μ + σ ε`` /
  Gumbel-max), so a deterministic export is refused here (its actions have no density);
- the behaviour distribution's inputs: ``action_dist_inputs`` (the learner's KL term);
- the weights version the samples are tagged with: the sidecar's ``weights_seq_no`` (fixed: an exported
  policy does not follow the learner, so its policy lag grows; V-trace corrects for it, and the
  learner's ``max_policy_lag`` drops what is too old).

Each env's observation is normalised by the graph call that acts on it, so a step enters its episode
one call later, when its next observation has been through the graph.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from app.policy.onnx_policy import OnnxPolicy
from envs.user_envs import make


class ExportedPolicySampler:
    """``sample()`` → episode chunks of ``rollout_fragment_length`` steps per env (as ``VectorEnvRunner``)."""

    def __init__(self, policy_path: Path, num_envs: int, rollout_fragment_length: int, seed: int | None = None) -> None:
        self.policy = OnnxPolicy(policy_path)
        if self.policy.deterministic:
            raise ValueError(
                f"{policy_path}: a deterministic export has no behaviour log-probabilities for V-trace; "
                "export with drover export --stochastic"
            )
        spec = self.policy.spec
        self.version = int(spec.get("weights_seq_no") or 0)
        self.envs = [make(spec["env"], **spec["env_config"]) for _ in range(num_envs)]
        self.T = rollout_fragment_length
        self.rng = np.random.default_rng(seed)
        self.raw = [env.reset(seed=None if seed is None else seed + i)[0] for i, env in enumerate(self.envs)]
        self.episodes = [self._new_episode() for _ in self.envs]
        self.pending: list[dict[str, Any] | None] = [None] * num_envs  # the step waiting for its next observation
        self.returns: list[float] = []

    @staticmethod
    def _new_episode() -> Any:
        from ray.rllib.env.single_agent_episode import SingleAgentEpisode

        return SingleAgentEpisode()

    def _module_action(self, outputs: dict[str, np.ndarray], i: int) -> Any:
        suffixes = self.policy.action_suffixes
        if suffixes == [""]:
            return outputs["module_action"][i]
        return self.policy.structure({s: outputs[f"module_action{s}"][i] for s in suffixes})

    def sample(self) -> list[Any]:
        """``T`` graph calls over all envs; returns the finished episodes and the ongoing chunks (numpy-ised)."""
        from ray.rllib.core.columns import Columns
        from ray.rllib.utils.metrics import WEIGHTS_SEQ_NO

        done: list[Any] = []
        for _ in range(self.T):
            outputs = self.policy.run(self.policy.batch_inputs(self.raw), self.rng)
            actions = self.policy.actions(outputs)
            for i, env in enumerate(self.envs):
                x = outputs["observation"][i]
                step = self.pending[i]
                episode = self.episodes[i]
                if step is None:
                    episode.add_env_reset(observation=x)
                else:
                    episode.add_env_step(observation=x, **step)
                    if step["terminated"] or step["truncated"]:
                        done.append(episode.to_numpy())
                        self.returns.append(float(episode.get_return()))
                        self.episodes[i] = self._new_episode()
                        self.pending[i] = None
                        self.raw[i] = env.reset()[0]
                        continue
                obs, reward, terminated, truncated, _ = env.step(actions[i])
                self.raw[i] = obs
                self.pending[i] = {
                    "action": self._module_action(outputs, i),
                    "reward": float(reward),
                    "terminated": bool(terminated),
                    "truncated": bool(truncated),
                    "extra_model_outputs": {
                        Columns.ACTION_LOGP: outputs["action_logp"][i],
                        Columns.ACTION_DIST_INPUTS: outputs["action_dist_inputs"][i],
                        WEIGHTS_SEQ_NO: self.version,
                    },
                }
        chunks = []
        for i, episode in enumerate(self.episodes):
            if episode.t - episode.t_started > 0:
                self.episodes[i] = episode.cut()
                chunks.append(episode.to_numpy())
        return done + chunks

    def get_metrics(self) -> dict[str, float]:
        recent = self.returns[-20:]
        return {"episode_return_mean": float(np.mean(recent)) if recent else float("nan")}

    def stop(self) -> None:
        for env in self.envs:
            env.close()
