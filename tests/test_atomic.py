"""perception.atomic: complete or absent, with ordinary permissions."""

from __future__ import annotations

import os

import pytest

from perception.atomic import atomic_open, atomic_path


def test_complete_file_with_open_permissions(tmp_path) -> None:
    old = os.umask(0o022)
    try:
        with atomic_open(tmp_path / "sub" / "a.bin", fsync=True) as fh:
            fh.write(b"abc")
    finally:
        os.umask(old)
    path = tmp_path / "sub" / "a.bin"
    assert path.read_bytes() == b"abc"
    assert path.stat().st_mode & 0o777 == 0o644  # not mkstemp's 0o600
    assert os.listdir(path.parent) == ["a.bin"]


def test_interrupted_write_leaves_the_old_file_and_no_temporary(tmp_path) -> None:
    path = tmp_path / "a.json"
    path.write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_open(path, "w") as fh:
            fh.write("half")
            raise KeyboardInterrupt
    assert path.read_text() == "old" and os.listdir(tmp_path) == ["a.json"]
    with pytest.raises(ValueError, match="mode must be"):
        with atomic_open(path, "a"):
            pass


def test_atomic_path_renames_what_the_writer_wrote(tmp_path) -> None:
    target = tmp_path / "sub" / "video.mp4"
    old = os.umask(0o022)
    try:
        with atomic_path(target) as tmp:
            assert tmp.parent == target.parent and tmp.suffix == ".mp4" and tmp != target
            tmp.write_bytes(b"frames")
            assert not target.exists()  # nothing at the name until the writer is done
    finally:
        os.umask(old)
    assert target.read_bytes() == b"frames"
    assert target.stat().st_mode & 0o777 == 0o644  # not mkstemp's 0o600
    assert os.listdir(target.parent) == ["video.mp4"]


def test_atomic_path_interrupted_leaves_the_old_file_and_no_temporary(tmp_path) -> None:
    target = tmp_path / "model.zip"
    target.write_bytes(b"old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            raise KeyboardInterrupt
    assert target.read_bytes() == b"old" and os.listdir(tmp_path) == ["model.zip"]
