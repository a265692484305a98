"""perception.atomic: complete or absent, with ordinary permissions."""

from __future__ import annotations

import os

import pytest

from perception.atomic import atomic_open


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
