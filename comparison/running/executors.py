"""The executors, by name: the one table a study file's `executor`, `agent compare --executor` and
the command's construction read.

`EXECUTORS` maps a name to its "module:Class", imported when a study asks for it (Ray is an
optional extra, so `ray_executor` is imported only then). Every class is built as
`Class(address=..., workers=...)` (`make`); `register` adds one, which studies and `--executor` can
then name. The contract every executor keeps is `comparison.running.executor.Executor`'s.
"""
from __future__ import annotations

import importlib
from typing import Any

__all__ = ["EXECUTORS", "register", "make"]

#: executor name -> "module:Class" (a static table of module names: the layering test reads it)
EXECUTORS: dict[str, str] = {
    "local": "comparison.running.executor:LocalExecutor",
    "ray": "comparison.running.ray_executor:RayExecutor",
}


def register(name: str, target: str | type) -> None:
    """Make executor `name` the class `target` (a class or "module:Class")."""
    EXECUTORS[name] = target if isinstance(target, str) else f"{target.__module__}:{target.__qualname__}"


def make(kind: str, *, address: str | None = None, workers: int | None = None) -> Any:
    """The executor called `kind`: `address` is a cluster's (the executors that join one take it),
    `workers` at most that many batches in flight."""
    module, _, cls = EXECUTORS[kind].partition(":")
    klass = getattr(importlib.import_module(module), cls)
    return klass(address=address, workers=workers)
