"""``RestartingSubEnv``: one sub-env of a vector env that raised is rebuilt on its own; the others go on.

RLlib handles an exception from ``env.step()`` by recreating *every* sub-env of the runner and throwing
away the steps its ``sample()`` call had collected. With ``n`` sub-envs that each fail with probability
``p`` per step, every episode of the runner then ends after ``1 / (1 − (1 − p)ⁿ)`` steps on average:
≈ 13 at ``p`` = 1 % and 8 sub-envs, whatever the policy. Here each sub-env is wrapped: when its
``step()`` raises, the wrapper replaces it with a fresh one (``SyncVectorEnv.env_fns[i]``, or
``gym.make`` of the sub-env's spec) and reports the failed step as a *truncation* at the last
observation with reward 0 (the episode ends where the simulator left it and its value is bootstrapped
there, as at a time limit; the one made-up step biases that action's advantage by ``(γ − 1) V(s)``). The
vector env's next-step autoreset then resets the fresh env. The failures are counted (``num_failures``)
and so is the run of failures with no good step between (``consecutive_failures``, what ends a run
with a persistently failing env). A ``reset()`` that keeps raising after ``RESET_ATTEMPTS`` fresh envs
is passed on, and RLlib's own recreation takes over.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import gymnasium as gym

logger = logging.getLogger(__name__)

RESET_ATTEMPTS = 3  # fresh envs tried for one reset() before the error goes to RLlib
FAILURE_INFO = "env_failure"  # info key of the truncated step that stands for a failed step()
_logged_failures = 0  # failures in this process (logged at powers of two: a flaky env does not flood the log)


class RestartingSubEnv(gym.Wrapper):
    """A sub-env rebuilt by ``make`` whenever ``step()`` raises (that step: truncated, reward 0)."""

    def __init__(self, env: gym.Env, make: Callable[[], gym.Env], index: int = 0) -> None:
        super().__init__(env)
        self.make = make
        self.index = index
        self.num_failures = 0
        self.consecutive_failures = 0  # failures since the last step that did not raise
        self.last_obs: Any = None

    def _rebuild(self, error: BaseException, where: str) -> None:
        global _logged_failures
        self.num_failures += 1
        self.consecutive_failures += 1
        _logged_failures += 1
        if _logged_failures & (_logged_failures - 1) == 0:  # the 1st, 2nd, 4th, 8th, ... of this process
            logger.warning(
                "sub-env %d: %s raised (failure %d of this runner's sub-envs); rebuilding it",
                self.index,
                where,
                _logged_failures,
                exc_info=error,
            )
        try:
            self.env.close()
        except Exception:  # a crashed simulator may not close cleanly; it is dropped either way
            pass
        self.env = self.make()

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        try:
            obs, reward, terminated, truncated, info = self.env.step(action)
        except Exception as error:
            self._rebuild(error, "step()")
            return self.last_obs, 0.0, False, True, {FAILURE_INFO: True}
        self.consecutive_failures = 0
        self.last_obs = obs
        return obs, reward, terminated, truncated, info

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        attempts = 1
        while True:
            try:
                obs, info = self.env.reset(seed=seed, options=options)
            except Exception as error:
                if attempts >= RESET_ATTEMPTS:
                    raise
                attempts += 1
                self._rebuild(error, "reset()")
                continue
            self.last_obs = obs
            return obs, info


def _factory(vector_env: gym.vector.SyncVectorEnv, i: int) -> Callable[[], gym.Env] | None:
    """How to build sub-env ``i`` again: the vector env's ``env_fns[i]`` when it kept them as a list, else
    ``gym.make`` of the sub-env's own spec (``gym.make_vec`` hands over a generator, spent by then; RLlib
    registers every env it makes, its config inside the spec's entry point); None when neither exists."""
    fns = vector_env.env_fns
    if isinstance(fns, (list, tuple)) and len(fns) == vector_env.num_envs:
        return fns[i]
    spec = vector_env.envs[i].spec
    return (lambda: gym.make(spec)) if spec is not None else None


def install(vector_env: gym.vector.SyncVectorEnv) -> list[RestartingSubEnv]:
    """Wrap each sub-env of ``vector_env`` in place (the vector env keeps its identity); the wrappers, or
    [] (nothing wrapped) when a sub-env cannot be built again."""
    makers = [_factory(vector_env, i) for i in range(vector_env.num_envs)]
    if any(make is None for make in makers):
        return []
    wrapped = [
        RestartingSubEnv(env, make, i) for i, (env, make) in enumerate(zip(vector_env.envs, makers, strict=True))
    ]
    vector_env.envs = wrapped
    return wrapped
