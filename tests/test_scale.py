"""Scaling up: Ray data generation, DDP training under torchrun, vectorized envs.

Small images and few frames throughout: these tests check equivalence and plumbing, not
speed (see benchmarks/vec_env_speed.py and docs/scaling.md for throughput).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import contact_gym  # noqa: F401  (registers the envs)
from perception.data import GenerationConfig, plan_chunks, sha256_file
from perception.generate import WorkerError, main, run_generation

REPO = Path(__file__).resolve().parents[1]
ENV_IDS = ("ContactPanda-v0", "BookInsertion-v0", "ToolPush-v0", "ToolPoke-v0")
SMALL = {"width": 80, "height": 60}


def _shas(root: Path) -> dict[str, str]:
    return {p.name: sha256_file(p) for p in sorted(root.glob("shard-*.h5"))}


def _manifest(root: Path) -> dict:
    return json.loads((root / "manifest.json").read_text())


RAY_ARGS = [
    "--episodes", "2",
    "--frames-per-episode", "3",
    "--width", "80",
    "--height", "60",
    "--episodes-per-shard", "1",
    "--no-progress",
]  # fmt: skip
RAY_CFG = GenerationConfig(
    episodes=2, frames_per_episode=3, width=80, height=60, episodes_per_shard=1
)


# ------------------------------------------------------------------------------------ DDP
def test_torchrun_ddp_two_cpu_processes(tmp_path: Path) -> None:
    from perception.checkpoint import load_checkpoint
    from perception.train import TrainConfig, _load_datasets, evaluate

    data = tmp_path / "data"
    # 160x120: the smallest of the usual sizes that the 90x110 crop of im2contact fits in
    gen = ["--episodes", "2", "--frames-per-episode", "4", "--width", "160", "--height", "120"]
    assert main([*gen, "--out", str(data), "--no-progress"]) == 0
    out, dump = tmp_path / "run", tmp_path / "dump"
    env = {
        **os.environ,
        "OMP_NUM_THREADS": "1",
        "OMP_WAIT_POLICY": "PASSIVE",
        "LP_NUM_THREADS": "1",
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
    }
    cmd = [
        sys.executable, "-m", "torch.distributed.run",
        "--standalone", "--nproc_per_node", "2",
        "-m", "perception.train",
        "--data", str(data),
        "--model", "im2contact",
        "--base-channels", "4",
        "--epochs", "2",
        "--batch-size", "1",
        "--patience", "0",
        "--threads", "1",
        "--device", "cpu",
        "--out-dir", str(out),
        "--dump-weights", str(dump),
        "--no-progress",
    ]  # fmt: skip
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    ranks = [ln for ln in proc.stderr.splitlines() if ln.startswith("[rank")]  # child errors
    assert proc.returncode == 0, "\n".join(ranks[-40:]) + proc.stdout[-2000:]

    w0 = torch.load(dump / "rank0.pt", weights_only=True)
    w1 = torch.load(dump / "rank1.pt", weights_only=True)
    assert w0.keys() == w1.keys() and any("running_mean" in k for k in w0)
    for k in w0:  # parameters and BatchNorm buffers
        assert torch.equal(w0[k], w1[k]), k
    assert sorted(p.name for p in out.glob("*.pt")) == ["best.pt", "last.pt"]  # rank 0 only
    assert len(list((out / "tb").glob("events.out.tfevents.*"))) == 1
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["world_size"] == 2 and metrics["epochs_run"] == 2
    assert metrics["train_frames"] == 4 and metrics["val_frames"] == 4
    # 4 training frames, 2 per rank, batch 1: 2 steps per rank and epoch
    assert len(metrics["history"]) == 2 and all(
        np.isfinite(h["train_loss"]) for h in metrics["history"]
    )

    # rank 0's validation metrics are those of a single process with the same weights
    ckpt = load_checkpoint(out / "best.pt")
    net = ckpt.build_model()
    _, val_set, _ = _load_datasets(TrainConfig(data=str(data)), "im2contact")
    val = evaluate(net, ckpt.normalization, val_set, batch_size=2)
    best = metrics["best"]
    for key in ("tp", "fp", "fn", "frames", "precision", "recall", "f1"):
        assert val[key] == best[key], key
    assert val["loss"] == pytest.approx(best["loss"], rel=1e-4)


# ---------------------------------------------------------------------------- vector envs
def _flat(obs) -> dict[str, np.ndarray]:
    if isinstance(obs, dict):
        return {k: np.asarray(v) for k, v in obs.items()}
    return {"obs": np.asarray(obs)}


def _rollout(venv, seeds, actions) -> list[dict[str, np.ndarray]]:
    obs, _ = venv.reset(seed=seeds)
    out = [_flat(obs)]
    for a in actions:
        obs, *_ = venv.step(a)
        out.append(_flat(obs))
    return out


def _same(a: list[dict], b: list[dict]) -> bool:
    return all(
        x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x)
        for x, y in zip(a, b, strict=True)
    )


def check_async_vector_env(env_id: str) -> None:
    """Seeding of ``gym.make_vec(..., vectorization_mode="async")`` (forked sub-envs)."""
    venv = gym.make_vec(env_id, num_envs=2, vectorization_mode="async", **SMALL)
    try:
        space = venv.action_space
        space.seed(0)
        actions = [space.sample() for _ in range(3)]
        first = _rollout(venv, [11, 12], actions)
        again = _rollout(venv, [11, 12], actions)  # same seeds: same observations
        assert _same(first, again)
        swapped = _rollout(venv, [12, 11], actions[:0])  # env i is seeded with seeds[i]
        for k in first[0]:
            assert np.array_equal(swapped[0][k][0], first[0][k][1])
        ints = _rollout(venv, 11, actions[:0])  # seed=s: env i gets s + i
        assert _same(ints, first[:1])
    finally:
        venv.close()
    depth = first[0]["depth"] if "depth" in first[0] else next(iter(first[0].values()))
    assert depth.shape[0] == 2 and not np.array_equal(depth[0], depth[1])  # the envs differ
    assert all(np.isfinite(v).all() for o in first for v in o.values() if v.dtype.kind == "f")


def check_sb3_subproc_vec_env(start_method: str) -> None:
    """``make_vec_env`` + ``SubprocVecEnv``: deterministic per-env seeding."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    venv = make_vec_env(
        # "module:id" imports contact_gym (which registers the ids) in spawned workers
        "contact_gym:ContactPanda-v0",
        n_envs=2,
        seed=5,
        vec_env_cls=SubprocVecEnv,
        vec_env_kwargs={"start_method": start_method},
        env_kwargs=SMALL,
    )
    try:
        venv.action_space.seed(0)
        actions = [np.stack([venv.action_space.sample() for _ in range(2)]) for _ in range(3)]

        def rollout() -> list[dict[str, np.ndarray]]:
            venv.seed(5)  # applied at the next reset: env i gets 5 + i
            out = [_flat(venv.reset())]
            for a in actions:
                obs, _, _, _ = venv.step(a)
                out.append(_flat(obs))
            return out

        first, again = rollout(), rollout()
    finally:
        venv.close()
    assert _same(first, again)
    assert not np.array_equal(first[0]["depth"][0], first[0]["depth"][1])


