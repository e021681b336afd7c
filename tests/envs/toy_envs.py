"""One-step tasks for space kinds the shipped envs lack (random play and a perfect policy far apart).

- ``LitSideEnv`` (the CNN path): which half of a 36×36×1 uint8 image is lit? A 6×6 bright block lies
  somewhere in the left or the right half; action 0 (left) or 1 (right) earns 1 when it names that half.
  Random play averages 0.5; only a policy that reads the pixels gets near 1.
- ``CopyDigitsEnv`` (MultiDiscrete actions): observe 3 digits in 0..3 (MultiDiscrete observation), act
  ``MultiDiscrete([4, 4, 4])``; the reward is the fraction of digits copied. Random play averages 0.25.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

SIZE, BLOCK = 36, 6


class LitSideEnv(gym.Env):
    observation_space = gym.spaces.Box(0, 255, (SIZE, SIZE, 1), np.uint8)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, env_config: dict[str, Any] | None = None) -> None:
        self.side = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.side = int(self.np_random.integers(2))
        image = np.zeros((SIZE, SIZE, 1), np.uint8)
        row = int(self.np_random.integers(SIZE - BLOCK + 1))
        col = int(self.np_random.integers(SIZE // 2 - BLOCK + 1)) + self.side * SIZE // 2
        image[row : row + BLOCK, col : col + BLOCK] = 255
        return image, {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        reward = float(int(action) == self.side)
        return np.zeros((SIZE, SIZE, 1), np.uint8), reward, True, False, {}


class CopyDigitsEnv(gym.Env):
    observation_space = gym.spaces.MultiDiscrete([4, 4, 4])
    action_space = gym.spaces.MultiDiscrete([4, 4, 4])

    def __init__(self, env_config: dict[str, Any] | None = None) -> None:
        self.digits = np.zeros(3, np.int64)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.digits = self.np_random.integers(0, 4, 3)
        return self.digits.copy(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        reward = float(np.mean(np.asarray(action) == self.digits))
        return self.digits.copy(), reward, True, False, {}


# Ids for tests that build these envs by name (``--env-module tests.envs.toy_envs``).
for _name, _cls in (("LitSide-v0", LitSideEnv), ("CopyDigits-v0", CopyDigitsEnv)):
    if _name not in gym.registry:
        gym.register(_name, entry_point=_cls)
