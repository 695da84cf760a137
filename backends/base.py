"""The backend interface every engine implements, and the two types it hands back."""
from __future__ import annotations

import re
import time
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass, field
from typing import Any, Sequence

from grammars import Action, ActionFormat, ParseError

__all__ = ["Backend", "Decision", "BackendError", "ContextOverflowError", "OutOfMemoryError", "is_out_of_memory",
           "MODES", "Message", "PROFILE_OPTIONS"]

Message = dict[str, str]
MODES = ("constrained", "free")
PROFILE_OPTIONS = ("threads", "n_ctx")  # the compute-profile options an engine may take (see Backend)
FREE_MAX_TOKENS = 256  # a free reply's default token allowance: the paper's replies are a sentence or two, then the call


class BackendError(RuntimeError):
    """This backend cannot run (missing file, server down, timeout, extra not installed).

    The message is one line naming the cause and the fix; a bad *reply* is never this error
    (that is a Decision with `error` set).
    """


class ContextOverflowError(BackendError):
    """The prompt does not fit the model's context: the caller can shorten the history and go on."""


@dataclass
class Decision:
    """One model reply: the text, the action parsed from it (or why not), and what it cost."""

    text: str
    action: Action | None
    error: str | None
    latency_s: float
    prompt_tokens: int
    cached_tokens: int
    completion_tokens: int
    forced_tokens: int = 0  # of completion_tokens, those appended from the grammar without sampling
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.action is not None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["action"] = None if self.action is None else asdict(self.action)
        return d


def parse_reply(fmt: ActionFormat, text: str, *, free: bool) -> tuple[Action | None, str | None]:
    """Parse with the strict parser (constrained) or the tolerant one (free); never raises.

    The parsers say what is wrong as a ParseError; anything else a reply could still provoke in
    them (a stack exhausted, a number too large) is a failed decision too, never a crashed episode."""
    try:
        return (fmt.parse_free(text) if free else fmt.parse(text)), None
    except ParseError as exc:
        return None, exc.reason
    except (RecursionError, ValueError, TypeError, OverflowError) as exc:
        return None, f"unparseable reply ({type(exc).__name__}: {str(exc).splitlines()[0][:120] if str(exc) else ''})"


class OutOfMemoryError(MemoryError):
    """The engine ran out of memory while deciding (torch's out-of-memory, or an allocation the
    OS refused): every later decision of this model would fail the same way, so a study records
    the episode as `out_of_memory` and flies no more of this model's batch."""


#: what engines say when an allocation is refused (torch's allocators, llama.cpp's, the C library's)
_MEMORY_WORDS = re.compile(r"out of memory|cannot allocate memory|can't allocate memory|not enough memory|"
                           r"failed to allocate|unable to allocate|bad_alloc|\bENOMEM\b|mmap failed|failed to mmap",
                           re.IGNORECASE)


def is_out_of_memory(exc: BaseException) -> bool:
    """Whether `exc`, or an error that caused it, is an allocation refused: a MemoryError,
    torch.OutOfMemoryError, or an engine's error saying so (torch's RuntimeError, llama.cpp's
    RuntimeError or ValueError). The one test the study worker applies, at load and mid-episode."""
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, MemoryError) or type(e).__name__ == "OutOfMemoryError" or _MEMORY_WORDS.search(str(e)):
            return True
        e = e.__cause__ or e.__context__
    return False


class Backend(ABC):
    """An engine that turns chat messages into a Decision for an action format.

    Subclasses set `name` (engine), `model_name`, `mode` and implement `_decide`. `decide`
    wraps it with timing and the never-raise-for-a-bad-reply rule.

    `remote` engines run the model in another process or machine (a server): the caller's compute
    limits (threads, memory cap) cannot bind it. `profile_options` are the compute-profile options
    the engine takes; `backends.load` drops the others and lists them in `not_applicable`.
    """

    name: str = "backend"
    model_name: str = ""
    mode: str = "constrained"
    remote: bool = False
    profile_options: tuple[str, ...] = ("threads", "n_ctx")
    not_applicable: tuple[str, ...] = ()

    def decide(self, messages: Sequence[Message], action_format: ActionFormat, *,
               max_tokens: int | None = None, temperature: float = 0.0, seed: int | None = None) -> Decision:
        """Ask for one action. A reply that does not parse is a Decision with `error` set."""
        if max_tokens is None:
            max_tokens = action_format.max_tokens if self.mode != "free" else FREE_MAX_TOKENS
        start = time.perf_counter()
        decision = self._decide(list(messages), action_format, max_tokens=int(max_tokens),
                                temperature=float(temperature), seed=seed)
        if decision.latency_s <= 0:
            decision.latency_s = time.perf_counter() - start
        return decision

    @abstractmethod
    def _decide(self, messages: list[Message], fmt: ActionFormat, *, max_tokens: int,
                temperature: float, seed: int | None) -> Decision: ...

    @abstractmethod
    def count_tokens(self, text: str) -> int:
        """Tokens `text` costs in this model's vocabulary (for the agent's context budget)."""

    @property
    @abstractmethod
    def context_length(self) -> int:
        """The context window the backend runs with (tokens)."""

    @abstractmethod
    def describe(self) -> dict[str, Any]:
        """What produced the decisions, for results files: never a secret."""

    def close(self) -> None:
        """Free the model or connection (idempotent)."""

    def __enter__(self) -> "Backend":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.model_name!r} mode={self.mode}>"
