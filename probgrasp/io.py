"""Writing files so that nothing on disk is ever half-written: a temporary file, then a rename."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path


def atomic_write(path, data: bytes | str) -> Path:
    """Write ``data`` to ``path`` (parents created) through a temporary file of a name of its own
    in the same directory and an atomic rename: concurrent writers of one path never collide,
    and the last rename wins whole."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w" if isinstance(data, str) else "wb") as f:
            f.write(data)
        os.chmod(name, 0o644)  # mkstemp's 0600 would make results unreadable to others
        os.replace(name, path)
    except BaseException:
        Path(name).unlink(missing_ok=True)
        raise
    return path


def check_output_dir(path, name: str = "output directory") -> Path:
    """``path`` as a ``Path`` if a run can write into it: an existing directory or one that can be
    created there (no file at it or where a parent should be), on a writable file system. The
    test writes and removes a temporary file in the nearest existing directory, so that a run is
    refused before any work rather than at its first result (``/proc``, a read-only mount).
    ``ValueError`` naming ``name`` and the path otherwise; nothing is created."""
    if isinstance(path, bool) or not isinstance(path, (str, os.PathLike)) or str(path) == "":
        raise TypeError(f"{name} must be a path (str or Path), got {type(path).__name__}: {path!r}")
    path = Path(path)
    existing = next(p for p in (path, *path.parents) if p.exists())  # at worst "/" or "."
    if not existing.is_dir():
        raise ValueError(f"{name} {path}: {existing} is a file, not a directory")
    try:
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as e:
        raise ValueError(f"{name} {path} cannot be written: {existing} refuses new files ({e.strerror or e})") from None
    return path


@contextlib.contextmanager
def output_lock(directory):
    """Hold ``directory`` (created) for one run: a second run on it is refused at once with a
    ``RuntimeError`` naming the holder's process (an advisory ``fcntl`` lock on ``.lock``, released
    when the run ends or dies)."""
    import fcntl

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    lock = directory / ".lock"
    with open(lock, "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "another process"
            raise RuntimeError(f"{directory} is being written by another run (pid {holder}); wait for it to end or choose another "
                               f"output directory") from None
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        try:
            yield directory
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def write_json(path, payload, indent: int | None = 2) -> Path:
    return atomic_write(path, json.dumps(payload, indent=indent))


def check_mergeable(configs: list[tuple[str, dict]], keys: tuple[str, ...]) -> None:
    """``ValueError`` unless every ``(name, config)`` agrees with the first on ``keys`` (runs
    merged object by object must share the settings an object's results depend on)."""
    (first_name, first), *rest = configs
    for name, config in rest:
        differ = [k for k in keys if config.get(k) != first.get(k)]
        if differ:
            raise ValueError(f"{name} differs from {first_name} in {', '.join(differ)}")


def last_per_object(sources: list[tuple[str, list[dict]]]) -> dict[str, tuple[str, list[dict]]]:
    """Per object, ``(name, records)`` of the last ``(name, records)`` source that holds records
    of it (each record has an ``"object"``), objects in the order they first appear."""
    taken = {}
    for name, records in sources:
        for obj in dict.fromkeys(r["object"] for r in records):
            taken[obj] = (name, [r for r in records if r["object"] == obj])
    return taken
