"""The study's results file: one JSON line per finished episode, appended the moment it ends.

An append is whole or nothing (`agent.transcript.append_line`, which `agent run` writes its results with too): the line goes out in one write to a file opened for appending,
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

from agent.transcript import AppendError, append_line, repair, to_json_line  # noqa: F401 (re-exported)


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
