"""Writing files so that nothing on disk is ever half-written: a temporary file, then a rename."""

from __future__ import annotations

import json
from pathlib import Path


def atomic_write(path, data: bytes | str) -> Path:
    """Write ``data`` to ``path`` (parents created) through ``<path>.tmp`` and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    if isinstance(data, str):
        tmp.write_text(data)
    else:
        tmp.write_bytes(data)
    tmp.replace(path)
    return path


def write_json(path, payload, indent: int | None = 2) -> Path:
    return atomic_write(path, json.dumps(payload, indent=indent))
