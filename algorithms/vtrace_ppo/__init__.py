"""The V-trace PPO algorithm on RLlib's new API stack: config + algorithm (``vtrace_ppo``), the learner
(loss on IMPALA's learner thread), the actor-critic RLModule and the settings they share."""

from algorithms.vtrace_ppo.vtrace_ppo import VTracePPO, VTracePPOConfig

__all__ = ["VTracePPO", "VTracePPOConfig"]
