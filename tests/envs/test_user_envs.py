"""Any env a user brings resolves: gymnasium ids, ids from packages, module:Class, creators, --env-module."""

from __future__ import annotations

import sys
import textwrap

import gymnasium as gym
import pytest

from envs.user_envs import ensure_registered, make_registered

PACKAGE = '''
import gymnasium as gym
import numpy as np


class TargetEnv(gym.Env):
    """A point on a line driven to 0: x' = clip(x + 0.1 a), reward -|x'|, 50 steps."""

    def __init__(self, start=0.8):
        self.start = start
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t, self.x = 0, self.start * (1 if self.np_random.random() < 0.5 else -1)
        return np.array([self.x], np.float32), {}

    def step(self, action):
        self.t += 1
        self.x = float(np.clip(self.x + 0.1 * float(np.clip(action[0], -1, 1)), -1, 1))
        return np.array([self.x], np.float32), -abs(self.x), False, self.t >= 50, {}


def make_target(env_config):
    return TargetEnv(**env_config)


gym.register("RobotTarget-v0", entry_point=TargetEnv)
'''


@pytest.fixture()
def robot_package(tmp_path, monkeypatch):
    """A package outside the project: ``robot_envs`` (TargetEnv, make_target; registers RobotTarget-v0)."""
    (tmp_path / "robot_envs").mkdir()
    (tmp_path / "robot_envs" / "__init__.py").write_text(textwrap.dedent(PACKAGE))
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    sys.modules.pop("robot_envs", None)
    for name in ("robot_envs/TargetEnv", "robot_envs/make_target", "RobotTarget-v0"):
        gym.registry.pop(name, None)


def test_registered_ids_and_packages_resolve():
    assert ensure_registered("CartPole-v1") == ()
    assert ensure_registered("Hopper-v5") == ()
    assert ensure_registered("highway-fast-v0") == ("highway_env",)  # imported for it, here and in runners


def test_an_unknown_id_names_the_closest(capsys):
    with pytest.raises(ValueError, match=r"--env 'Hoper-v5': not a registered gymnasium id \(closest: Hopper-v5"):
        ensure_registered("Hoper-v5")


def test_module_class_and_creator_and_env_module(robot_package):
    with pytest.raises(ValueError, match="RobotTarget-v0"):  # not registered until its module is imported
        ensure_registered("RobotTarget-v0")
    assert ensure_registered("RobotTarget-v0", ["robot_envs"]) == ("robot_envs",)
    env = make_registered("robot_envs:TargetEnv", (), {"start": 0.5})
    assert env.unwrapped.start == 0.5
    env = make_registered("robot_envs:make_target", (), {"start": 0.3})
    assert env.unwrapped.start == 0.3
    with pytest.raises(ValueError, match="has no 'Nope'"):
        ensure_registered("robot_envs:Nope")
    with pytest.raises(ValueError, match="--env-module 'no_such_pkg'"):
        ensure_registered("CartPole-v1", ["no_such_pkg"])


def test_a_dotted_module_path_is_a_valid_gymnasium_id():
    """``pkg.module:attr`` (gymnasium's namespace takes no dots: it used to raise 'Malformed environment ID')."""
    try:
        env = make_registered("tests.algorithms.flaky_env:make", (), {"raise": 0.0})
        assert env.reset(seed=0)[0].shape == (4,)
    finally:
        gym.registry.pop("tests-algorithms-flaky_env/make", None)
