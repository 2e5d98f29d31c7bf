"""Files of recorded grasp attempts: one JSON object per line, in the order the attempts were made.

A line holds the fields of ``GraspResult.to_dict()`` (``probgrasp.sim.result``), checked by
``GraspResult.from_dict`` when read, with two differences: ``object_pose`` may be ``null`` (the
object's true pose at the attempt was not measured), and ``trajectory`` is not written (frames
of a simulated motion; a reader accepts it). Every line is of the same object. The fields, with
their units and frames, are documented on the guide's page on connecting a real hand
(``docs/guide/real-hand.md``).

``AttemptLog`` writes such a file as attempts are made; ``read_attempts`` reads one back.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from probgrasp.sim.result import GraspResult

_PLACEHOLDER_POSE = [0.0, 0.0, 0.0]  # stands in for an unknown pose while a line is checked


@dataclass(frozen=True)
class RecordedAttempt:
    """One line of an attempts file: the attempt's ``result`` and whether its ``object_pose`` was
    recorded (``pose_known``; if not, ``result.object_pose`` is a placeholder, not a pose)."""

    result: GraspResult
    pose_known: bool


def attempt_record(result: GraspResult, pose_known: bool = True) -> dict:
    """The line of ``result`` as a dict: its fields without ``trajectory``; ``object_pose`` is
    ``None`` unless ``pose_known``."""
    if not isinstance(result, GraspResult):
        raise TypeError(f"an attempt is a GraspResult, got {type(result).__name__}")
    record = result.to_dict()
    del record["trajectory"]
    if not pose_known:
        record["object_pose"] = None
    return record


def read_attempts(path) -> list[RecordedAttempt]:
    """Every attempt in the file at ``path``, in order. A missing file is a ``FileNotFoundError``;
    an empty file, a line that is not JSON, a field out of place or of another object than the
    first line's a ``ValueError`` (or ``TypeError``) naming the file and the line."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no attempts file at {path}")
    attempts, object_name = [], None
    with path.open() as f:
        for number, line in enumerate(f, start=1):
            if not line.strip():
                continue
            where = f"{path}, line {number}"
            try:
                data = json.loads(line)
            except json.JSONDecodeError as e:
                raise ValueError(f"{where}: not valid JSON ({e})") from e
            if not isinstance(data, dict):
                raise ValueError(f"{where}: an attempt must be a JSON object, got {type(data).__name__}")
            pose_known = data.get("object_pose") is not None
            try:
                result = GraspResult.from_dict({**data, "object_pose": data.get("object_pose") if pose_known else _PLACEHOLDER_POSE})
            except (TypeError, ValueError) as e:
                raise type(e)(f"{where}: {e}") from e
            if object_name is not None and result.object != object_name:
                raise ValueError(f"{where}: an attempt of the {result.object!r}; the file's first attempt is of the {object_name!r} "
                                 f"(one object per file)")
            object_name = result.object
            attempts.append(RecordedAttempt(result, pose_known))
    if not attempts:
        raise ValueError(f"{path} holds no attempts")
    return attempts


class AttemptLog:
    """Writes attempts to ``path`` as they are made, one line each (``attempt_record``).

    >>> with AttemptLog("logs/demo/attempts.jsonl") as log:  # doctest: +SKIP
    ...     log.write(world.execute(grasp, pose))

    Lines go to a temporary file beside ``path``, flushed one by one; leaving the ``with`` block
    normally (or ``close()``) renames it to ``path`` (a file there is replaced whole), leaving it
    on an exception discards it, like an episode's recording: nothing is ever half-written at
    ``path``. Every attempt must be of the same object.
    """

    def __init__(self, path):
        self.path = Path(path)
        if self.path.is_dir():
            raise ValueError(f"{self.path} is a directory; an attempts file needs a file name (attempts.jsonl)")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.", suffix=".tmp")
        self._temporary = Path(name)
        self._file = os.fdopen(fd, "w")
        self.object_name: str | None = None
        self.num_attempts = 0

    def write(self, result: GraspResult, pose_known: bool = True) -> None:
        """Append ``result`` (``pose_known=False``: its true pose was not measured)."""
        if self._file is None:
            raise RuntimeError(f"this AttemptLog of {self.path} is closed")
        record = attempt_record(result, pose_known)
        if self.object_name is not None and result.object != self.object_name:
            raise ValueError(f"an attempt of the {result.object!r} in a log of the {self.object_name!r} (one object per file)")
        self._file.write(json.dumps(record, allow_nan=False) + "\n")
        self._file.flush()
        self.object_name = result.object
        self.num_attempts += 1

    def close(self) -> Path:
        """Put the file in place; returns its path."""
        if self._file is not None:
            self._file.close()
            self._file = None
            os.chmod(self._temporary, 0o644)
            os.replace(self._temporary, self.path)
        return self.path

    def discard(self) -> None:
        """Drop what was written; ``path`` is left as it was."""
        if self._file is not None:
            self._file.close()
            self._file = None
            self._temporary.unlink(missing_ok=True)

    def __enter__(self) -> "AttemptLog":
        return self

    def __exit__(self, kind, *rest) -> None:
        if kind is None:
            self.close()
        else:
            self.discard()
