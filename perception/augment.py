"""Sensor noise on the depth inputs of a frame dataset: noisy test sets and training augmentation.

:class:`NoisyDepthDataset` applies a depth-noise model (e.g.
``contact_gym.noise.DepthNoise("tof")``: axial noise, edge dropout, holes, quantization,
range limits) to the ``depth`` and ``obj_ref`` images of every item. Two ways to draw:

* ``fresh=False`` (test sets): item ``i`` always gets the noise of
  ``np.random.default_rng([seed, i])``, the same for every model and run;
* ``fresh=True`` (training): every read draws new noise, from a stream seeded by ``seed``, the
  item, how many reads came before in this process and, in a DataLoader worker, the worker's
  torch seed, so a seeded run is repeatable and no two epochs see the same noise; ``prob`` is
  the share of items noised.

Works on full frames (:class:`perception.data.ContactFrameDataset`) and on cached crops
(:class:`perception.cache.CropCache`) alike. Optical flow is left as it is: stored flow was
computed from clean depth.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset, get_worker_info

__all__ = ["NOISY_KEYS", "NoisyDepthDataset"]

#: Item keys holding (1, H, W) depth images in metres.
NOISY_KEYS = ("depth", "obj_ref")


class NoisyDepthDataset(Dataset):
    """Wrap a frame dataset: apply ``noise(depth, rng)`` to ``depth`` and ``obj_ref`` per item.

    Parameters
    ----------
    base : Dataset
        Items with ``depth`` (and optionally ``obj_ref``) as (1, H, W) float tensors, metres.
    noise : callable
        ``noise(depth (H, W) float32, rng) -> (H, W)``, e.g. ``contact_gym.noise.DepthNoise``.
    seed : int
        Seed of the draws.
    prob : float
        Probability that an item is noised (in [0, 1]); 1 for test sets.
    fresh : bool
        New noise on every read (training) instead of fixed noise per item (test sets).
    """

    def __init__(
        self, base: Dataset, noise: Any, seed: int = 0, prob: float = 1.0, fresh: bool = False
    ) -> None:
        if not 0.0 <= prob <= 1.0:
            raise ValueError(f"NoisyDepthDataset: prob must be in [0, 1], got {prob}")
        if not callable(noise):
            raise TypeError(f"noise must be callable, got {type(noise).__name__}")
        self.base = base
        self.noise = noise
        self.seed = int(seed)
        self.prob = float(prob)
        self.fresh = bool(fresh)
        self._reads = 0

    def __len__(self) -> int:
        return len(self.base)

    def _rng(self, i: int) -> np.random.Generator:
        if not self.fresh:
            return np.random.default_rng([self.seed, i])
        # A DataLoader worker holds a copy whose read count restarts every epoch; its torch
        # seed (drawn anew for every pass over the loader) keeps the epochs apart.
        worker = get_worker_info()
        self._reads += 1
        return np.random.default_rng(
            [self.seed, i, self._reads, worker.seed % 2**63 + 1 if worker is not None else 0]
        )

    def __getitem__(self, i: int) -> dict[str, Any]:
        item = dict(self.base[i])
        rng = self._rng(int(i))
        if self.prob < 1.0 and rng.random() >= self.prob:
            return item
        for key in NOISY_KEYS:
            if key in item:
                d = item[key]
                noisy = self.noise(d[0].numpy().astype(np.float32, copy=False), rng)
                item[key] = torch.from_numpy(np.ascontiguousarray(noisy, np.float32))[None]
        return item
