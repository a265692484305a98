"""What the perception command lines share: input they cannot use is a one-line error.

A missing file, a folder that is not a generated dataset, a checkpoint that does not load:
the message names the problem, and a traceback would only bury it.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator

from perception.checkpoint import CheckpointError
from perception.data import CorruptDataError

#: Errors that mean bad input to a command line, not a fault of the code.
INPUT_ERRORS: tuple[type[Exception], ...] = (FileNotFoundError, CheckpointError, CorruptDataError)


@contextlib.contextmanager
def input_errors_exit(prog: str, *also: type[Exception]) -> Iterator[None]:
    """Turn :data:`INPUT_ERRORS` (and ``also``) raised inside into ``prog: message`` on
    stderr and exit status 2, as argparse does for a bad option."""
    try:
        yield
    except (*INPUT_ERRORS, *also) as err:
        print(f"{prog}: {err}", file=sys.stderr)
        raise SystemExit(2) from None
