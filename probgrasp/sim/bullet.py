"""PyBullet, imported once and quietly.

PyBullet prints its build banner on import and V-HACD writes its progress to standard output,
both from C, past ``sys.stdout``; ``quiet()`` silences the process's file descriptors 1 and 2 for
the duration. probgrasp imports pybullet only through here, so no command prints the banner
(spawned worker processes included). PyBullet is optional (it has no wheels past CPython 3.11):
without it, importing this module raises a ``ModuleNotFoundError`` that says what to use instead.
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


from probgrasp.sim.installed import PYBULLET_MISSING  # noqa: E402

try:
    with quiet():
        import pybullet  # noqa: E402
except ModuleNotFoundError as e:
    if e.name != "pybullet":
        raise
    raise ModuleNotFoundError(PYBULLET_MISSING, name="pybullet") from None

__all__ = ["pybullet", "quiet"]
