"""Kickstarting (Schmitt et al. 2018, "Kickstarting Deep Reinforcement Learning"): a teacher's actions as
an auxiliary loss on the student's policy, annealed so that the RL loss takes over.

The env reports, for every observation ``s_t``, the teacher's action ``a_T(s_t)`` in
``info["teacher_action"]`` (Driving-v0's ``teacher="idm"``: the IDM/MOBIL driver, which reads the
simulator's state while the student sees only its own observation: a privileged teacher, as in
"Learning by Cheating", Chen et al. 2019). The student acts throughout, so the labels are on the
student's own state distribution (DAgger's, Ross et al. 2011). With ``kickstart_coeff`` λ_KS(t) > 0 the
learner adds, for a Box action and a Gaussian policy with mean ``m_θ``:

    L_KS = λ_KS(t) · E_t[ ‖m_θ(s_t) − ā_T(s_t)‖² ]

with ``ā_T`` the teacher's action in the module's units (``normalize_actions``: ``2 (a − low) ÷ (high −
low) − 1``) clipped to ``[−1 − MARGIN, 1 + MARGIN]``: an unclipped label past a bound (a brake command
while accelerating) pulls the mean past it, so the clipped action is the teacher's. The regression
moves the mean only (a deterministic teacher has no σ to match); σ is left to the RL loss.

With ``kickstart_shortfall_weights`` κ (one per action dimension) an error where the student's mean falls
short of the label weighs κ_i, one above it 1:

    L_KS = λ_KS(t) · E_t[ Σ_i κ_i(t) (m_θ,i(s_t) − ā_T,i(s_t))² ],  κ_i(t) = κ_i if m_θ,i < ā_T,i else 1

so that the costly side of a miss can cost more (Driving-v0: braking less than the teacher toward a
stalled car is a crash, braking more a little lost progress). Steps with
weight 0 in the RL loss (IMPALA's appended bootstrap step, stale steps) and steps without a label (an
episode's final observation) add nothing.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from ray.rllib.connectors.connector_v2 import ConnectorV2
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.core.rl_module.multi_rl_module import MultiRLModule
from ray.rllib.utils.annotations import override

TEACHER_ACTION = "teacher_action"  # the info key an env puts its teacher's action under
TEACHER_ACTIONS = "teacher_actions"  # the train batch's column of labels (NaN where there is none)
MARGIN = 0.5  # how far past an action bound (module units) a label may pull the mean


class AddTeacherActions(ConnectorV2):
    """Learner connector piece: ``info["teacher_action"]`` of every step → the ``teacher_actions`` column,
    in the module's action units (see the module docstring); NaN rows where an info has no label."""

    def __init__(
        self,
        input_observation_space: gym.Space | None = None,
        input_action_space: gym.Space | None = None,
        *,
        normalize_actions: bool = True,
        **kwargs: Any,
    ) -> None:
        super().__init__(input_observation_space, input_action_space, **kwargs)
        self.normalize_actions = normalize_actions

    def labels(self, infos: list[dict[str, Any]], space: gym.Space | None) -> np.ndarray:
        """``[len(infos), action_dim]`` labels in module units for action ``space``, NaN rows for infos
        without one."""
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
            raise ValueError(f"kickstart_coeff > 0 needs a 1-D Box action space, not {space}")
        missing = np.full(space.shape, np.nan, np.float32)
        rows = np.stack([np.asarray(info.get(TEACHER_ACTION, missing), np.float32) for info in infos])
        if self.normalize_actions and np.isfinite(space.low).all() and np.isfinite(space.high).all():
            rows = 2.0 * (rows - space.low) / (space.high - space.low) - 1.0
            rows = np.clip(rows, -1.0 - MARGIN, 1.0 + MARGIN)
        return rows.astype(np.float32)

    @override(ConnectorV2)
    def __call__(self, *, rl_module, batch, episodes, explore=None, shared_data=None, **kwargs) -> Any:
        # RLlib's Learner builds its pipeline without spaces: the module's action space instead.
        module = rl_module[DEFAULT_MODULE_ID] if isinstance(rl_module, MultiRLModule) else rl_module
        space = self.input_action_space or module.action_space
        for episode in self.single_agent_episode_iterator(episodes, agents_that_stepped_only=False):
            n = len(episode)
            infos = list(episode.get_infos(slice(0, n))) if n else []
            self.add_n_batch_items(
                batch,
                TEACHER_ACTIONS,
                items_to_add=self.labels(infos, space),
                num_items=n,
                single_agent_episode=episode,
            )
        return batch


def kickstart_loss(
    mean: torch.Tensor,
    labels: torch.Tensor,
    weights: torch.Tensor,
    shortfall_weights: Sequence[float] | None = None,
) -> torch.Tensor:
    """``Σ_t w_t Σ_i κ_i(t) (m_t,i − ā_t,i)² ÷ Σ_t w_t`` over the steps that have a label (``mean``,
    ``labels``: ``[..., d]``; ``weights``: ``[...]``; ``shortfall_weights``: the ``d`` κ_i of the module
    docstring, None: all 1)."""
    has = torch.isfinite(labels).all(-1)
    w = weights * has.to(weights.dtype)
    error = mean - torch.nan_to_num(labels)
    sq = error**2
    if shortfall_weights is not None:
        if len(shortfall_weights) != mean.shape[-1]:
            raise ValueError(
                f"kickstart_shortfall_weights = {list(shortfall_weights)}; allowed values: {mean.shape[-1]} "
                "numbers >= 0, one per action dimension"
            )
        kappa = torch.as_tensor(shortfall_weights, dtype=mean.dtype, device=mean.device)
        sq = sq * torch.where(error < 0, kappa, torch.ones_like(kappa))
    return (sq.sum(-1) * w).sum() / w.sum().clamp(min=1.0)
