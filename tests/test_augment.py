"""Tests for perception.augment (noisy depth for test sets and training)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader, Dataset

from contact_gym.noise import DepthNoise
from perception.augment import NoisyDepthDataset


class Frames(Dataset):
    def __init__(self, n: int = 6):
        rng = np.random.default_rng(0)
        self.depth = [
            torch.from_numpy(rng.uniform(0.8, 1.5, (1, 30, 40)).astype(np.float32))
            for _ in range(n)
        ]
        self.ref = torch.full((1, 30, 40), 0.9)

    def __len__(self) -> int:
        return len(self.depth)

    def __getitem__(self, i: int) -> dict:
        return {
            "depth": self.depth[i].clone(),
            "obj_ref": self.ref.clone(),
            "flow": torch.ones(2, 30, 40),
        }


def test_fixed_noise_per_item_for_test_sets():
    base = Frames()
    a = NoisyDepthDataset(base, DepthNoise("tof"), seed=3)
    b = NoisyDepthDataset(base, DepthNoise("tof"), seed=3)
    for i in range(len(base)):
        assert torch.equal(a[i]["depth"], a[i]["depth"])  # the same on every read
        assert torch.equal(a[i]["depth"], b[i]["depth"])
        assert not torch.equal(a[i]["depth"], base[i]["depth"])
        assert not torch.equal(a[i]["obj_ref"], base[i]["obj_ref"])
        assert torch.equal(a[i]["flow"], base[i]["flow"])  # flow untouched
    assert not torch.equal(a[0]["depth"], NoisyDepthDataset(base, DepthNoise("tof"), 4)[0]["depth"])
    # The draw of item i is np.random.default_rng([seed, i]) (what the README's tables used).
    want = DepthNoise("tof")(base[2]["depth"][0].numpy(), np.random.default_rng([3, 2]))
    assert np.array_equal(a[2]["depth"][0].numpy(), want)


def test_fresh_noise_differs_per_read_and_repeats_per_seed():
    base = Frames()
    a = NoisyDepthDataset(base, DepthNoise("tof"), seed=1, fresh=True)
    first, second = a[0]["depth"], a[0]["depth"]
    assert not torch.equal(first, second)
    b = NoisyDepthDataset(base, DepthNoise("tof"), seed=1, fresh=True)
    assert torch.equal(b[0]["depth"], first) and torch.equal(b[0]["depth"], second)


def test_prob_share_of_noised_items():
    base = Frames(200)
    ds = NoisyDepthDataset(base, DepthNoise("tof"), seed=0, prob=0.3, fresh=True)
    noised = sum(not torch.equal(ds[i]["depth"], base[i]["depth"]) for i in range(len(base)))
    assert 35 <= noised <= 85  # binomial(200, 0.3): mean 60, sd 6.5
    never = NoisyDepthDataset(base, DepthNoise("tof"), prob=0.0, fresh=True)
    assert all(torch.equal(never[i]["depth"], base[i]["depth"]) for i in range(10))


def test_dataloader_workers_draw_new_noise_every_epoch():
    base = Frames(4)
    ds = NoisyDepthDataset(base, DepthNoise("tof"), seed=0, fresh=True)
    loader = DataLoader(ds, batch_size=2, num_workers=2, generator=torch.Generator().manual_seed(0))
    first, second = ([b["depth"] for b in loader] for _ in range(2))
    assert len(first) == 2 and first[0].shape == (2, 1, 30, 40)
    assert not any(torch.equal(a, b) for a, b in zip(first, second, strict=True))
    again = DataLoader(ds, batch_size=2, num_workers=2, generator=torch.Generator().manual_seed(0))
    assert all(torch.equal(a, b["depth"]) for a, b in zip(first, again, strict=True))


def test_bad_arguments():
    with pytest.raises(ValueError, match="prob"):
        NoisyDepthDataset(Frames(), DepthNoise("tof"), prob=1.5)
    with pytest.raises(TypeError, match="callable"):
        NoisyDepthDataset(Frames(), "tof")
