"""Process-group helpers for data-parallel training under ``torchrun``.

``torchrun --nproc_per_node N -m perception.train ...`` starts N processes with the
environment variables ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR`` and
``MASTER_PORT``; :func:`init_distributed` reads them and joins the process group (``nccl``
when the processes train on CUDA, ``gloo`` on CPU). Launched without them it does nothing and
returns a single-process :class:`DistContext`, so the same code runs both ways.

The helpers below are collectives that are no-ops in a single process: :func:`barrier`,
:func:`broadcast_object`, :func:`all_reduce_sum`, :func:`broadcast_buffers`. The model is
wrapped by :func:`wrap_model` in a :class:`~torch.nn.parallel.DistributedDataParallel` whose
``forward_crop`` / ``config`` behave like those of :class:`~perception.model.Im2ContactNet`
(the training loop calls ``forward_crop``, which must go through DDP's ``forward`` for the
gradients to be averaged).
"""

from __future__ import annotations

import datetime
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist
from torch import nn

__all__ = [
    "DistContext",
    "all_reduce_sum",
    "barrier",
    "broadcast_buffers",
    "broadcast_object",
    "cleanup",
    "init_distributed",
    "launched",
    "unwrap",
    "wrap_model",
]


@dataclass(frozen=True)
class DistContext:
    """Where this process stands in a (possibly trivial) process group."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str | None = None
    device: torch.device = torch.device("cpu")
    #: this process created the process group (and :func:`cleanup` destroys it)
    owns_group: bool = False

    @property
    def enabled(self) -> bool:
        """A process group with more than one process is active."""
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Rank 0: the process that writes checkpoints, metrics and logs."""
        return self.rank == 0


def launched() -> bool:
    """True when started by ``torchrun`` (or anything setting ``RANK`` and ``WORLD_SIZE``)."""
    return "RANK" in os.environ and "WORLD_SIZE" in os.environ


def _resolve_device(device: torch.device | str | None, local_rank: int) -> torch.device:
    if device is None or str(device) == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    device = torch.device(device)
    if device.type == "cuda" and device.index is None:
        device = torch.device("cuda", local_rank % max(torch.cuda.device_count(), 1))
    return device


def init_distributed(
    device: torch.device | str | None = "cpu",
    backend: str | None = None,
    timeout_s: float = 1800.0,
) -> DistContext:
    """Join the ``torchrun`` process group (a no-op context when not launched distributed).

    Parameters
    ----------
    device : torch device, ``"auto"`` or None
        Where this process trains. ``"cuda"`` (or ``"auto"`` / None with CUDA available)
        becomes ``cuda:LOCAL_RANK``, and that GPU is made the current one.
    backend : str, optional
        ``"nccl"`` or ``"gloo"``; default: nccl for CUDA, gloo for CPU.
    timeout_s : float
        Collective timeout (rank 0 evaluates while the others wait in a broadcast, so this
        must exceed an evaluation pass).
    """
    if dist.is_available() and dist.is_initialized():  # e.g. a second train() in one run
        rank, world = dist.get_rank(), dist.get_world_size()
        local = int(os.environ.get("LOCAL_RANK", rank))
        dev = _resolve_device(device, local)
        return DistContext(rank, world, local, dist.get_backend(), dev, owns_group=False)
    if not launched():
        auto = device is None or str(device) == "auto"
        return DistContext(device=_resolve_device(None, 0) if auto else torch.device(device))
    rank = int(os.environ["RANK"])
    world = int(os.environ["WORLD_SIZE"])
    local = int(os.environ.get("LOCAL_RANK", rank))
    dev = _resolve_device(device, local)
    if backend is None:
        backend = "nccl" if dev.type == "cuda" else "gloo"
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    kwargs: dict[str, Any] = {"timeout": datetime.timedelta(seconds=timeout_s)}
    if backend == "nccl":
        kwargs["device_id"] = dev  # binds the communicator to this GPU (no guessing)
    dist.init_process_group(backend=backend, rank=rank, world_size=world, **kwargs)
    return DistContext(rank, world, local, backend, dev, owns_group=True)


def cleanup(ctx: DistContext) -> None:
    """Destroy the process group if ``ctx`` created it."""
    if ctx.owns_group and dist.is_initialized():
        dist.destroy_process_group()


def _active() -> bool:
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def barrier(ctx: DistContext | None = None) -> None:
    if _active():
        if ctx is not None and ctx.backend == "nccl":
            dist.barrier(device_ids=[ctx.device.index])
        else:
            dist.barrier()


def broadcast_object(obj: Any, src: int = 0) -> Any:
    """``obj`` of rank ``src`` on every rank (picklable objects)."""
    if not _active():
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=src)
    return box[0]


def all_reduce_sum(values: Sequence[float], device: torch.device | str = "cpu") -> list[float]:
    """Element-wise sum of ``values`` over all ranks (float64)."""
    if not _active():
        return [float(v) for v in values]
    t = torch.tensor([float(v) for v in values], dtype=torch.float64, device=device)
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return [float(v) for v in t.cpu()]


def broadcast_buffers(module: nn.Module, src: int = 0) -> None:
    """Copy ``module``'s buffers (BatchNorm running statistics) from rank ``src`` to all.

    DDP broadcasts rank 0's buffers before every forward, so after the last step every rank
    has updated them with its own batch; this makes the state dicts equal again.
    """
    if not _active():
        return
    for b in unwrap(module).buffers():
        dist.broadcast(b.data, src=src)


class _CropForward(nn.Module):
    """``forward`` = the network's ``forward_crop`` (what DDP's forward calls)."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, depth, ee_uv=None, flow=None, obj_ref=None, windows=None):
        return self.net.forward_crop(
            depth, ee_uv=ee_uv, flow=flow, obj_ref=obj_ref, windows=windows
        )


class DDPNet(nn.parallel.DistributedDataParallel):
    """DDP over an :class:`~perception.model.Im2ContactNet` that the training loop can use
    like the network itself (``config``, ``forward_crop``)."""

    @property
    def net(self) -> nn.Module:
        return self.module.net

    @property
    def config(self):
        return self.module.net.config

    def forward_crop(self, depth, ee_uv=None, flow=None, obj_ref=None, windows=None):
        return self(depth, ee_uv=ee_uv, flow=flow, obj_ref=obj_ref, windows=windows)


def wrap_model(net: nn.Module, ctx: DistContext) -> nn.Module:
    """``net`` itself in a single process, else a :class:`DDPNet` around it."""
    if not ctx.enabled:
        return net
    ids = [ctx.device.index] if ctx.device.type == "cuda" else None
    return DDPNet(_CropForward(net), device_ids=ids, output_device=ids[0] if ids else None)


def unwrap(model: nn.Module) -> nn.Module:
    """The network inside a :func:`wrap_model` result (or the model itself)."""
    return model.net if isinstance(model, DDPNet) else model
