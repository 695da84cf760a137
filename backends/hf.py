"""transformers engine: a local model folder or a GGUF (`gguf_file=`, de-quantised), outlines-constrained.

Never downloads: `local_files_only=True` (and the tests run with HF_HUB_OFFLINE=1).
Constrained output is an outlines output type: `output="regex"` (default) is the GBNF language
as a regular expression, so range and digit limits hold exactly as in llamacpp; `output="json_schema"`
is outlines' JsonSchema of the format (the schema's numeric bounds are then checked by the strict
parser, not by the decoder). Free mode is plain greedy generate + the tolerant parser.
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from backends.base import Backend, BackendError, Decision, Message, parse_reply
from grammars import ActionFormat
from backends.chat import TEMPLATES

try:
    import torch
    import transformers
    from transformers import AutoModelForCausalLM, AutoTokenizer
except ImportError as exc:  # pragma: no cover - depends on the install
    raise BackendError("the hf backend needs torch and transformers: pip install 'llm-spacecraft-operator[hf]'") from exc

__all__ = ["HFBackend"]

OUTPUTS = ("regex", "json_schema")


class HFBackend(Backend):
    """A causal LM in transformers on the CPU; outlines constrains the reply."""

    name = "hf"

    def __init__(self, path: str | os.PathLike, *, model_name: str | None = None, mode: str = "constrained",
                 threads: int | None = None, n_ctx: int | None = None, output: str = "regex",
                 chat_format: str = "gguf", sha256: str | None = None, dtype: str = "float32",
                 adapter: str | os.PathLike | None = None) -> None:
        if mode not in ("constrained", "free"):
            raise BackendError(f"hf mode must be 'constrained' or 'free', got {mode!r}")
        if output not in OUTPUTS:
            raise BackendError(f"hf output must be one of {', '.join(OUTPUTS)}, got {output!r}")
        p = Path(path).expanduser()
        if not p.exists():
            raise BackendError(f"model not found: {p}; give a local model folder or a .gguf file (no hub downloads)")
        self.path, self.mode, self.output, self.sha256 = str(p), mode, output, sha256
        self.model_name = model_name or p.name
        self.threads = int(threads or min(2, os.cpu_count() or 1))
        torch.set_num_threads(self.threads)
        kwargs: dict[str, Any] = {"local_files_only": True}
        folder = p
        if p.is_file():
            folder, kwargs["gguf_file"] = p.parent, p.name
        try:
            self.tokenizer = AutoTokenizer.from_pretrained(str(folder), **kwargs)
            self.model = AutoModelForCausalLM.from_pretrained(str(folder), dtype=getattr(torch, dtype), **kwargs)
        except ImportError as exc:
            raise BackendError(f"transformers cannot load {p}: {exc}; install the [hf] extra (gguf, accelerate)") from None
        except (OSError, ValueError) as exc:
            raise BackendError(f"transformers cannot load {p} ({str(exc).splitlines()[0]}); "
                               "is it a model folder or a GGUF of a supported architecture?") from None
        self.adapter = str(adapter) if adapter else None
        if self.adapter:
            self.model = self._with_adapter(self.model, self.adapter)
        self.model.eval()
        if not getattr(self.tokenizer, "chat_template", None):
            self.tokenizer.chat_template = TEMPLATES.get(chat_format, TEMPLATES["chatml"])
        cfg = self.model.config
        self._n_ctx = int(n_ctx or min(getattr(cfg, "max_position_embeddings", 4096) or 4096, 4096))
        self._outlines_model = None
        self._output_types: dict[tuple, Any] = {}

    @staticmethod
    def _with_adapter(model: Any, adapter: str) -> Any:
        """The base with a peft LoRA adapter merged in (merged: no extra matmuls per token)."""
        try:
            from peft import PeftModel
        except ImportError:
            raise BackendError("a tuned model on the hf backend needs peft: pip install 'llm-spacecraft-operator[train]'") from None
        try:
            return PeftModel.from_pretrained(model, adapter).merge_and_unload()
        except (OSError, ValueError, KeyError, RuntimeError) as exc:
            raise BackendError(f"peft could not apply the adapter {adapter} ({str(exc).splitlines()[0]}); "
                               "was it trained on this base model?") from None

    @property
    def context_length(self) -> int:
        return self._n_ctx

    def count_tokens(self, text: str) -> int:
        return len(self.tokenizer(text, add_special_tokens=False)["input_ids"])

    def describe(self) -> dict[str, Any]:
        return {"backend": self.name, "model": self.model_name, "path": self.path, "sha256": self.sha256,
                "threads": self.threads, "n_ctx": self._n_ctx, "mode": self.mode, "output": self.output,
                "transformers": transformers.__version__, **({"adapter": self.adapter} if self.adapter else {})}

    def close(self) -> None:
        self.model = None  # type: ignore[assignment]
        self._outlines_model = None

    def _output_type(self, fmt: ActionFormat) -> Any:
        key = (fmt.key, self.output)
        if key not in self._output_types:
            from outlines.types import JsonSchema, Regex

            self._output_types[key] = Regex(fmt.regex) if self.output == "regex" else JsonSchema(fmt.json_schema)
        return self._output_types[key]

    def _outlines(self) -> Any:
        if self._outlines_model is None:
            try:
                import outlines
            except ImportError as exc:
                raise BackendError("constrained hf decoding needs outlines: pip install 'llm-spacecraft-operator[hf]'") from exc
            self._outlines_model = outlines.from_transformers(self.model, self.tokenizer)
        return self._outlines_model

    def _decide(self, messages: list[Message], fmt: ActionFormat, *, max_tokens: int, temperature: float,
                seed: int | None) -> Decision:
        if self.model is None:
            raise BackendError("this hf backend was closed; load it again")
        start = time.perf_counter()
        prompt = self.tokenizer.apply_chat_template(messages, tokenize=False, add_generation_prompt=True)
        n_prompt = self.count_tokens(prompt)
        if seed is not None:
            torch.manual_seed(seed)
        gen: dict[str, Any] = {"max_new_tokens": max_tokens}
        if temperature > 0:
            gen.update(do_sample=True, temperature=temperature)
        else:
            gen.update(do_sample=False)
        with torch.inference_mode():
            if self.mode == "constrained":
                text = self._outlines()(prompt, self._output_type(fmt), **gen)
            else:
                ids = self.tokenizer(prompt, return_tensors="pt", add_special_tokens=False)
                out = self.model.generate(**ids, pad_token_id=self.tokenizer.eos_token_id, **gen)
                text = self.tokenizer.decode(out[0, ids["input_ids"].shape[1]:], skip_special_tokens=True)
        action, error = parse_reply(fmt, text, free=self.mode == "free")
        return Decision(text, action, error, time.perf_counter() - start, n_prompt, 0, self.count_tokens(text))
