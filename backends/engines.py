"""The engines, by name: the one table that `backends.load`, models.toml's `backends = [...]`, the
CLI's `--backend`, a study's model `backend`, calibration and training all read.

`ENGINES` maps a name to its "module:Class", imported on first use (`backends.backend_class`), so a
missing extra only fails when that engine is asked for, with the pip command to fix it; `LOCAL` names the
engines that run a model file in this process (models.toml entries for them need a file, its
sha256 and chat format; a 1-thread local model's latency is its deciding thread's CPU time).
`register` adds one (lm-evaluation-harness style): a backend registered before the CLI parses or a
models.toml is read can be named there like the three shipped ones.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from backends.base import Backend

__all__ = ["ENGINES", "LOCAL", "EXTRAS", "register", "names", "is_local"]

#: engine name -> "module:Class" (a static table of module names: the layering test reads it as
#: imports of `backends`, which loads them)
ENGINES: dict[str, str] = {
    "llamacpp": "backends.llamacpp:LlamaCppBackend",
    "hf": "backends.hf:HFBackend",
    "openai": "backends.openai_api:OpenAIBackend",
}
#: engines that run a local model file in this process
LOCAL: list[str] = ["llamacpp", "hf"]
#: the pip extra that installs each engine's dependencies
EXTRAS: dict[str, str] = {"llamacpp": "llamacpp", "hf": "hf", "openai": "openai"}


def register(name: str, target: "str | type[Backend]", *, local: bool = False, extra: str | None = None) -> None:
    """Make engine `name` build `target` (a Backend subclass or "module:Class"); `local` when it runs
    a model file in this process."""
    ENGINES[name] = target if isinstance(target, str) else f"{target.__module__}:{target.__qualname__}"
    if local and name not in LOCAL:
        LOCAL.append(name)
    if extra:
        EXTRAS[name] = extra


def names() -> tuple[str, ...]:
    """Every engine name, shipped first, then registered ones in registration order."""
    return tuple(ENGINES)


def is_local(name: str | None) -> bool:
    """Whether engine `name` runs a local model file in this process."""
    return name in LOCAL
