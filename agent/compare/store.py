"""The study's results file: one JSON line per finished episode, appended the moment it ends.

An append is whole or nothing: the line goes out in one write to a file opened for appending,
and a write that fails part way (a full disk, a file-size limit) is cut back to where the line
began, so the file never holds half a record that the next append would glue onto. A kill in the
middle of a write can still leave a cut-off tail; `repair` (run by the writer before its first
append: `agent compare`'s runner, `agent run`) drops it. Reading keeps the last record per key,
so a rerun never double-counts an episode (which records a rerun skips is the runner's
`is_done`); reading never changes the file, so a report can be made while a study writes.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from agent.transcript import to_json_line


class AppendError(OSError):
    """A record that could not be written; the file is as it was before the attempt."""


def repair(path: str | Path) -> bool:
    """Drop a partial last line left by a killed writer; True when there was one."""
    p = Path(path)
    if not p.exists() or p.stat().st_size == 0:
        return False
    with open(p, "r+b") as f:
        data = f.read()
        if data.endswith(b"\n"):
            return False
        f.truncate(data.rfind(b"\n") + 1)
    return True


def append_line(path: str | Path, line: str) -> None:
    """Append `line` (ending in a newline) whole, or leave the file as it was and raise AppendError."""
    data = line.encode("utf-8")
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        start = os.fstat(fd).st_size
        try:
            written = os.write(fd, data)
            while written < len(data):  # a short write: the rest, or the error that stopped it
                written += os.write(fd, data[written:])
        except OSError as exc:
            try:
                os.ftruncate(fd, start)
            except OSError:
                pass  # cannot even cut it back: `repair` drops the tail on the next run
            raise AppendError(exc.errno, f"cannot append to {path} ({exc.strerror}); the line was not written") from None
    finally:
        os.close(fd)


class ResultStore:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def repair(self) -> bool:
        """Drop a partial last line left by a killed writer (the writer calls it before appending)."""
        return repair(self.path)

    def append(self, record: dict[str, Any]) -> None:
        """Write one finished episode now, whole or not at all (AppendError)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        append_line(self.path, to_json_line(record))

    def records(self) -> dict[str, dict[str, Any]]:
        """The latest record per job key, in first-seen order."""
        out: dict[str, dict[str, Any]] = {}
        if not self.path.exists():
            return out
        with open(self.path, encoding="utf-8") as f:
            for line in f:
                line = line.strip()
                if not line:
                    continue
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    continue
                out[rec["key"]] = rec
        return out
