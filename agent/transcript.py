"""JSONL transcripts: one line per event, flushed as written, so a killed run keeps its decisions.

Lines carry a `type`: `header` (what flew, where), `decision` (observation, new messages, reply,
action, error, latency, tokens; `label`: an expert's action for the same observation, when one was
asked, as DAgger records it), `step` (the observation after each simulator step, for plots) and
`result` (the episode's metrics). Secrets never reach the file: every configured API key (and
anything shaped like a credential) is redacted from every string on the way out, whatever put
it there (`backends.secrets`). `append_line` / `repair`: a results file's whole-or-nothing appends
(`agent run`'s `results.jsonl`, and a study's through `comparison.running.store`).
"""
from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from backends.secrets import redact, secrets as current_secrets


def plain(obj: Any, secrets: list[str]) -> Any:
    """JSON-ready data: numpy to lists/floats, secrets replaced by a marker."""
    if isinstance(obj, dict):
        return {redact(str(k), secrets): plain(v, secrets) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v, secrets) for v in obj]
    if isinstance(obj, np.ndarray):
        return plain(obj.tolist(), secrets)
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, str):
        return redact(obj, secrets)
    return obj


def to_json_line(record: dict[str, Any], secrets: list[str] | None = None) -> str:
    """One record as a JSON line, redacted (`secrets`: the key values, default the current ones)."""
    return json.dumps(plain(record, current_secrets() if secrets is None else secrets), allow_nan=True) + "\n"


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


class TranscriptWriter:
    """Appends records to a JSONL file and flushes each one, so nothing finished is ever lost."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[str] | None = open(self.path, "a", encoding="utf-8")
        self._secrets = current_secrets()  # looked up once per transcript, not per step

    def write(self, record: dict[str, Any]) -> None:
        """Write one record now (flushed to the OS before returning)."""
        if self._file is None:
            raise ValueError(f"transcript {self.path} is closed")
        self._file.write(to_json_line(record, self._secrets))
        self._file.flush()

    def close(self) -> None:
        """Close the file (idempotent)."""
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> "TranscriptWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read(path: str | Path) -> Iterator[dict[str, Any]]:
    """The records of a transcript; a last line cut short by a kill is skipped, not an error."""
    with open(path, encoding="utf-8") as f:
        for number, line in enumerate(f, 1):
            line = line.strip()
            if not line:
                continue
            try:
                yield json.loads(line)
            except json.JSONDecodeError:
                if f.readline():  # a bad line in the middle is corruption, not a cut-off end
                    raise ValueError(f"{path}: line {number} is not JSON; the transcript is damaged") from None
                return
