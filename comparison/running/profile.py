"""The study file's lowest types, which the executors read too: a compute `Profile` and `StudyError`."""
from __future__ import annotations

import os
from dataclasses import dataclass

from agent.latency import Latency

__all__ = ["StudyError", "Profile"]


class StudyError(ValueError):
    """A study file that cannot run; the message names the file, the field and the fix."""


@dataclass(frozen=True)
class Profile:
    """Compute limits applied to each model's worker process."""

    name: str
    threads: int  # 0 = every core
    memory_gib: float  # 0 = no cap
    n_ctx: int
    latency: str  # as the study file spells it (records keep it); `setting` is the parsed value

    @property
    def setting(self) -> Latency:
        """The latency, parsed (`agent.latency.Latency`)."""
        return Latency.parse(self.latency)

    def resolved_threads(self) -> int:
        return self.threads or (os.cpu_count() or 1)
