"""An engine out of memory mid-episode: torch's allocator refusing (a RuntimeError, not a
MemoryError, and with no address-space cap at all, as on a GPU) is one `out_of_memory` row for the
episode it struck and `out_of_memory` for the rest of the batch, which is not flown again: not an
`error` row per episode, each loading and failing the same way."""
from __future__ import annotations

from typing import Any

import pytest

import backends
from comparison.running.study import Job, Profile
from comparison.running.worker import run_batch
from backends.base import Backend, Decision
from grammars import ActionFormat
from grammars.actions import ThrottleAction

torch = pytest.importorskip("torch", reason="the hf extra is not installed (make setup installs it)")


class TorchHungry(Backend):
    """An engine whose second decision asks torch's CPU allocator for 256 TiB, as a model whose
    activations outgrow the machine would: the allocator's own refusal, nothing imitated."""

    name = "torch-hungry"
    remote = True  # flown in this process: no core pinning, no cap
    profile_options = ()
    calls = 0

    def __init__(self, path: Any, **options: Any) -> None:
        self.model_name = "torch-hungry"

    def _decide(self, messages: list, fmt: ActionFormat, *, max_tokens: int, temperature: float,
                seed: int | None) -> Decision:
        type(self).calls += 1
        if type(self).calls >= 2:
            torch.empty(1 << 46, dtype=torch.float32)  # 256 TiB: RuntimeError "can't allocate memory"
        return Decision('{"throttle": [0.5, 0, 0]}', ThrottleAction((0.5, 0.0, 0.0)), None, 0.01, 10, 0, 5)

    def count_tokens(self, text: str) -> int:
        return len(text) // 4 + 1

    @property
    def context_length(self) -> int:
        return 8192

    def describe(self) -> dict[str, Any]:
        return {"backend": self.name, "model": self.model_name}


def test_torch_out_of_memory_mid_episode_is_out_of_memory_once_and_the_batch_flies_no_more(tmp_path, monkeypatch):
    monkeypatch.setenv("LSO_MODEL_CACHE", str(tmp_path / "cache"))
    monkeypatch.setitem(backends.BACKENDS, "torch-hungry", f"{__name__}:TorchHungry")
    model = tmp_path / "weights.bin"
    model.write_bytes(b"\0" * 1024)
    profile = Profile(name="gpu", threads=1, memory_gib=0.0, n_ctx=8192, latency="none")  # no cap: torch says so
    jobs = [Job(scenario="pe1_e1_i3", seed=s, strategy="compact", profile=profile, model=str(model),
                backend="torch-hungry", env={"episode_timeout": 30.0}).to_dict() for s in range(3)]
    records: list[dict[str, Any]] = []
    TorchHungry.calls = 0
    run_batch({"jobs": jobs, "out_dir": str(tmp_path / "out"), "study": "oom"}, records.append)
    assert [r["status"] for r in records] == ["out_of_memory"] * 3
    assert records[0]["error"].startswith("RuntimeError: [enforce fail at alloc_cpu.cpp")
    assert "DefaultCPUAllocator: can't allocate memory" in records[0]["error"]
    assert [r["error"] for r in records[1:]] == ["an earlier episode of this model ran out of memory"] * 2
    assert TorchHungry.calls == 2  # the first decision flew, the second ran out; no later episode tried again
