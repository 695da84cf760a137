"""The study's results file: one JSON line per finished episode, appended the moment it ends.

Appends are single flushed lines, so a kill loses at most the line being written; opening the
store repairs such a cut-off tail, so the next append never glues onto half a record. Reading
keeps the last record per key, so a rerun never double-counts an episode (which records a
rerun skips is the runner's `is_done`).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from agent.transcript import to_json_line


class ResultStore:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._repair()

    def _repair(self) -> None:
        """Drop a partial last line left by a killed writer."""
        if not self.path.exists() or self.path.stat().st_size == 0:
            return
        data = self.path.read_bytes()
        if data.endswith(b"\n"):
            return
        cut = data.rfind(b"\n") + 1
        with open(self.path, "r+b") as f:
            f.truncate(cut)

    def append(self, record: dict[str, Any]) -> None:
        """Write one finished episode now."""
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(to_json_line(record))
            f.flush()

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
