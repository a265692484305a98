"""Tests of perception.data / perception.generate: shards, manifest, resume, dataset."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import hdf5plugin
import numpy as np
import pytest
import torch

from contact_gym.contacts import PARTNER_KINDS
from perception.data import (
    MAX_GT,
    ConfigMismatchError,
    ContactFrameDataset,
    CorruptDataError,
    GenerationConfig,
    Manifest,
    episode_seed,
    generate_chunk,
    plan_chunks,
    sha256_file,
    split_episodes,
    verify_dataset,
)
from perception.generate import main, run_generation

W, H = 160, 120
EPISODES, FRAMES, PER_SHARD = 3, 4, 2
ARGS = [
    "--episodes", str(EPISODES),
    "--frames-per-episode", str(FRAMES),
    "--width", str(W),
    "--height", str(H),
    "--episodes-per-shard", str(PER_SHARD),
    "--no-progress",
]  # fmt: skip
CFG = GenerationConfig(
    episodes=EPISODES, frames_per_episode=FRAMES, width=W, height=H, episodes_per_shard=PER_SHARD
)
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("gen") / "data"
    assert main([*ARGS, "--out", str(out), "--workers", "1"]) == 0
    return out


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def _shard_shas(root: Path) -> dict[str, str]:
    return {p.name: sha256_file(p) for p in sorted(root.glob("shard-*.h5"))}


def _arrays(root: Path) -> dict[str, np.ndarray]:
    """Every dataset and attribute of every shard, keyed by shard/path."""
    out = {}
    for p in sorted(root.glob("shard-*.h5")):
        with h5py.File(p, "r") as f:

            def visit(name, obj, p=p):
                if isinstance(obj, h5py.Dataset):
                    out[f"{p.name}/{name}"] = obj[()]
                for k, v in obj.attrs.items():
                    out[f"{p.name}/{name}@{k}"] = np.asarray(v)

            f.visititems(visit)
    return out


def _assert_same_arrays(a: Path, b: Path) -> None:
    xa, xb = _arrays(a), _arrays(b)
    assert xa.keys() == xb.keys()
    for k in xa:
        assert np.array_equal(xa[k], xb[k]), k


def _filters(ds: h5py.Dataset) -> list[int]:
    """HDF5 filter ids of a dataset, in pipeline order."""
    dcpl = ds.id.get_create_plist()
    return [dcpl.get_filter(i)[0] for i in range(dcpl.get_nfilters())]


def _tmp_files(root: Path) -> list[str]:
    return [p.name for p in root.iterdir() if p.name.endswith(".tmp")]


def test_layout_and_manifest(dataset_dir: Path) -> None:
    assert sorted(p.name for p in dataset_dir.glob("shard-*.h5")) == [
        "shard-00000.h5",
        "shard-00001.h5",
    ]
    assert _tmp_files(dataset_dir) == []
    m = json.loads((dataset_dir / "manifest.json").read_text())
    assert m["format_version"] == 1 and m["complete"] is True
    c = m["config"]
    assert (c["width"], c["height"], c["frames_per_episode"], c["episodes"]) == (W, H, FRAMES, 3)
    assert c["flow"] == "dis_depth" and c["rgb"] is False and c["seed"] == 0
    assert {"contact_gym", "mujoco", "numpy", "h5py", "python"} <= set(m["versions"])
    assert m["shards"]["shard-00000.h5"]["episodes"] == [0, 1]
    assert m["shards"]["shard-00001.h5"]["episodes"] == [2]
    for name, entry in m["shards"].items():
        assert entry["sha256"] == sha256_file(dataset_dir / name)
        assert entry["frames"] == FRAMES * len(entry["episodes"])
    assert sorted(m["episodes"]) == ["0", "1", "2"]
    for eid, e in m["episodes"].items():
        assert e["seed"] == episode_seed(0, int(eid)) and e["frames"] == FRAMES
    assert m["episodes"]["2"]["shard"] == "shard-00001.h5"

    with h5py.File(dataset_dir / "shard-00000.h5", "r") as f:
        assert f.attrs["format_version"] == 1 and "contact_gym_version" in f.attrs
        g = f["episodes/000001"]
        assert g["depth"].shape == (FRAMES, H, W) and g["depth"].dtype == np.uint16
        assert g["depth"].chunks == (1, H, W) and _filters(g["depth"]) == [hdf5plugin.ZSTD_ID]
        assert g["flow"].shape == (FRAMES, H, W, 2) and g["flow"].dtype == np.float16
        assert g["flow"].chunks == (1, H, W, 2) and _filters(g["flow"]) == [hdf5plugin.ZSTD_ID]
        assert "rgb" not in g
        assert g["ee_uv"].shape == (FRAMES, 2) and g["proprio"].shape == (FRAMES, 21)
        assert g["obj_ref"].shape == (H, W) and g["obj_ref"].dtype == np.uint16
        assert g["obj_ref"].attrs["obj_ref_ee_uv"].shape == (2,)
        off = g["contact_offsets"][()]
        assert off.shape == (FRAMES + 1,) and off[0] == 0 and np.all(np.diff(off) >= 0)
        n = off[-1]
        for name, shape, dtype in [
            ("contact_uv", (n, 2), np.float32),
            ("contact_pos", (n, 3), np.float32),
            ("contact_depth", (n,), np.float32),
            ("contact_visible", (n,), bool),
            ("contact_in_image", (n,), bool),
            ("contact_force", (n,), np.float32),
            ("contact_partner_kind", (n,), np.uint8),
        ]:
            assert g[name].shape == shape and g[name].dtype == dtype, name
        assert np.all(g["contact_partner_kind"][()] < len(PARTNER_KINDS))
        assert not np.any(g["contact_visible"][()] & ~g["contact_in_image"][()])
        assert g.attrs["seed"] == episode_seed(0, 1) and g.attrs["num_frames"] == FRAMES
        assert g.attrs["K"].shape == (3, 3) and g.attrs["T_cam_world"].shape == (4, 4)
        assert not g.attrs["diverged"]
        assert "shape" in json.loads(g.attrs["held_object"])
        depth = g["depth"][()]
        ref = g["obj_ref"][()]
        # Depth is mm with returns for the table/robot; the object reference hides the
        # environment, so it has far fewer returns, but sees the robot.
        assert 200 < np.median(depth[depth > 0]) < 3000
        assert 0 < np.count_nonzero(ref) < 0.5 * np.count_nonzero(depth[0])
        # the flow is DIS flow from the previous frame: not all zero while the arm moves;
        # stored rounded to 1/64 px
        flow = g["flow"][()].astype(np.float32)
        assert np.abs(flow).max() > 0 and np.array_equal(flow * 64, np.rint(flow * 64))


def test_dataset_items(dataset_dir: Path) -> None:
    ds = ContactFrameDataset(dataset_dir)
    assert len(ds) == EPISODES * FRAMES
    item = ds[5]
    assert (int(item["episode"]), int(item["frame"])) == (1, 1)
    expect = {
        "depth": ((1, H, W), torch.float32),
        "flow": ((2, H, W), torch.float32),
        "obj_ref": ((1, H, W), torch.float32),
        "obj_ref_ee_uv": ((2,), torch.float32),
        "ee_uv": ((2,), torch.float32),
        "target": ((1, H, W), torch.float32),
        "gt_uv": ((MAX_GT, 2), torch.float32),
        "gt_visible": ((MAX_GT,), torch.bool),
        "gt_count": ((), torch.int64),
        "episode": ((), torch.int64),
        "frame": ((), torch.int64),
    }
    for k, (shape, dtype) in expect.items():
        assert tuple(item[k].shape) == shape and item[k].dtype == dtype, k
    with h5py.File(dataset_dir / "shard-00000.h5", "r") as f:
        g = f["episodes/000001"]
        np.testing.assert_allclose(item["depth"][0].numpy(), g["depth"][1] / 1000.0, rtol=1e-6)
        np.testing.assert_allclose(
            item["flow"].numpy(), g["flow"][1].astype(np.float32).transpose(2, 0, 1)
        )
        np.testing.assert_array_equal(item["ee_uv"].numpy(), g["ee_uv"][1])
    assert ds[-1]["frame"] == FRAMES - 1 and ds[-1]["episode"] == 2
    with pytest.raises(IndexError):
        ds[len(ds)]

    sub = ContactFrameDataset(dataset_dir, episodes=[2], load_flow=False, load_obj_ref=False)
    assert len(sub) == FRAMES and "flow" not in sub[0] and "obj_ref" not in sub[0]
    assert int(sub[0]["episode"]) == 2
    with pytest.raises(KeyError):
        ContactFrameDataset(dataset_dir, episodes=[7])

    # default collate; two DataLoader workers each open the files themselves
    loader = torch.utils.data.DataLoader(ds, batch_size=4, num_workers=2)
    batches = list(loader)
    assert len(batches) == 3
    assert batches[0]["depth"].shape == (4, 1, H, W) and batches[0]["gt_uv"].shape == (4, MAX_GT, 2)
    frames = torch.cat([b["episode"] * 100 + b["frame"] for b in batches]).tolist()
    assert frames == [e * 100 + t for e in range(EPISODES) for t in range(FRAMES)]


def _replace(g: h5py.Group, name: str, data) -> None:
    del g[name]
    g.create_dataset(name, data=data)


def test_target_heatmap_peaks_at_contacts(dataset_dir: Path, tmp_path: Path) -> None:
    root = _copy(dataset_dir, tmp_path / "d")
    # Frame 1 of episode 0 gets: two contacts on pixel (40, 31) (one visible), one occluded
    # contact at (100, 80), one behind the image border; the other frames none.
    uv = np.array([[40.2, 30.7], [39.6, 31.4], [100.0, 80.0], [500.0, -20.0]], np.float32)
    with h5py.File(root / "shard-00000.h5", "r+") as f:
        g = f["episodes/000000"]
        _replace(g, "contact_offsets", np.array([0, 0, 4, 4, 4], np.int64))
        _replace(g, "contact_uv", uv)
        _replace(g, "contact_pos", np.zeros((4, 3), np.float32))
        _replace(g, "contact_depth", np.ones(4, np.float32))
        _replace(g, "contact_visible", np.array([True, False, False, False]))
        _replace(g, "contact_in_image", np.array([True, True, True, False]))
        _replace(g, "contact_force", np.ones(4, np.float32))
        _replace(g, "contact_partner_kind", np.zeros(4, np.uint8))
    with pytest.raises(CorruptDataError, match="shard-00000.h5"):
        verify_dataset(root)  # the modified file no longer matches its checksum

    ds = ContactFrameDataset(root, verify=False, heatmap_sigma=2.0)
    item = ds[1]
    target = item["target"][0].numpy()
    assert target[31, 40] == pytest.approx(1.0) and target[80, 100] == pytest.approx(1.0)
    assert target.max() == pytest.approx(1.0)
    assert target[31, 40] > target[31, 42] > target[31, 45] > 0 and target[60, 70] == 0
    assert int(item["gt_count"]) == 2
    np.testing.assert_array_equal(item["gt_uv"][:2].numpy(), [[40, 31], [100, 80]])
    assert item["gt_uv"][2:].abs().sum() == 0
    assert item["gt_visible"][:2].tolist() == [True, False]
    assert float(ds[0]["target"].max()) == 0 and int(ds[0]["gt_count"]) == 0

    vis_only = ContactFrameDataset(root, verify=False, include_occluded=False)[1]
    assert int(vis_only["gt_count"]) == 1 and vis_only["target"][0, 80, 100] == 0
    sharp = ContactFrameDataset(root, verify=False, heatmap_sigma=0.0)[1]["target"][0]
    assert int(sharp.sum()) == 2 and sharp[31, 40] == 1


def test_real_contacts_match_targets(dataset_dir: Path) -> None:
    ds = ContactFrameDataset(dataset_dir)
    m = Manifest.load(dataset_dir)
    frames_with_contact = 0
    for i in range(len(ds)):
        item = ds[i]
        e, t = int(item["episode"]), int(item["frame"])
        with h5py.File(dataset_dir / m.episodes[e]["shard"], "r") as f:
            g = f[f"episodes/{e:06d}"]
            off = g["contact_offsets"][()]
            sl = slice(off[t], off[t + 1])
            uv = g["contact_uv"][sl][g["contact_in_image"][sl]]
        n = int(item["gt_count"])
        pix = {(int(np.rint(u)), int(np.rint(v))) for u, v in uv}
        assert n == len(pix)
        assert {tuple(map(int, p)) for p in item["gt_uv"][:n].tolist()} == pix
        target = item["target"][0]
        for u, v in pix:
            assert target[v, u] == pytest.approx(1.0)
        if not pix:
            assert float(target.max()) == 0
        frames_with_contact += bool(pix)
    shard_counts = sum(s["contact_frames"] for s in m.shards.values())
    assert frames_with_contact <= shard_counts


def test_same_seed_identical_and_independent_of_workers(dataset_dir: Path, tmp_path: Path):
    again = tmp_path / "again"  # same process: the env is reused from the first run
    assert main([*ARGS, "--out", str(again), "--workers", "1"]) == 0
    two = tmp_path / "two"  # fresh spawned workers, chunks split across them
    summary = run_generation(CFG, two, workers=2, progress=False, log=lambda *a: None)
    assert summary.frames == EPISODES * FRAMES and summary.workers == 2
    _assert_same_arrays(dataset_dir, again)
    _assert_same_arrays(dataset_dir, two)
    assert _shard_shas(dataset_dir) == _shard_shas(again) == _shard_shas(two)

    other = tmp_path / "other"  # another seed gives other data
    cfg = GenerationConfig(episodes=1, seed=1, frames_per_episode=2, width=W, height=H)
    rec = generate_chunk(cfg, [0], other)
    assert rec.filename == "shard-00000.h5" and rec.frames == [2]
    assert rec.seeds == [episode_seed(1, 0)]
    with h5py.File(other / rec.filename) as f, h5py.File(dataset_dir / "shard-00000.h5") as g:
        assert not np.array_equal(f["episodes/000000/depth"][0], g["episodes/000000/depth"][0])


def test_worker_progress_reports_add_up_to_the_frames_written(tmp_path: Path) -> None:
    from perception.generate import LocalProcessBackend

    reported, done = [], []
    chunks = plan_chunks(CFG)
    LocalProcessBackend(2).run(CFG, chunks, str(tmp_path), reported.append, done.append)
    assert len(done) == len(chunks)
    # Workers batch their progress messages; the last batch of a chunk must not be lost.
    assert sum(reported) == sum(r.num_frames for r in done) == EPISODES * FRAMES


def test_diverged_episode_stops_before_bad_frame(tmp_path: Path, monkeypatch) -> None:
    from contact_gym.envs.contact_panda import ContactPandaEnv

    original = ContactPandaEnv.step

    def step(self, action):
        obs, r, term, trunc, info = original(self, action)
        if self._frame == 3:  # the env restored the last good state and stops
            info["physics_diverged"], trunc = True, True
        return obs, r, term, trunc, info

    monkeypatch.setattr(ContactPandaEnv, "step", step)
    cfg = GenerationConfig(episodes=1, frames_per_episode=5, width=W, height=H)
    rec = generate_chunk(cfg, [0], tmp_path)
    assert rec.frames == [2] and rec.diverged == [True]
    with h5py.File(tmp_path / rec.filename) as f:
        g = f["episodes/000000"]
        assert g["depth"].shape == (2, H, W) and g["flow"].shape == (2, H, W, 2)
        assert g["contact_offsets"].shape == (3,) and g.attrs["diverged"]


def test_config_validation() -> None:
    assert GenerationConfig().frames_per_episode == 150
    for bad in (
        {"frames_per_episode": 151},
        {"flow": "raft"},
        {"episodes": 0},
        {"seed": -1},
        {"compression": "lzma"},
        {"compression": "zstd", "compression_level": 0},
        {"compression": "gzip", "compression_level": 10},
    ):
        with pytest.raises(ValueError):
            GenerationConfig(**bad)
    assert main(["--episodes", "1", "--out", "/nonexistent/x", "--flow-preset", "fast",
                 "--frames-per-episode", "0"]) == 2  # fmt: skip


def test_generate_chunk_rejects_non_chunks(tmp_path: Path) -> None:
    assert plan_chunks(CFG) == [(0, [0, 1]), (1, [2])]
    for ids in ([1, 2], [0], [3]):
        with pytest.raises(ValueError, match="not a chunk"):
            generate_chunk(CFG, ids, tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_resume_regenerates_only_missing_chunk(dataset_dir: Path, tmp_path: Path) -> None:
    root = _copy(dataset_dir, tmp_path / "d")
    (root / "shard-00001.h5").unlink()
    m = json.loads((root / "manifest.json").read_text())
    del m["shards"]["shard-00001.h5"]
    del m["episodes"]["2"]
    (root / "manifest.json").write_text(json.dumps(m))
    (root / ".shard-00001.h5.tmp").write_bytes(b"partial file of a killed run")
    kept_mtime = (root / "shard-00000.h5").stat().st_mtime_ns

    summary = run_generation(CFG, root, progress=False, log=lambda *a: None)
    assert (summary.shards_written, summary.shards_kept, summary.frames) == (1, 1, FRAMES)
    assert (root / "shard-00000.h5").stat().st_mtime_ns == kept_mtime
    assert _tmp_files(root) == []
    assert _shard_shas(root) == _shard_shas(dataset_dir)
    assert verify_dataset(root).complete

    summary = run_generation(CFG, root, progress=False, log=lambda *a: None)  # nothing to do
    assert summary.frames == 0 and summary.shards_kept == 2
    assert (root / "shard-00000.h5").stat().st_mtime_ns == kept_mtime


def test_resume_records_complete_unlisted_shard(dataset_dir: Path, tmp_path: Path) -> None:
    # Killed after renaming a finished shard but before recording it: the shard is adopted.
    root = _copy(dataset_dir, tmp_path / "d")
    m = json.loads((root / "manifest.json").read_text())
    entry = m["shards"].pop("shard-00001.h5")
    episode = m["episodes"].pop("2")
    (root / "manifest.json").write_text(json.dumps(m))
    mtime = (root / "shard-00001.h5").stat().st_mtime_ns
    summary = run_generation(CFG, root, progress=False, log=lambda *a: None)
    assert (summary.shards_written, summary.shards_kept) == (0, 2)
    assert (root / "shard-00001.h5").stat().st_mtime_ns == mtime
    m2 = json.loads((root / "manifest.json").read_text())
    assert m2["shards"]["shard-00001.h5"] == entry and m2["episodes"]["2"] == episode
    assert m2["complete"] is True


@pytest.mark.slow
def test_resume_after_kill(tmp_path: Path) -> None:
    out = tmp_path / "killed"
    args = [*ARGS, "--frames-per-episode", "30", "--episodes-per-shard", "1", "--out", str(out)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "perception.generate", *args],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 120
        n_done = 0
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                n_done = len(json.loads((out / "manifest.json").read_text())["shards"])
            except (OSError, ValueError):
                n_done = 0
            if n_done >= 1:
                break
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert 1 <= n_done < 3, "the run finished before it could be killed"
    first_mtime = (out / "shard-00000.h5").stat().st_mtime_ns
    Manifest.load(out)  # the manifest of the killed run is intact

    assert main([*args, "--workers", "1"]) == 0
    assert (out / "shard-00000.h5").stat().st_mtime_ns == first_mtime
    assert _tmp_files(out) == []
    m = verify_dataset(out)
    assert m.complete and m.num_frames == 3 * 30 and len(m.shards) == 3


def test_truncated_shard_is_named(dataset_dir: Path, tmp_path: Path) -> None:
    root = _copy(dataset_dir, tmp_path / "d")
    shard = root / "shard-00001.h5"
    data = shard.read_bytes()
    shard.write_bytes(data[: len(data) // 2])
    with pytest.raises(CorruptDataError, match="shard-00001.h5") as info:
        verify_dataset(root)
    assert info.value.path == str(shard) and isinstance(info.value, ValueError)
    with pytest.raises(CorruptDataError, match="shard-00001.h5"):
        ContactFrameDataset(root)

    # Even when the checksum is made to match, the truncated HDF5 file is detected.
    m = json.loads((root / "manifest.json").read_text())
    m["shards"]["shard-00001.h5"]["sha256"] = sha256_file(shard)
    (root / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(CorruptDataError, match="shard-00001.h5"):
        verify_dataset(root)
    ds = ContactFrameDataset(root, verify=False)
    assert ds[0]["depth"].shape == (1, H, W)  # the intact shard still reads
    with pytest.raises(CorruptDataError, match="shard-00001.h5"):
        ds[len(ds) - 1]


def test_missing_dataset_and_manifest_are_named(dataset_dir: Path, tmp_path: Path) -> None:
    root = _copy(dataset_dir, tmp_path / "d")
    shard = root / "shard-00000.h5"
    with h5py.File(shard, "r+") as f:
        del f["episodes/000001/flow"]
    m = json.loads((root / "manifest.json").read_text())
    m["shards"]["shard-00000.h5"]["sha256"] = sha256_file(shard)
    (root / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(CorruptDataError, match=r"shard-00000\.h5.*episodes/000001/flow"):
        verify_dataset(root)

    (root / "manifest.json").write_text('{"format_version": 1, "con')
    with pytest.raises(CorruptDataError, match="manifest.json"):
        verify_dataset(root)
    (root / "manifest.json").unlink()
    with pytest.raises(CorruptDataError, match="manifest.json"):
        ContactFrameDataset(root)


def test_config_mismatch_raises(dataset_dir: Path, tmp_path: Path, capsys) -> None:
    root = _copy(dataset_dir, tmp_path / "d")
    before = _shard_shas(root)
    cfg = GenerationConfig(
        episodes=EPISODES, seed=1, frames_per_episode=FRAMES, width=W, height=H,
        episodes_per_shard=PER_SHARD,
    )  # fmt: skip
    with pytest.raises(ConfigMismatchError, match="seed"):
        run_generation(cfg, root, progress=False, log=lambda *a: None)
    assert main([*ARGS, "--out", str(root), "--width", "128"]) == 2
    assert "different config" in capsys.readouterr().err
    assert _shard_shas(root) == before  # nothing was touched

    args = ["--episodes", "1", "--frames-per-episode", "2", "--width", "64", "--height", "48"]
    assert main([*args, "--out", str(root), "--overwrite", "--no-progress"]) == 0
    m = verify_dataset(root)
    assert (m.config["width"], m.num_frames, len(m.shards)) == (64, 2, 1)
    assert not (root / "shard-00001.h5").exists()


def test_split_episodes_deterministic() -> None:
    ids = list(range(50))
    train, val = split_episodes(ids, val_fraction=0.2, seed=3)
    assert len(val) == 10 and len(train) == 40
    assert sorted(train + val) == ids and not set(train) & set(val)
    assert split_episodes(ids[::-1], val_fraction=0.2, seed=3) == (train, val)
    assert split_episodes(ids, val_fraction=0.2, seed=4) != (train, val)
    assert split_episodes([0, 1], val_fraction=0.1)[1] != []
    assert split_episodes(ids, val_fraction=0.0) == (ids, [])


def test_split_from_manifest(dataset_dir: Path) -> None:
    train, val = split_episodes(Manifest.load(dataset_dir), val_fraction=0.34)
    assert sorted(train + val) == [0, 1, 2] and len(val) == 1
    assert split_episodes(dataset_dir, val_fraction=0.34) == (train, val)


def test_shifted_generation_options(tmp_path):
    """--size-range and --camera-offset change the scene and the camera, and are recorded."""
    base = [
        "--episodes",
        "1",
        "--frames-per-episode",
        "2",
        "--width",
        "80",
        "--height",
        "60",
        "--no-progress",
        "--workers",
        "1",
    ]
    plain, shifted = tmp_path / "plain", tmp_path / "shifted"
    assert main([*base, "--out", str(plain)]) == 0
    assert (
        main(
            [
                *base,
                "--out",
                str(shifted),
                "--size-range",
                "0.31",
                "0.35",
                "--camera-offset",
                "0.1",
                "0.0",
                "-0.05",
            ]
        )
        == 0
    )
    manifest = json.loads((shifted / "manifest.json").read_text())
    assert manifest["config"]["size_range"] == [0.31, 0.35]
    assert manifest["config"]["environment"]["scene_config"]["size_range"] == [0.31, 0.35]

    def episode(root):
        shard = sorted(root.glob("shard-*.h5"))[0]
        with h5py.File(shard, "r") as f:
            group = f["episodes"][sorted(f["episodes"])[0]]
            return json.loads(group.attrs["held_object"]), np.asarray(group.attrs["T_cam_world"])

    held, t_shifted = episode(shifted)
    assert all(0.31 <= d <= 0.35 for d in held["size"])
    _, t_plain = episode(plain)
    centre = lambda t: -t[:3, :3].T @ t[:3, 3]  # noqa: E731 - camera centre in the world
    assert np.allclose(centre(t_shifted) - centre(t_plain), [0.1, 0.0, -0.05], atol=1e-6)


def test_growing_a_dataset_keeps_its_shards(dataset_dir: Path, tmp_path: Path) -> None:
    root = _copy(dataset_dir, tmp_path / "d")
    kept_mtime = (root / "shard-00000.h5").stat().st_mtime_ns
    # A manifest of an older version, before the shifted-set options and the env's sensor
    # noise existed.
    m = json.loads((root / "manifest.json").read_text())
    del m["config"]["size_range"], m["config"]["camera_offset"]
    del m["config"]["environment"]["env_config"]["depth_noise"]
    (root / "manifest.json").write_text(json.dumps(m))

    bigger = GenerationConfig(
        episodes=EPISODES + 1, frames_per_episode=FRAMES, width=W, height=H,
        episodes_per_shard=PER_SHARD,
    )  # fmt: skip
    summary = run_generation(bigger, root, progress=False, log=lambda *a: None)
    # Shard 0 (episodes 0, 1) is kept; shard 1 held episode 2 only and now holds 2 and 3.
    assert (summary.shards_kept, summary.shards_written) == (1, 1)
    assert summary.frames == 2 * FRAMES
    assert (root / "shard-00000.h5").stat().st_mtime_ns == kept_mtime
    manifest = verify_dataset(root)
    assert manifest.complete and manifest.config["episodes"] == EPISODES + 1
    assert manifest.episode_ids == list(range(EPISODES + 1))
    # Shrinking is still a config mismatch (it would silently keep too many episodes).
    with pytest.raises(ConfigMismatchError, match="episodes"):
        run_generation(CFG, root, progress=False, log=lambda *a: None)


def test_codecs_store_the_same_data_and_old_gzip_datasets_resume(
    dataset_dir: Path, tmp_path: Path
) -> None:
    gz = tmp_path / "gz"
    gzip_cfg = GenerationConfig(
        episodes=EPISODES, frames_per_episode=FRAMES, width=W, height=H,
        episodes_per_shard=PER_SHARD, compression="gzip",
    )  # fmt: skip
    run_generation(gzip_cfg, gz, progress=False, log=lambda *a: None)
    with h5py.File(gz / "shard-00000.h5", "r") as f:
        assert _filters(f["episodes/000000/depth"]) == [
            h5py.h5z.FILTER_SHUFFLE,
            h5py.h5z.FILTER_DEFLATE,
        ]
    # The codec changes the bytes on disk, not one stored value (the root's config
    # attribute, which names the codec, is not among _arrays' keys).
    _assert_same_arrays(dataset_dir, gz)
    assert verify_dataset(gz).config["compression"] == "gzip"

    # A manifest written before the option existed means gzip: it resumes as gzip ...
    m = json.loads((gz / "manifest.json").read_text())
    del m["config"]["compression"]
    (gz / "manifest.json").write_text(json.dumps(m))
    (gz / "shard-00001.h5").unlink()
    summary = run_generation(gzip_cfg, gz, progress=False, log=lambda *a: None)
    assert (summary.shards_kept, summary.shards_written) == (1, 1)
    _assert_same_arrays(dataset_dir, gz)
    # ... and asking for zstd there is a mismatch that names the field.
    m = json.loads((gz / "manifest.json").read_text())
    del m["config"]["compression"]
    (gz / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(ConfigMismatchError, match="compression"):
        run_generation(CFG, gz, progress=False, log=lambda *a: None)
