"""Writing files so that nothing on disk is ever half-written: a temporary file, then a rename."""

from __future__ import annotations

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
