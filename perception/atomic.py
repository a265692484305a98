"""Files that are either complete or absent: written under a temporary name, then renamed."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

__all__ = ["atomic_open", "atomic_path", "current_umask"]


def current_umask() -> int:
    """The process's umask (read by setting it and setting it back)."""
    umask = os.umask(0)
    os.umask(umask)
    return umask


def _default_file_mode() -> int:
    """What ``open`` gives a new file: 0o666 less the umask (``mkstemp`` makes 0o600)."""
    return 0o666 & ~current_umask()


@contextmanager
def _replacing(path: Path, suffix: str) -> Iterator[tuple[int, str]]:
    """A hidden temporary file beside ``path`` (its descriptor and name), renamed to
    ``path`` when the block ends without an exception and deleted otherwise."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    try:
        yield fd, tmp
        os.chmod(tmp, _default_file_mode())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


@contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb", fsync: bool = False) -> Iterator[IO]:
    """Open ``path`` for writing so that an interrupted write leaves no partial file.

    Writes go to a hidden temporary file in the same folder (parents are created), which is
    renamed to ``path`` (``os.replace``) when the ``with`` block ends without an exception and
    deleted otherwise. ``fsync`` flushes the data to disk before the rename. The file gets the
    permissions ``open`` would give it.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"mode must be 'w' or 'wb', got {mode!r}")
    with _replacing(Path(path), ".tmp") as (fd, _), os.fdopen(fd, mode) as fh:
        yield fh
        if fsync:
            fh.flush()
            os.fsync(fh.fileno())


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path to hand to a writer that wants a file name (a video encoder, SB3's
    ``save``), renamed to ``path`` when the ``with`` block ends without an exception and
    deleted otherwise, so that an interrupted write leaves no partial file.

    The temporary file is hidden, in the same folder (parents are created), and ends with
    ``path``'s suffix, for writers that pick the format or add an extension by it.
    """
    path = Path(path)
    with _replacing(path, ".tmp" + path.suffix) as (fd, tmp):
        os.close(fd)
        yield Path(tmp)
