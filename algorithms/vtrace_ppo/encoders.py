"""Image encoders for flat observations: a CNN per image leaf, the vector leaves passed through.

The env-to-module connectors flatten every observation into one vector (RLlib's ``FlattenObservations``:
the leaves in ``tree.flatten`` order, dict keys sorted; Box → ``[B, −1]`` in C order, Discrete →
one-hot, MultiDiscrete → one one-hot per component, MultiBinary as is) and, with
``normalize_observations``, standardise it. :func:`observation_layout` records where each leaf lies in
that vector and which leaves are images; :class:`FlatObservationEncoder` cuts the vector back into its
leaves, runs every image through its own :class:`ConvEncoder` and concatenates the embeddings with the
vector leaves, for the actor's and the critic's MLPs.

An image leaf is a Box of rank 3 (``H×W×C`` when the last dimension is the smallest of first and last,
``C×H×W`` otherwise, as Driving-v0's stacked ``camera``) or a ``uint8`` Box of rank 2 (``H×W``, one
channel). Other rank-2 Boxes (lidar beams, highway-env's kinematics table) are vectors.

The default convolution stack is the Nature-DQN encoder (Mnih et al. 2015): 32 8×8 filters with stride 4,
64 4×4 stride 2, 64 3×3 stride 1, each followed by ReLU, then a 512-unit ReLU layer.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

NATURE_CNN: list[list[int]] = [[32, 8, 4], [64, 4, 2], [64, 3, 1]]
NATURE_CNN_OUT = 512


def _leaves(space: gym.Space) -> list[gym.Space]:
    """Leaves in ``tree.flatten`` order (dict keys sorted), as ``FlattenObservations`` concatenates them."""
    if isinstance(space, gym.spaces.Dict):
        return [leaf for k in sorted(space.spaces) for leaf in _leaves(space.spaces[k])]
    if isinstance(space, gym.spaces.Tuple):
        return [leaf for sub in space.spaces for leaf in _leaves(sub)]
    return [space]


def _flat_size(space: gym.Space) -> int:
    if isinstance(space, gym.spaces.Discrete):
        return int(space.n)
    if isinstance(space, gym.spaces.MultiDiscrete):
        return int(np.sum(space.nvec))
    return int(np.prod(space.shape))


def image_shape(space: gym.Space) -> tuple[list[int], bool] | None:
    """``([C, H, W], channels_last)`` of an image leaf (see the module docstring), None for a vector leaf."""
    if not isinstance(space, gym.spaces.Box):
        return None
    shape = [int(n) for n in space.shape]
    if len(shape) == 2 and space.dtype == np.uint8:
        return [1, *shape], False
    if len(shape) != 3:
        return None
    if shape[-1] < shape[0]:
        return [shape[2], shape[0], shape[1]], True
    return shape, False


def observation_layout(space: gym.Space, normalized: bool) -> list[dict[str, Any]] | None:
    """Per leaf of the flattened observation: ``size`` and, for images, ``image`` ``[C, H, W]``,
    ``channels_last`` and ``scale`` (1/255 for ``uint8`` pixels the observation filter does not standardise).
    None when no leaf is an image (the MLP takes the flat vector as it is)."""
    layout, any_image = [], False
    for leaf in _leaves(space):
        entry: dict[str, Any] = {"size": _flat_size(leaf)}
        image = image_shape(leaf)
        if image is not None:
            any_image = True
            entry["image"], entry["channels_last"] = image
            entry["scale"] = 1.0 / 255.0 if leaf.dtype == np.uint8 and not normalized else 1.0
        layout.append(entry)
    return layout if any_image else None


def conv_output_shape(image: list[int], conv_filters: list[list[int]]) -> list[int]:
    """``[C, H, W]`` after the valid (unpadded) convolutions ``[[out_channels, kernel, stride], ...]``."""
    c, h, w = image
    for out_channels, kernel, stride in conv_filters:
        c, h, w = out_channels, (h - kernel) // stride + 1, (w - kernel) // stride + 1
    return [c, h, w]


def check_conv_filters(layout: list[dict[str, Any]], conv_filters: Any) -> None:
    """ValueError (one line, naming ``conv_filters``) unless every image leaf keeps ≥ 1×1 after the stack."""
    if (
        not isinstance(conv_filters, (list, tuple))
        or not 0 < len(conv_filters) <= 16
        or not all(
            isinstance(f, (list, tuple)) and len(f) == 3 and all(type(n) is int and 0 < n <= 4096 for n in f)
            for f in conv_filters
        )
    ):
        raise ValueError(
            f"model_config: conv_filters = {conv_filters!r}; allowed values: a list of 1-16 "
            "[out_channels, kernel, stride] triples of ints in [1, 4096]"
        )
    for entry in layout:
        if "image" in entry and min(conv_output_shape(entry["image"], conv_filters)[1:]) < 1:
            raise ValueError(
                f"model_config: conv_filters = {conv_filters!r} shrink a {entry['image']} (C, H, W) image below "
                "1x1; allowed values: smaller kernels or strides for images this small"
            )


class ConvEncoder(nn.Module):
    """``[B, C, H, W]`` → ``[B, out_dim]``: ReLU convolutions, then one ReLU linear layer (orthogonal init,
    gain √2, as CleanRL's Atari PPO)."""

    def __init__(self, image: list[int], conv_filters: list[list[int]], out_dim: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        channels = image[0]
        for out_channels, kernel, stride in conv_filters:
            conv = nn.Conv2d(channels, out_channels, kernel, stride)
            nn.init.orthogonal_(conv.weight, math.sqrt(2))
            nn.init.zeros_(conv.bias)
            layers += [conv, nn.ReLU()]
            channels = out_channels
        head = nn.Linear(int(np.prod(conv_output_shape(image, conv_filters))), out_dim)
        nn.init.orthogonal_(head.weight, math.sqrt(2))
        nn.init.zeros_(head.bias)
        self.net = nn.Sequential(*layers, nn.Flatten(), head, nn.ReLU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class FlatObservationEncoder(nn.Module):
    """Flat observation ``[B, D]`` → ``[B, out_dim]``: the vector leaves as they are, each image leaf through
    its own :class:`ConvEncoder` (``out_dim`` = vector sizes + ``conv_out`` per image)."""

    def __init__(self, layout: list[dict[str, Any]], conv_filters: list[list[int]], conv_out: int) -> None:
        super().__init__()
        self.layout = layout
        self.convs = nn.ModuleList(ConvEncoder(e["image"], conv_filters, conv_out) for e in layout if "image" in e)
        self.out_dim = sum(conv_out if "image" in e else e["size"] for e in layout)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        parts, start, k = [], 0, 0
        for entry in self.layout:
            x = obs[..., start : start + entry["size"]]
            start += entry["size"]
            if "image" not in entry:
                parts.append(x)
                continue
            c, h, w = entry["image"]
            lead = x.shape[:-1]  # [B] when sampling, [B, T] or [B·T] when training
            if entry["channels_last"]:
                x = x.reshape(-1, h, w, c).permute(0, 3, 1, 2)
            else:
                x = x.reshape(-1, c, h, w)
            if entry["scale"] != 1.0:
                x = x * entry["scale"]
            y = self.convs[k](x)
            parts.append(y.reshape(*lead, y.shape[-1]))
            k += 1
        return torch.cat(parts, dim=-1)
