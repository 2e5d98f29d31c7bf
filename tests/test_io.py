"""Crash-safe writes: concurrent writers of one file never collide, and a file is always whole."""

import json
import multiprocessing as mp

from probgrasp.io import atomic_write


def _write_many(args) -> int:
    path, writer = args
    for i in range(50):
        atomic_write(path, json.dumps({"writer": writer, "i": i, "pad": "x" * 5000}))
    return writer


def test_concurrent_writers_of_one_file_never_collide(tmp_path):
    path = tmp_path / "out" / "result.json"
    with mp.get_context("spawn").Pool(3) as pool:
        assert sorted(pool.map(_write_many, [(path, w) for w in range(6)])) == list(range(6))  # 300 writes, none failed
    data = json.loads(path.read_text())  # whole: one writer's last write
    assert data["i"] == 49 and len(data["pad"]) == 5000
    assert [p.name for p in path.parent.iterdir()] == ["result.json"]  # no temporary file left behind


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = atomic_write(tmp_path / "a.txt", "old")
    try:
        atomic_write(path, object())  # not text: the write fails
    except TypeError:
        pass
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["a.txt"]
