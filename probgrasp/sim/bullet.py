"""PyBullet, imported once and quietly.

PyBullet prints its build banner on import and V-HACD writes its progress to standard output,
both from C, past ``sys.stdout``; ``quiet()`` silences the process's file descriptors 1 and 2 for
the duration. ``probgrasp.sim`` imports pybullet through here first, so no command prints the
banner (spawned worker processes included).
"""

from __future__ import annotations

import contextlib
import os
import sys


@contextlib.contextmanager
def quiet():
    """Send what C code writes to stdout and stderr to /dev/null while the block runs."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    try:
        saved = [os.dup(1), os.dup(2)]
    except OSError:  # no such descriptors (an embedded interpreter): nothing to silence
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


with quiet():
    import pybullet  # noqa: E402

__all__ = ["pybullet", "quiet"]
