"""The chat history, kept like the paper's and trimmed to the model's context by a token budget.

The system prompt and pinned turns (the few-shot replies, the CoT example) stay while they fit. When
the history outgrows the budget, the oldest unpinned turns go, down to `refill` of the budget at once,
so the kept prefix stays the same for many decisions and the backend's prefix cache keeps hitting.
If the pinned turns alone still overflow (the paper's long few-shot prompts in a 2k on-board
context), the oldest pinned exchanges go next, just enough to fit: without that every later
question would overflow the context and the rest of the episode would coast.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

MESSAGE_OVERHEAD = 6  # template tokens around each message (role markers, separators)


@dataclass
class Turn:
    role: str
    content: str
    tokens: int
    pinned: bool = False


@dataclass
class Conversation:
    """System prompt plus user/assistant turns; `messages()` is what goes to the backend."""

    system: str
    count_tokens: Callable[[str], int]
    budget: int = 4096
    refill: float = 0.5  # each trim re-evaluates what it keeps: lower = rarer, cheaper re-reads, less history
    max_turns: int | None = None
    turns: list[Turn] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._system_tokens = self.count_tokens(self.system) + MESSAGE_OVERHEAD

    def add(self, role: str, content: str, *, pinned: bool = False) -> None:
        """Append a turn (its tokens are counted once, here), then trim if over budget."""
        self.turns.append(Turn(role, content, self.count_tokens(content) + MESSAGE_OVERHEAD, pinned))
        self._trim()

    def pop(self) -> Turn:
        """Withdraw the last turn (a question that got no answer)."""
        return self.turns.pop()

    def shrink(self, factor: float = 0.75) -> None:
        """Lower the budget below what the history holds now and trim to it (the model's context was
        smaller than counted)."""
        self.budget = max(256, int(min(self.budget, self.tokens) * factor))
        self._trim()

    @property
    def tokens(self) -> int:
        """Estimated prompt tokens of the whole conversation."""
        return self._system_tokens + sum(t.tokens for t in self.turns)

    def messages(self) -> list[dict[str, str]]:
        """OpenAI-style messages, system first."""
        return [{"role": "system", "content": self.system}] + [
            {"role": t.role, "content": t.content} for t in self.turns]

    def _unpinned_count(self) -> int:
        return sum(not t.pinned for t in self.turns)

    def _trim(self) -> None:
        over_tokens = self.tokens > self.budget
        over_turns = self.max_turns is not None and self._unpinned_count() > self.max_turns
        if not (over_tokens or over_turns):
            return
        token_goal = self.budget * self.refill if over_tokens else self.budget
        turn_goal = self.max_turns if self.max_turns is not None else len(self.turns)
        # Drop whole exchanges from the front, never the current one (the question now, its reply).
        keep = 2 if self.turns[-1].role == "assistant" else 1
        i = 0
        while i < len(self.turns) - keep and (self.tokens > token_goal or self._unpinned_count() > turn_goal):
            if self.turns[i].pinned:
                i += 1
                continue
            del self.turns[i]
            # Keep roles alternating: the reply of a dropped question goes with it.
            while i < len(self.turns) - keep and self.turns[i].role == "assistant" and not self.turns[i].pinned:
                del self.turns[i]
        # Still over: the pinned turns alone do not fit, so the oldest pinned exchanges go too
        # (only as many as needed: the newest few-shot example is the one closest to now).
        while len(self.turns) > keep and self.tokens > self.budget:
            del self.turns[0]
            while len(self.turns) > keep and self.turns[0].role == "assistant":
                del self.turns[0]
