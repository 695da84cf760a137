"""A rich progress bar for the transformers Trainer: step, loss, held-out loss, tokens/s, ETA.

Tokens/s counts the non-padding tokens of the training batches over the time spent in training
steps (evaluations and checkpoint writes excluded), so it is the figure to size a run with.

On a terminal it is a live bar; in a log file (a background run) it prints one line per logging
step instead, so `tail -f` shows the same figures.
"""
from __future__ import annotations

import time
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from transformers import TrainerCallback

__all__ = ["RichProgress"]


class RichProgress(TrainerCallback):
    """Trainer callback; also keeps the last figures (`loss`, `eval_loss`, `tokens_per_s`) for the summary."""

    def __init__(self, console: Console | None = None, description: str = "fine-tune") -> None:
        self.console = console or Console(stderr=True)
        self.description = description
        self.progress: Progress | None = None
        self.task: Any = None
        self.loss: float | None = None
        self.eval_loss: float | None = None
        self.eval_exact: float | None = None  # held-out replies reproduced exactly (greedy)
        self.tokens_per_s: float | None = None
        self._t0 = 0.0
        self._tokens0 = 0
        self._step0 = 0
        self._step_s = 0.0
        self._step_t = 0.0

    def _fields(self) -> dict[str, str]:
        return {"loss": "-" if self.loss is None else f"{self.loss:.4f}",
                "eval": "-" if self.eval_loss is None else f"{self.eval_loss:.4f}",
                "exact": "-" if self.eval_exact is None else f"{100 * self.eval_exact:.0f}%",
                "tps": "-" if self.tokens_per_s is None else f"{self.tokens_per_s:.0f}"}

    def on_train_begin(self, args, state, control, **kwargs):
        self._t0, self._tokens0, self._step0 = time.perf_counter(), state.num_input_tokens_seen, state.global_step
        if self.console.is_terminal:
            self.progress = Progress(
                TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                TextColumn("loss {task.fields[loss]}  eval {task.fields[eval]} (exact {task.fields[exact]})  "
                           "{task.fields[tps]} tok/s"),
                TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(), console=self.console)
            self.progress.start()
            self.task = self.progress.add_task(self.description, total=state.max_steps, completed=state.global_step,
                                               **self._fields())

    def on_step_begin(self, args, state, control, **kwargs):
        self._step_t = time.perf_counter()

    def on_step_end(self, args, state, control, **kwargs):
        self._step_s += time.perf_counter() - self._step_t
        if self._step_s > 0:
            self.tokens_per_s = (state.num_input_tokens_seen - self._tokens0) / self._step_s
        if self.progress is not None:
            self.progress.update(self.task, completed=state.global_step, **self._fields())

    def on_log(self, args, state, control, logs=None, **kwargs):
        logs = logs or {}
        if "loss" in logs:
            self.loss = float(logs["loss"])
        if "eval_loss" in logs:
            self.eval_loss = float(logs["eval_loss"])
        if "eval_reply_exact" in logs:
            self.eval_exact = float(logs["eval_reply_exact"])
        if self.progress is not None:
            self.progress.update(self.task, **self._fields())
        elif not self._t0 and "eval_loss" in logs:
            self.console.print(f"held-out loss before training {self.eval_loss:.4f}, replies exact {self._fields()['exact']}",
                               highlight=False)
        elif "loss" in logs or "eval_loss" in logs:
            f = self._fields()
            elapsed = time.perf_counter() - self._t0
            done = max(state.global_step - self._step0, 1)
            eta = (state.max_steps - state.global_step) * elapsed / done
            self.console.print(f"step {state.global_step}/{state.max_steps}  loss {f['loss']}  eval {f['eval']} (exact {f['exact']})  "
                               f"{f['tps']} tok/s  elapsed {elapsed:.0f} s  ETA {eta:.0f} s", highlight=False)

    def on_train_end(self, args, state, control, **kwargs):
        if self.progress is not None:
            self.progress.update(self.task, completed=state.global_step, **self._fields())
            self.progress.stop()
            self.progress = None
