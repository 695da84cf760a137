"""File digests, below everything else in `backends` (the registry, the converters and the merge all check files)."""
from __future__ import annotations

import hashlib
from pathlib import Path

__all__ = ["sha256_file", "CHUNK"]

CHUNK = 1 << 20


def sha256_file(path: str | Path) -> str:
    """The sha256 of a file, read a MiB at a time (model files are hundreds of MB)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(CHUNK):
            h.update(block)
    return h.hexdigest()
