"""A CartPole whose every step sleeps: sampling is slow, so an idle driver must not spin."""

from __future__ import annotations

import time

import gymnasium as gym


class SlowCartPole(gym.Wrapper):
    def __init__(self, config: dict | None = None) -> None:
        super().__init__(gym.make("CartPole-v1"))
        self.delay = (config or {}).get("delay_s", 0.002)

    def step(self, action):
        time.sleep(self.delay)
        return self.env.step(action)
