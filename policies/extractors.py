"""Stable-Baselines3 features extractors for contact-aware Dict observations.

:class:`ContactFeaturesExtractor` routes every 2-D (or (C, H, W)) Box entry, such as
``contact_heatmap`` from :class:`contact_gym.wrappers.Im2ContactObservation`, through a
small CNN, and flattens all other Box entries (``proprio``, ``contact_points``, ``task``,
...) into an MLP; the two feature vectors are concatenated.

The CNN is most of a heatmap agent's training cost on a CPU. ``bf16=True`` (or
:func:`set_bf16` on a loaded policy) runs it under bfloat16 autocast: a minibatch 1.7-1.9x
faster on a CPU with AMX (``benchmarks/extractor_speed.py``); the weights, the MLP and the
features handed on stay float32.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

#: Keys never fed to the extractor (raw images are too big for a small CPU policy).
DEFAULT_EXCLUDE = ("depth", "rgb", "held_mask")


#: A 2-D entry is treated as an image when both sides are at least this long (so that a
#: (K, 6) table of contact points goes to the MLP, a 45 x 55 heatmap to the CNN).
MIN_MAP_SIDE = 8
#: A 3-D entry (C, H, W) is a multi-channel image when C is at most this: e.g. a heatmap
#: of the last C frames (``FrameStackObservation``).
MAX_MAP_CHANNELS = 16


def _is_map(space: gym.spaces.Box) -> bool:
    shape = space.shape
    if len(shape) == 3 and shape[0] <= MAX_MAP_CHANNELS:
        shape = shape[1:]
    return len(shape) == 2 and min(shape) >= MIN_MAP_SIDE


def _check_map_keys(
    observation_space: gym.spaces.Dict, map_keys: tuple[str, ...], exclude: tuple[str, ...]
) -> None:
    """Raise ``ValueError`` naming a key of ``map_keys`` that is absent, excluded, or not
    shaped (H, W) or (C, H, W)."""
    for key in map_keys:
        if key not in observation_space.spaces or key in exclude:
            raise ValueError(
                f"map_keys: {key!r} is not a used observation key "
                f"(keys: {sorted(observation_space.spaces)}, excluded: {exclude})"
            )
        if len(observation_space[key].shape) not in (2, 3):
            raise ValueError(
                f"map_keys: {key!r} has shape {observation_space[key].shape}, "
                "expected (H, W) or (C, H, W)"
            )


class ContactFeaturesExtractor(BaseFeaturesExtractor):
    """Small CNN on heatmaps + MLP on vectors.

    Parameters
    ----------
    observation_space:
        Dict of Box spaces.
    cnn_channels:
        Channels of the CNN's three conv layers.
    cnn_features:
        Size of the CNN output per map key.
    mlp_features:
        Size of the vector branch output.
    exclude:
        Keys to ignore.
    map_keys:
        The keys that go to the CNN, each (H, W) or (C, H, W); every other key goes to the
        MLP. None: judged from the shapes (2-D with both sides at least ``MIN_MAP_SIDE``, or
        such a map with up to ``MAX_MAP_CHANNELS`` leading channels). Name them when frames
        are stacked: 8 or more stacked frames of a vector look like an image by shape.
    bf16:
        Run the CNN under bfloat16 autocast (its weights stay float32; its output is cast
        back). Faster where the CPU has bfloat16 units (AMX, AVX-512 BF16), slower where it
        has none; a compute setting, not part of the network (:func:`set_bf16` switches it
        on a loaded policy).
    """

    def __init__(
        self,
        observation_space: gym.spaces.Dict,
        cnn_channels: tuple[int, int, int] = (16, 32, 32),
        cnn_features: int = 64,
        mlp_features: int = 128,
        exclude: tuple[str, ...] = DEFAULT_EXCLUDE,
        map_keys: tuple[str, ...] | None = None,
        bf16: bool = False,
    ):
        if map_keys is not None:
            _check_map_keys(observation_space, map_keys, exclude)
        maps, vec_keys = [], []
        for key, space in observation_space.spaces.items():
            if key in exclude:
                continue
            if not isinstance(space, gym.spaces.Box):
                raise TypeError(f"observation {key!r} is {type(space).__name__}, expected Box")
            is_map = _is_map(space) if map_keys is None else key in map_keys
            (maps if is_map else vec_keys).append(key)
        if not maps and not vec_keys:
            raise ValueError("no usable observation keys for ContactFeaturesExtractor")
        features_dim = cnn_features * len(maps) + (mlp_features if vec_keys else 0)
        super().__init__(observation_space, features_dim=features_dim)
        self.map_keys, self.vec_keys = maps, vec_keys
        self.bf16 = bool(bf16)

        self.cnns = nn.ModuleDict()
        for key in maps:
            shape = observation_space[key].shape
            in_ch = 1 if len(shape) == 2 else shape[0]
            c1, c2, c3 = cnn_channels
            cnn = nn.Sequential(
                nn.Conv2d(in_ch, c1, 5, stride=2, padding=2),
                nn.ReLU(),
                nn.Conv2d(c1, c2, 3, stride=2, padding=1),
                nn.ReLU(),
                nn.Conv2d(c2, c3, 3, stride=2, padding=1),
                nn.ReLU(),
                nn.AdaptiveAvgPool2d((3, 3)),
                nn.Flatten(),
                nn.Linear(c3 * 9, cnn_features),
                nn.ReLU(),
            )
            self.cnns[key] = cnn
        if vec_keys:
            vec_dim = int(sum(np.prod(observation_space[k].shape) for k in vec_keys))
            self.mlp = nn.Sequential(
                nn.Linear(vec_dim, mlp_features),
                nn.ReLU(),
                nn.Linear(mlp_features, mlp_features),
                nn.ReLU(),
            )

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        parts = []
        for key in self.map_keys:
            x = observations[key]
            if x.dim() == 3:
                x = x.unsqueeze(1)
            if self.bf16:
                with torch.autocast(x.device.type, dtype=torch.bfloat16):
                    features = self.cnns[key](x.float()).float()
            else:  # no autocast context to enter on every rollout step
                features = self.cnns[key](x.float())
            parts.append(features)
        if self.vec_keys:
            flat = [observations[k].float().flatten(start_dim=1) for k in self.vec_keys]
            parts.append(self.mlp(torch.cat(flat, dim=1)))
        return torch.cat(parts, dim=1)


def set_bf16(module: nn.Module, enabled: bool) -> int:
    """Switch bfloat16 autocast of the CNN (``ContactFeaturesExtractor.bf16``) on or off in
    every :class:`ContactFeaturesExtractor` inside ``module`` (e.g. an SB3 policy, whose
    actor and critic may hold one each). Returns how many were set."""
    extractors = [m for m in module.modules() if isinstance(m, ContactFeaturesExtractor)]
    for extractor in extractors:
        extractor.bf16 = bool(enabled)
    return len(extractors)
