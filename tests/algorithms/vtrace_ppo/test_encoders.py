"""Image encoders: the layout matches RLlib's flattening, each image reaches its CNN intact, bad stacks refused."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.utils.numpy import flatten_inputs_to_1d_tensor
from ray.rllib.utils.spaces.space_utils import get_base_struct_from_space

from algorithms.vtrace_ppo.encoders import (
    NATURE_CNN,
    FlatObservationEncoder,
    check_conv_filters,
    conv_output_shape,
    image_shape,
    observation_layout,
)
from algorithms.vtrace_ppo.rl_module import ActorCriticModule, validate_model_config

SMALL_CONV = [[4, 3, 2], [8, 3, 1]]
DICT_SPACE = gym.spaces.Dict(
    {
        "pixels": gym.spaces.Box(0, 255, (12, 10, 3), np.uint8),  # H×W×C
        "state": gym.spaces.Box(-1.0, 1.0, (5,), np.float32),
        "camera": gym.spaces.Box(0.0, 1.0, (2, 9, 9), np.float32),  # C×H×W, as Driving-v0's stack
        "mode": gym.spaces.Discrete(3),
    }
)


def flat(space: gym.Space, samples: list) -> np.ndarray:
    """What RLlib's FlattenObservations connector hands the module."""
    batch = {k: np.stack([s[k] for s in samples]) for k in space.spaces}
    return flatten_inputs_to_1d_tensor(batch, spaces_struct=get_base_struct_from_space(space))


def test_image_shapes():
    assert image_shape(gym.spaces.Box(0, 255, (84, 84, 4), np.uint8)) == ([4, 84, 84], True)
    assert image_shape(gym.spaces.Box(0.0, 1.0, (4, 64, 64), np.float32)) == ([4, 64, 64], False)
    assert image_shape(gym.spaces.Box(0, 255, (28, 28), np.uint8)) == ([1, 28, 28], False)
    assert image_shape(gym.spaces.Box(-1.0, 1.0, (32, 2), np.float32)) is None  # lidar beams: a vector
    assert observation_layout(gym.spaces.Box(-1.0, 1.0, (5, 5), np.float32), normalized=True) is None


def test_the_layout_follows_rllib_flattening_and_each_image_reaches_its_cnn_intact():
    DICT_SPACE.seed(0)
    samples = [DICT_SPACE.sample() for _ in range(6)]
    x = torch.from_numpy(flat(DICT_SPACE, samples))
    layout = observation_layout(DICT_SPACE, normalized=False)
    assert [e["size"] for e in layout] == [2 * 9 * 9, 3, 12 * 10 * 3, 5]  # camera, mode, pixels, state (sorted)
    assert sum(e["size"] for e in layout) == x.shape[1]
    encoder = FlatObservationEncoder(layout, SMALL_CONV, conv_out=7)
    assert encoder.out_dim == 7 + 3 + 7 + 5
    out = encoder(x)
    camera = torch.from_numpy(np.stack([s["camera"] for s in samples]))
    pixels = torch.from_numpy(np.stack([s["pixels"] for s in samples])).float().permute(0, 3, 1, 2) / 255.0
    torch.testing.assert_close(out[:, :7], encoder.convs[0](camera))
    torch.testing.assert_close(out[:, 7:10], x[:, 162:165])  # the one-hot mode as it is
    torch.testing.assert_close(out[:, 10:17], encoder.convs[1](pixels))
    torch.testing.assert_close(out[:, 17:], torch.from_numpy(np.stack([s["state"] for s in samples])))
    # leading [B, T] dims (training batches) keep their shape
    assert encoder(x.reshape(2, 3, -1)).shape == (2, 3, encoder.out_dim)


def test_filtered_pixels_are_not_rescaled():
    layout = observation_layout(DICT_SPACE, normalized=True)
    assert {e.get("scale") for e in layout if "image" in e} == {1.0}


def test_the_nature_cnn_fits_64_pixels_and_small_images_are_refused_by_name():
    assert conv_output_shape([4, 64, 64], NATURE_CNN) == [64, 4, 4]
    layout = observation_layout(DICT_SPACE, normalized=False)
    with pytest.raises(ValueError, match=r"conv_filters = .* shrink a \[2, 9, 9\]"):
        check_conv_filters(layout, NATURE_CNN)
    with pytest.raises(ValueError, match="conv_filters = .*allowed values: a list of 1-16"):
        check_conv_filters(layout, [[4, 3]])
    with pytest.raises(ValueError, match="observation_layout"):
        validate_model_config({"observation_layout": "camera"})


def test_an_actor_critic_with_images_samples_and_trains_through_the_cnns():
    layout = observation_layout(DICT_SPACE, normalized=False)
    dim = sum(e["size"] for e in layout)
    model_config = {"observation_layout": layout, "conv_filters": SMALL_CONV, "conv_out": 16}
    module = ActorCriticModule(
        observation_space=gym.spaces.Box(-np.inf, np.inf, (dim,), np.float32),
        action_space=gym.spaces.Box(-1.0, 1.0, (2,), np.float32),
        model_config=model_config,
    )
    assert len(module.actor[0].convs) == 2 and len(module.critic[0].convs) == 2  # no shared torso
    DICT_SPACE.seed(1)
    obs = torch.from_numpy(flat(DICT_SPACE, [DICT_SPACE.sample() for _ in range(8)]))
    out = module.forward_exploration({Columns.OBS: obs})
    assert out[Columns.ACTIONS].shape == (8, 2) and torch.isfinite(out[Columns.ACTION_LOGP]).all()
    train = module.forward_train({Columns.OBS: obs})
    loss = train[Columns.VF_PREDS].square().mean() + train[Columns.ACTION_DIST_INPUTS].square().mean()
    loss.backward()
    for conv in (module.actor[0].convs[0], module.critic[0].convs[1]):
        assert conv.net[0].weight.grad is not None and conv.net[0].weight.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="observation_layout covers"):
        ActorCriticModule(
            observation_space=gym.spaces.Box(-np.inf, np.inf, (dim + 1,), np.float32),
            action_space=gym.spaces.Discrete(2),
            model_config=model_config,
        )
