"""In-memory end-effector crops of a contact dataset, for training crop models fast.

A crop model (``ModelConfig.crop``) only ever reads the ``crop_size`` window around the
end-effector pixel of each frame, plus one object-reference crop per episode. Reading a frame
from the HDF5 shards (decompressing full-frame depth and flow, blurring a full-frame target)
costs ~8-10 ms here, about as much as a bf16 training step per frame, and it is repeated
every epoch. :class:`CropCache` reads every frame once, keeps only the crops, exactly as the
model would cut them (:func:`perception.model.crop_windows`), and serves them from RAM:

* ``depth`` uint16 mm (the stored precision), ``flow`` float16 (the stored precision),
  ``target`` float16 and the object-reference crop (uint16 mm, once per episode);
* about 80 kB a frame for 90 x 110 crops, i.e. ~3 GB for 40,000 frames.

Items carry ``window`` ``(top, left)``; :func:`perception.checkpoint.model_inputs` passes it
on, and :meth:`perception.model.Im2ContactNet.forward_crop` then skips its own cropping. The
full-frame ``gt_uv`` / ``gt_count`` of the metrics are kept as they are.
"""

from __future__ import annotations

import torch
from torch.utils.data import DataLoader, Dataset
from tqdm.auto import tqdm

from perception.checkpoint import crop_obj_ref
from perception.model import ModelConfig, crop_windows, gather_crops

__all__ = ["CropCache", "bytes_per_frame"]

_KEEP = ("ee_uv", "gt_uv", "gt_count", "gt_visible", "episode", "frame")


class CropCache(Dataset):
    """All frames of ``dataset`` cut to the crop windows of ``config``, held in memory.

    Parameters
    ----------
    dataset : Dataset
        Items as from :class:`perception.data.ContactFrameDataset` (full frames), or a
        ``Subset`` of one.
    config : ModelConfig
        A crop model's config (``crop=True``): gives ``crop_size``, ``obj_ref_size`` and
        which inputs (flow, object reference) to keep.
    batch_size, num_workers : int
        How the frames are read once (DataLoader workers decompress in parallel).
    progress : bool
        tqdm bar while reading.

    Raises
    ------
    ValueError
        ``config.crop`` is False, or ``dataset`` is empty.
    """

    def __init__(
        self,
        dataset: Dataset,
        config: ModelConfig,
        *,
        batch_size: int = 32,
        num_workers: int = 0,
        progress: bool = True,
    ) -> None:
        if not config.crop:
            raise ValueError(f"CropCache needs a crop model; {config.name!r} reads full frames")
        n = len(dataset)
        if n == 0:
            raise ValueError("CropCache: the dataset is empty")
        self.config = config
        h, w = config.crop_size
        self.depth_mm = torch.empty((n, 1, h, w), dtype=torch.int16)  # uint16 bits
        self.target = torch.empty((n, 1, h, w), dtype=torch.float16)
        self.window = torch.empty((n, 2), dtype=torch.int64)
        self.flow = torch.empty((n, 2, h, w), dtype=torch.float16) if config.flow else None
        self.obj_ref_index = torch.empty(n, dtype=torch.int64) if config.obj_ref else None
        obj_refs: list[torch.Tensor] = []
        # Keyed by (source, episode): mixed datasets (perception.train.SourceTagged) share ids.
        obj_ref_of_episode: dict[tuple[int, int], int] = {}
        self.meta: dict[str, torch.Tensor] = {}

        loader = DataLoader(
            dataset,
            batch_size=batch_size,
            shuffle=False,
            num_workers=num_workers,
            persistent_workers=False,
        )
        i = 0
        for batch in tqdm(loader, desc="caching crops", disable=not progress, leave=False):
            b = int(batch["depth"].shape[0])
            win = crop_windows(batch["ee_uv"], config.image_size, config.crop_size)
            sl = slice(i, i + b)
            self.window[sl] = win
            mm = torch.round(gather_crops(batch["depth"], win, config.crop_size) * 1000.0)
            self.depth_mm[sl] = mm.clamp(0, 65535).to(torch.int32).to(torch.int16)
            self.target[sl] = gather_crops(batch["target"], win, config.crop_size).half()
            if self.flow is not None:
                self.flow[sl] = gather_crops(batch["flow"], win, config.crop_size).half()
            if self.obj_ref_index is not None:
                for j in range(b):
                    src = int(batch["source"][j]) if "source" in batch else 0
                    ep = (src, int(batch["episode"][j]))
                    if ep not in obj_ref_of_episode:
                        ref = crop_obj_ref(
                            batch["obj_ref"][j : j + 1], batch["obj_ref_ee_uv"][j : j + 1], config
                        )
                        mm_ref = torch.round(ref[0] * 1000.0).clamp(0, 65535).to(torch.int32)
                        obj_ref_of_episode[ep] = len(obj_refs)
                        obj_refs.append(mm_ref.to(torch.int16))
                    self.obj_ref_index[i + j] = obj_ref_of_episode[ep]
            for key in _KEEP:
                if key in batch:
                    if key not in self.meta:
                        self.meta[key] = torch.empty(
                            (n, *batch[key].shape[1:]), dtype=batch[key].dtype
                        )
                    self.meta[key][sl] = batch[key]
            i += b
        assert i == n
        self.obj_refs = torch.stack(obj_refs) if obj_refs else None

    def __len__(self) -> int:
        return int(self.window.shape[0])

    @staticmethod
    def _metres(mm: torch.Tensor) -> torch.Tensor:
        return (mm.to(torch.int32) & 0xFFFF).to(torch.float32) * 1e-3

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        i = int(index)
        item = {
            "depth": self._metres(self.depth_mm[i]),
            "target": self.target[i].float(),
            "window": self.window[i],
        }
        if self.flow is not None:
            item["flow"] = self.flow[i].float()
        if self.obj_ref_index is not None:
            assert self.obj_refs is not None
            item["obj_ref"] = self._metres(self.obj_refs[int(self.obj_ref_index[i])])
        for key, values in self.meta.items():
            item[key] = values[i]
        return item

    @property
    def nbytes(self) -> int:
        """Memory held by the cache, bytes."""
        tensors = [self.depth_mm, self.target, self.window, *self.meta.values()]
        tensors += [t for t in (self.flow, self.obj_ref_index, self.obj_refs) if t is not None]
        return int(sum(t.numel() * t.element_size() for t in tensors))


def bytes_per_frame(config: ModelConfig) -> int:
    """Approximate memory a :class:`CropCache` holds per frame for ``config``, bytes."""
    h, w = config.crop_size
    per_pixel = 2 + 2 + (4 if config.flow else 0)  # depth mm, target f16, flow 2 x f16
    return h * w * per_pixel + 8 * 2 + 32 * 2 * 4 + 64  # + window, gt pixels, the rest
