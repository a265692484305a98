"""Periodic checkpoints of a PPO training, so that an interrupted run can go on from them.

A checkpoint is a folder ``<directory>/step_<timesteps>/`` holding the agent
(``model.zip``: the policy, its optimizer state and ``num_timesteps``), the observation
statistics it acts on (``vecnormalize.pkl``) and ``run.json`` (the timesteps done and
whatever record the caller passes, e.g. the training's settings, with the package version
that wrote it). It is written in a
hidden temporary folder and renamed into place when complete, so a checkpoint folder is
either whole or absent; after the rename the older checkpoints are deleted. An interrupted
write leaves only a hidden ``.tmp-*`` folder, which :func:`latest_checkpoint` ignores and the
next write removes.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecNormalize

import contact_gym
from perception.atomic import current_umask

#: The files of a checkpoint folder.
CHECKPOINT_FILES = ("model.zip", "vecnormalize.pkl", "run.json")
_STEP_FOLDER = re.compile(r"step_(\d+)")


@dataclass(frozen=True)
class Checkpoint:
    """A complete checkpoint folder.

    Attributes
    ----------
    path : Path
        The folder (``.../step_<timesteps>``).
    timesteps : int
        Env steps trained when it was written.
    record : dict
        Its ``run.json``.
    """

    path: Path
    timesteps: int
    record: dict[str, Any]


def write_checkpoint(
    model: Any, normalization: VecNormalize, directory: str | os.PathLike, record: dict
) -> Path:
    """Write ``model`` and ``normalization`` as ``directory/step_<model.num_timesteps>``
    (complete or absent, see the module's docstring) and delete the older checkpoints
    there. Returns the checkpoint's folder."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    for stale in directory.glob(".tmp-*"):  # an interrupted write's remains
        shutil.rmtree(stale, ignore_errors=True)
    steps = int(model.num_timesteps)
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-step_{steps}-", dir=directory))
    try:
        os.chmod(tmp, 0o777 & ~current_umask())  # what mkdir would give, not mkdtemp's 0o700
        model.save(tmp / "model.zip")
        normalization.save(str(tmp / "vecnormalize.pkl"))
        run = {**record, "timesteps_done": steps, "package_version": contact_gym.__version__}
        (tmp / "run.json").write_text(json.dumps(run, indent=1))
        final = directory / f"step_{steps}"
        if final.exists():
            shutil.rmtree(final)
        os.rename(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    for older in directory.iterdir():
        match = _STEP_FOLDER.fullmatch(older.name)
        if match and int(match.group(1)) != steps:
            shutil.rmtree(older, ignore_errors=True)
    return final


def latest_checkpoint(directory: str | os.PathLike) -> Checkpoint | None:
    """The checkpoint of ``directory`` with the most timesteps, or None if it holds none.

    Raises
    ------
    ValueError
        A checkpoint folder lacks one of its files or its ``run.json`` does not parse:
        something else than :func:`write_checkpoint` changed it.
    """
    directory = Path(directory)
    if not directory.is_dir():
        return None
    found = []
    for path in directory.iterdir():
        match = _STEP_FOLDER.fullmatch(path.name)
        if match and path.is_dir():
            found.append((int(match.group(1)), path))
    if not found:
        return None
    steps, path = max(found)
    missing = [name for name in CHECKPOINT_FILES if not (path / name).is_file()]
    if missing:
        raise ValueError(f"checkpoint {path} lacks {', '.join(missing)}: it was changed by hand")
    try:
        record = json.loads((path / "run.json").read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"checkpoint {path}: run.json does not parse ({err})") from err
    return Checkpoint(path, steps, record)


class PeriodicCheckpoint(BaseCallback):
    """An SB3 callback that writes a checkpoint (:func:`write_checkpoint`) every ``every``
    env steps, between rollouts (after PPO's update, so the saved weights are those the
    next rollout acts with), and at the end of training.

    Parameters
    ----------
    every : int
        Env steps (all envs together) between checkpoints, > 0.
    directory : path
        Where the checkpoints go.
    record : dict
        Written into each checkpoint's ``run.json``.
    """

    def __init__(self, every: int, directory: str | os.PathLike, record: dict):
        super().__init__()
        if every <= 0:
            raise ValueError(f"checkpoint interval must be > 0 env steps, got {every}")
        self.every, self.directory, self.record = int(every), Path(directory), dict(record)
        self.last: int | None = None
        self.written: list[int] = []

    def _on_training_start(self) -> None:
        # A resumed run counts from the steps it was resumed at, not from 0.
        self.last = int(self.model.num_timesteps)

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps - self.last >= self.every:
            self._write()

    def _on_training_end(self) -> None:
        # The end too, so that the latest checkpoint of a finished run is its final agent.
        if self.model.num_timesteps > self.last:
            self._write()

    def _write(self) -> None:
        normalization = self.model.get_env()
        if not isinstance(normalization, VecNormalize):
            raise TypeError("PeriodicCheckpoint needs the model's env to be a VecNormalize")
        write_checkpoint(self.model, normalization, self.directory, self.record)
        self.last = int(self.model.num_timesteps)
        self.written.append(self.last)

    def _on_step(self) -> bool:
        return True
