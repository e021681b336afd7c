"""Every preset builds a validated config; the space-kind defaults pick the image layer for images."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from app.experiment import Experiment
from app.presets import IMAGE_LAYER, PRESETS, get_preset, space_kind

CASES = [(env, name) for env, presets in PRESETS.items() for name in presets]


@pytest.mark.parametrize("env,name", CASES)
def test_every_preset_builds_a_validated_config(env, name):
    config = Experiment(env=env, preset=name).build_config()
    layout = config.model_config["observation_layout"]
    assert (layout is not None) == bool(PRESETS[env][name]["env_config"].get("camera"))


def test_the_camera_preset_sees_through_a_cnn_without_lidar():
    config = Experiment(env="Driving-v0", preset="camera").build_config()
    images = [e for e in config.model_config["observation_layout"] if "image" in e]
    assert [e["image"] for e in images] == [[4, 64, 64]] and not config.normalize_observations
    assert sum(e["size"] for e in config.model_config["observation_layout"]) == 4 * 64 * 64 + 9  # camera, ego


def test_space_kinds():
    box = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    image = gym.spaces.Box(0, 255, (36, 36, 3), np.uint8)
    assert space_kind(box, gym.spaces.MultiDiscrete([2, 3])) == "discrete"
    assert space_kind(gym.spaces.Dict({"pixels": image, "state": box}), box) == "continuous"
    preset = get_preset("Unknown-v0", spaces=(gym.spaces.Dict({"pixels": image, "state": box}), box))
    assert preset["training"]["normalize_observations"] is False and preset["model"] == {
        **get_preset("Unknown-v0", spaces=(box, box))["model"],
        **IMAGE_LAYER["model"],
    }
    with pytest.raises(ValueError, match="MultiDiscrete \\(1-D, from 0\\)"):
        space_kind(box, gym.spaces.MultiDiscrete([2, 3], start=[1, 0]))