def _in_fresh_process(call: str) -> None:
    """Run ``call`` (a check above) in a new interpreter.

    Forked env workers hang if the parent process has ever rendered (the EGL / Mesa state of
    a closed env is still inherited); the pytest process has (other tests generate data
    in-process), a training script that builds its vector env first has not.
    """
    code = (
        "import importlib.util\n"
        f"spec = importlib.util.spec_from_file_location('scale_checks', {str(Path(__file__))!r})\n"
        "m = importlib.util.module_from_spec(spec)\n"
        "spec.loader.exec_module(m)\n"
        f"m.{call}\n"
        "print('CHECK-OK')\n"
    )
    env = {**os.environ, "LP_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0 and "CHECK-OK" in proc.stdout, proc.stderr[-4000:]


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_async_vector_env_seeding(env_id: str) -> None:
    _in_fresh_process(f"check_async_vector_env({env_id!r})")


@pytest.mark.parametrize("start_method", ["spawn", "fork"])
def test_sb3_subproc_vec_env(start_method: str) -> None:
    if start_method == "spawn":  # spawned workers are fresh interpreters anyway
        check_sb3_subproc_vec_env(start_method)
    else:
        _in_fresh_process(f"check_sb3_subproc_vec_env({start_method!r})")


# ------------------------------------------------------------------------------------ Ray
# Last in the file, and Ray shut down after the class: no forking of vector-env workers from a
# process that runs Ray's threads.
@pytest.fixture(scope="class")
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.mark.xdist_group("ray")  # one local Ray instance, on one worker under `pytest -n N`
class TestRayBackend:
    def test_matches_local_backend(self, local_ray, tmp_path: Path) -> None:
        from perception.ray_backend import RayBackend

        local, viaray = tmp_path / "local", tmp_path / "ray"
        assert main([*RAY_ARGS, "--out", str(local), "--workers", "1"]) == 0
        assert main([*RAY_ARGS, "--out", str(viaray), "--backend", "ray"]) == 0  # the CLI path
        assert _shas(local) == _shas(viaray) and len(_shas(local)) == 2
        m_local, m_ray = _manifest(local), _manifest(viaray)
        for key in ("shards", "episodes", "config", "complete", "format_version"):
            assert m_local[key] == m_ray[key], key
        assert m_ray["complete"] is True

        # resumption is the local backend's: nothing to do, then only the missing chunk
        kept = (viaray / "shard-00000.h5").stat().st_mtime_ns
        again = run_generation(RAY_CFG, viaray, backend=RayBackend(), progress=False, log=print)
        assert (again.shards_written, again.shards_kept) == (0, 2)
        (viaray / "shard-00001.h5").unlink()
        redo = run_generation(RAY_CFG, viaray, backend=RayBackend(), progress=False, log=print)
        assert (redo.shards_written, redo.shards_kept, redo.frames) == (1, 1, 3)
        assert (viaray / "shard-00000.h5").stat().st_mtime_ns == kept
        assert _shas(viaray) == _shas(local) and _manifest(viaray)["shards"] == m_local["shards"]

        # without shared storage: the shards come back through the object store
        shipped = tmp_path / "shipped"
        backend = RayBackend(transfer="object_store")
        summary = run_generation(RAY_CFG, shipped, backend=backend, progress=False)
        assert summary.frames == 6 and summary.workers == 2 and sum(backend.hosts.values()) == 2
        assert summary.startup_seconds > 0  # per-frame progress reached the driver
        assert _shas(shipped) == _shas(local)
        assert _manifest(shipped)["shards"] == m_local["shards"]
        assert not list(shipped.glob(".shard-*"))

    def test_reports_task_errors_and_unshared_output(self, local_ray, tmp_path: Path):
        from perception.data import ShardRecord
        from perception.ray_backend import RayBackend

        bad = [(0, [0, 1])]  # not a chunk of RAY_CFG: generate_chunk raises ValueError
        with pytest.raises(WorkerError, match="chunk 0"):
            RayBackend().run(RAY_CFG, bad, str(tmp_path), lambda n: None, lambda rec: None)
        rec = ShardRecord("shard-00000.h5", 0, [0], [0], [0], [3], [False], "x", 10, 0, 0)
        with pytest.raises(WorkerError, match="shared by all nodes"):
            RayBackend._check_visible(str(tmp_path), rec, "other-node", WorkerError)
        assert plan_chunks(RAY_CFG) == [(0, [0]), (1, [1])]
