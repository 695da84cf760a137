"""llama.cpp engine (llama-cpp-python): GGUF files on the CPU, with the lowest latency we found.

Two decoding paths, same prompt and same grammar language:
- impl="fast" (default): our own decode loop. The prompt suffix that differs from the tokens
  already in the KV cache is evaluated (the rest is reused: `cached_tokens`); text the grammar
  forces (`{"throttle": [`, `, `, `]}`, the rest of a word) is appended without sampling, in the
  same batch as the next evaluation; at a real choice only the grammar's allowed tokens are
  compared (cached masks, backends.constrain).
- impl="llguidance": the same loop with llguidance (the constraint engine inside llama.cpp) in place
  of ours: its forced tokens (`compute_ff_tokens`, which leaves a run's last token open where a
  longer one could follow, as ours does) and its token masks. On the tuned SmolLM2 it writes the
  same 48 of 48 greedy replies as ours and spends 4.1 ms of a decision outside the model against
  ours' 1.8 ms (`make bench`, decision table, one run), so ours stays the default; this path keeps
  the comparison live.
- impl="baseline": `create_chat_completion(grammar=LlamaGrammar)`, the plain path the issue
  measured, kept so the benchmark can show the ratio in one run.
"""
from __future__ import annotations

import contextlib
import ctypes
import io
import os
import time
import warnings
from typing import Any

import numpy as np

from backends.base import Backend, BackendError, ContextOverflowError, Decision, Message, parse_reply
from backends.chat import template_for
from backends.constrain import TokenConstraint, greedy_tokenize
from grammars import ActionFormat

try:
    import llama_cpp
    from llama_cpp import Llama, LlamaGrammar
    from llama_cpp.llama_chat_format import Jinja2ChatFormatter
except ImportError as exc:  # pragma: no cover - depends on the install
    raise BackendError("the llamacpp backend needs llama-cpp-python: pip install 'llm-spacecraft-operator[llamacpp]'") from exc

__all__ = ["LlamaCppBackend"]

IMPLS = ("fast", "llguidance", "baseline")


class LlamaCppBackend(Backend):
    """A GGUF model in llama.cpp; one instance keeps one KV cache across decisions."""

    name = "llamacpp"

    def __init__(self, path: str | os.PathLike, *, model_name: str | None = None, mode: str = "constrained",
                 n_ctx: int | None = None, threads: int | None = None, chat_format: str = "gguf",
                 impl: str = "fast", seed: int = 0, flash_attn: bool = True, n_batch: int = 512,
                 sha256: str | None = None, lora_path: str | os.PathLike | None = None,
                 adapter_sha256: str | None = None, verbose: bool = False) -> None:
        if mode not in ("constrained", "free"):
            raise BackendError(f"llamacpp mode must be 'constrained' or 'free', got {mode!r}")
        if impl not in IMPLS:
            raise BackendError(f"llamacpp impl must be one of {', '.join(IMPLS)}, got {impl!r}")
        self.path = str(path)
        if not os.path.isfile(self.path):
            raise BackendError(f"model file not found: {self.path}; check the path or run `agent models fetch NAME`")
        self.model_name = model_name or os.path.basename(self.path)
        self.mode, self.impl, self.sha256 = mode, impl, sha256
        self.lora_path, self.adapter_sha256 = (str(lora_path) if lora_path else None), adapter_sha256
        if self.lora_path and not os.path.isfile(self.lora_path):
            raise BackendError(f"LoRA adapter not found: {self.lora_path}; check the path or the entry's 'adapter' field")
        self.threads = int(threads or min(2, os.cpu_count() or 1))
        self._n_ctx = int(n_ctx or 4096)
        # The bindings map llama.cpp's log levels one off (its WARN prints as an error even when
        # verbose=False): a LoRA adapter on a repacked Q4_0 file would print 210 "fallback to CPU"
        # lines at every load. Held back unless verbose, and quoted if the load fails.
        chatter = io.StringIO()
        try:
            with contextlib.nullcontext() if verbose else contextlib.redirect_stderr(chatter):
                self.llm = Llama(self.path, n_ctx=self._n_ctx, n_threads=self.threads, n_threads_batch=self.threads,
                                 n_batch=n_batch, n_ubatch=n_batch, seed=seed, flash_attn=flash_attn,
                                 lora_path=self.lora_path, verbose=verbose)
        except (ValueError, RuntimeError, OSError) as exc:
            what = f"{self.path} with adapter {self.lora_path}" if self.lora_path else self.path
            said = " | ".join(chatter.getvalue().strip().splitlines()[-3:])
            raise BackendError(f"llama.cpp could not load {what} ({exc}{'; llama.cpp said: ' + said if said else ''}); "
                               f"is it a GGUF file (and a LoRA GGUF made for this base)? run `agent models verify`") from None
        self.vocab = llama_cpp.llama_model_get_vocab(self.llm.model)
        self.chat_format = chat_format
        try:
            template = template_for(chat_format, self.llm.metadata)
        except ValueError as exc:
            raise BackendError(f"{self.model_name}: {exc}") from None
        eos, bos = self.llm.token_eos(), self.llm.token_bos()
        self._formatter = Jinja2ChatFormatter(
            template=template, eos_token=self._token_text(eos), bos_token=self._token_text(bos),
            stop_token_ids=[eos])
        self.llm.chat_handler = self._formatter.to_chat_handler()
        self._add_bos = bool(llama_cpp.llama_vocab_get_add_bos(self.vocab)) and bos >= 0
        self._texts: list[str | None] | None = None
        self._lookup: dict[str, int] | None = None
        self._constraints: dict[tuple, TokenConstraint] = {}
        self._grammars: dict[tuple, LlamaGrammar] = {}
        self._eog = {t for t in range(self.llm.n_vocab()) if llama_cpp.llama_vocab_is_eog(self.vocab, t)}
        self._eog_ids = np.array(sorted(self._eog), dtype=np.int64)
        self._llg: Any = None  # llguidance's tokenizer for this vocabulary (impl="llguidance"), made on first use
        self._llg_grammars: dict[tuple, str] = {}

    # --- Backend interface ----------------------------------------------------------------------
    @property
    def context_length(self) -> int:
        return self._n_ctx

    def count_tokens(self, text: str) -> int:
        return len(self.llm.tokenize(text.encode("utf-8"), add_bos=False, special=True))

    def describe(self) -> dict[str, Any]:
        info = {"backend": self.name, "model": self.model_name, "path": self.path, "sha256": self.sha256,
                "threads": self.threads, "n_ctx": self._n_ctx, "mode": self.mode, "impl": self.impl,
                "chat_format": self.chat_format}
        if self.lora_path:
            info.update(adapter=self.lora_path, adapter_sha256=self.adapter_sha256)
        return info

    def close(self) -> None:
        llm = getattr(self, "llm", None)
        if llm is not None:
            llm.close()
            self.llm = None  # type: ignore[assignment]

    def reset_cache(self) -> None:
        """Forget the KV cache (the next decision evaluates its whole prompt: a cold start)."""
        self.llm.reset()  # n_tokens = 0: the next eval overwrites the KV cache from position 0

    # --- prompt and vocabulary ------------------------------------------------------------------
    def _token_text(self, token: int) -> str:
        if token < 0:
            return ""
        return self.llm._model.token_get_text(token)

    def prompt_text(self, messages: list[Message]) -> str:
        return self._formatter(messages=messages).prompt

    def prompt_tokens(self, messages: list[Message]) -> list[int]:
        text = self.prompt_text(messages)
        toks = self.llm.tokenize(text.encode("utf-8"), add_bos=False, special=True)
        if self._add_bos and (not toks or toks[0] != self.llm.token_bos()):
            toks = [self.llm.token_bos()] + toks
        return toks

    def _piece(self, token: int) -> bytes:
        buf = ctypes.create_string_buffer(64)
        n = llama_cpp.llama_token_to_piece(self.vocab, token, buf, 64, 0, False)
        return buf.raw[:n] if n > 0 else b""

    def token_texts(self) -> list[str | None]:
        """Each token's text if it is plain ASCII (None for special, byte and non-ASCII tokens)."""
        if self._texts is None:
            texts: list[str | None] = []
            for t in range(self.llm.n_vocab()):
                raw = self._piece(t)
                texts.append(raw.decode("ascii") if raw and raw.isascii() and t not in self._eog else None)
            self._texts = texts
            self._lookup = {}
            for i, s in enumerate(texts):
                if s is not None and s not in self._lookup:
                    self._lookup[s] = i
        return self._texts

    def _constraint(self, fmt: ActionFormat) -> TokenConstraint:
        c = self._constraints.get(fmt.key)
        if c is None:
            c = self._constraints[fmt.key] = TokenConstraint(fmt.program, self.token_texts())
        return c

    def _forced_tokens(self, text: str) -> list[int]:
        toks = self.llm.tokenize(text.encode("ascii"), add_bos=False, special=False)
        if b"".join(self._piece(t) for t in toks) == text.encode("ascii"):
            return toks
        self.token_texts()
        return greedy_tokenize(text, self._lookup or {})

    def _forced_run(self, prog: Any, tc: TokenConstraint, state: Any, forced: str) -> tuple[list[int], str]:
        """The tokens to append for text the grammar forces, and the text they spell.

        The run's last token is left to the model when a choice follows (token healing): the
        tokenizers merge a forced piece with the choice after it (` [-` and ` -` are single tokens
        in SmolLM2, Gemma 3 and Qwen2.5, and `[-0.54, -0.84` is never tokenised as ` [`, `-`), so
        forcing ` [` or ` ` and asking for a lone `-` next kept constrained calls positive (in one
        SmolLM2 flight, all 282 negative components its lines named). Left open, the choice offers
        ` [` and ` [-` alike, and only tokens that start with the text it replaces (it may extend
        the run, never split it). A run that ends the reply, or that no token extends, is forced
        whole.
        """
        toks = self._forced_tokens(forced)
        if not toks or prog.is_final(prog.walk(state, forced)):
            return toks, forced
        done = forced[:len(forced) - len(self._piece(toks[-1]))]
        if len(tc.covering(prog.walk(state, done), forced[len(done):])) <= 1:
            return toks, forced  # no token extends the run: nothing to choose
        return toks[:-1], done

    def reply_tokens(self, text: str, fmt: ActionFormat) -> list[int]:
        """The tokens the constrained decoder emits when its reply is `text` (what a fine-tune trains on).

        The same walk as `_constrained_loop`: text the grammar forces is tokenised as it is appended
        there (its last token left to the choice that follows, see `_forced_run`), and at each real
        choice the allowed token spelling the longest next piece of `text` is taken, so `[-0.5`
        comes out as the tokenizer writes it (` [-`, `0`, ...). Raises ValueError when the grammar
        cannot produce `text`.
        """
        prog, tc = fmt.program, self._constraint(fmt)
        state, pos, out = prog.initial, 0, []
        while True:
            forced, heal = prog.forced(state), ""
            if forced:
                if not text.startswith(forced, pos):
                    raise ValueError(f"{text!r} is not a {fmt.name} reply: expected {forced!r} at character {pos}")
                toks, done = self._forced_run(prog, tc, state, forced)
                heal = forced[len(done):]
                out.extend(toks)
                pos += len(done)
                state = prog.walk(state, done)
            if prog.is_final(state):
                break
            ids = tc.covering(state, heal) if heal else tc.allowed(state)
            best = max((int(t) for t in ids if text.startswith(tc.texts[t], pos)),
                       key=lambda t: len(tc.texts[t]), default=None)
            if best is None:
                raise ValueError(f"{text!r} is not a {fmt.name} reply: the grammar cannot continue at character {pos}")
            out.append(best)
            pos += len(tc.texts[best])
            state = tc.advance(state, best)
        if pos != len(text):
            raise ValueError(f"{text!r} is not a {fmt.name} reply: {text[pos:]!r} follows a complete action")
        return out

    # --- decoding -----------------------------------------------------------------------------
    def _reuse_prefix(self, tokens: list[int]) -> int:
        """Keep the longest cached prefix of `tokens` (at least one token is left to evaluate)."""
        n = min(self.llm.n_tokens, len(tokens) - 1)
        if n <= 0:
            self.llm.n_tokens = 0
            return 0
        have = self.llm.input_ids[:n]
        diff = np.nonzero(have != np.asarray(tokens[:n], dtype=have.dtype))[0]
        lcp = int(diff[0]) if len(diff) else n
        self.llm.n_tokens = lcp
        return lcp

    def _logits(self) -> np.ndarray:
        ptr = llama_cpp.llama_get_logits_ith(self.llm.ctx, -1)
        return np.ctypeslib.as_array(ptr, shape=(self.llm.n_vocab(),))

    @staticmethod
    def _choose(logits: np.ndarray, ids: np.ndarray | None, temperature: float, rng: np.random.Generator) -> int:
        sub = logits if ids is None else logits[ids]
        if temperature <= 0:
            k = int(np.argmax(sub))
        else:
            z = sub.astype(np.float64) / temperature
            p = np.exp(z - z.max())
            k = int(rng.choice(len(p), p=p / p.sum()))
        return k if ids is None else int(ids[k])

    def _decide(self, messages: list[Message], fmt: ActionFormat, *, max_tokens: int, temperature: float,
                seed: int | None) -> Decision:
        if self.llm is None:
            raise BackendError("this llamacpp backend was closed; load it again")
        start = time.perf_counter()
        tokens = self.prompt_tokens(messages)
        if len(tokens) + max_tokens > self._n_ctx:
            raise ContextOverflowError(f"prompt is {len(tokens)} tokens + {max_tokens} to generate, over "
                                       f"n_ctx={self._n_ctx}; shorten the history or raise n_ctx")
        if self.impl == "baseline":
            return self._decide_baseline(messages, tokens, fmt, max_tokens, temperature, seed, start)
        rng = np.random.default_rng(seed)
        cached = self._reuse_prefix(tokens)
        batch = tokens[cached:]
        if self.mode == "free":
            text, n_gen, n_forced, truncated = self._free_loop(batch, max_tokens, temperature, rng)
        elif self.impl == "llguidance":
            text, n_gen, n_forced, truncated = self._llguidance_loop(batch, fmt, max_tokens, temperature, rng)
        else:
            text, n_gen, n_forced, truncated = self._constrained_loop(batch, fmt, max_tokens, temperature, rng)
        action, error = parse_reply(fmt, text, free=self.mode == "free")
        if action is None and truncated:
            error = f"reply cut at max_tokens={max_tokens}: {error}"
        return Decision(text, action, error, time.perf_counter() - start, len(tokens), cached, n_gen,
                        forced_tokens=n_forced)

    def _constrained_loop(self, batch: list[int], fmt: ActionFormat, max_tokens: int, temperature: float,
                          rng: np.random.Generator) -> tuple[str, int, int, bool]:
        prog, tc = fmt.program, self._constraint(fmt)
        state, parts, n_gen, n_forced = prog.initial, [], 0, 0
        heal = ""  # the forced text left to the next choice, which must start with it

        def force(state):
            nonlocal n_forced, heal
            s = prog.forced(state)
            if not s:
                return state
            toks, done = self._forced_run(prog, tc, state, s)
            heal = s[len(done):]
            if not done:
                return state
            batch.extend(toks)
            n_forced += len(toks)
            parts.append(done)
            return prog.walk(state, done)

        state = force(state)
        while not prog.is_final(state):
            if n_gen >= max_tokens:
                return "".join(parts), n_gen, n_forced, True
            self.llm.eval(batch)
            ids = tc.covering(state, heal) if heal else tc.allowed(state)
            heal = ""
            tok = self._choose(self._logits(), ids, temperature, rng)
            batch = [tok]
            n_gen += 1
            parts.append(tc.texts[tok] or "")
            state = force(tc.advance(state, tok))
        # forced tail tokens are not evaluated: nothing reads their logits (the cache simply ends earlier)
        return "".join(parts), n_gen + n_forced, n_forced, False

    def _llguidance_loop(self, batch: list[int], fmt: ActionFormat, max_tokens: int, temperature: float,
                         rng: np.random.Generator) -> tuple[str, int, int, bool]:
        """`_constrained_loop` with llguidance's matcher for the grammar (the same GBNF text)."""
        try:
            import llguidance
            import llguidance.llamacpp
        except ImportError:
            raise BackendError("impl='llguidance' needs llguidance: pip install 'llguidance==1.9.1'") from None
        if self._llg is None:
            with warnings.catch_warnings():  # it reads each token's attributes by a name llama-cpp-python deprecates
                warnings.simplefilter("ignore", DeprecationWarning)
                self._llg = llguidance.llamacpp.lltokenizer_from_vocab(self.vocab)  # ~0.4 s, once
        grammar = self._llg_grammars.get(fmt.key)
        if grammar is None:
            grammar = self._llg_grammars[fmt.key] = llguidance.grammar_from("gbnf", fmt.gbnf)
        matcher = llguidance.LLMatcher(self._llg, grammar)
        n_vocab = self.llm.n_vocab()
        mask = np.zeros((n_vocab + 31) // 32, dtype=np.int32)
        out: list[int] = []
        n_gen = n_forced = 0
        while True:
            forced = matcher.compute_ff_tokens()
            if forced:
                matcher.consume_tokens(forced)
                batch.extend(forced)
                out.extend(forced)
                n_forced += len(forced)
            if matcher.is_error():
                raise BackendError(f"llguidance stopped the reply: {matcher.get_error()}")
            if matcher.is_stopped():
                break
            matcher.unsafe_compute_mask_ptr(mask.ctypes.data, mask.nbytes)
            ids = np.flatnonzero(np.unpackbits(mask.view(np.uint8), bitorder="little")[:n_vocab])
            ids = ids[~np.isin(ids, self._eog_ids)]
            if not len(ids):  # only the end of the reply is left (its forced tail is not evaluated)
                break
            if n_gen >= max_tokens:
                return self.llm.detokenize(out).decode("utf-8", "replace"), n_gen, n_forced, True
            self.llm.eval(batch)
            tok = self._choose(self._logits(), ids, temperature, rng)
            matcher.consume_token(tok)
            out.append(tok)
            batch = [tok]
            n_gen += 1
        return self.llm.detokenize(out).decode("utf-8", "replace"), n_gen + n_forced, n_forced, False

    def _free_loop(self, batch: list[int], max_tokens: int, temperature: float,
                   rng: np.random.Generator) -> tuple[str, int, int, bool]:
        out: list[int] = []
        while len(out) < max_tokens:
            self.llm.eval(batch)
            tok = self._choose(self._logits(), None, temperature, rng)
            if tok in self._eog:
                return self.llm.detokenize(out).decode("utf-8", "replace"), len(out), 0, False
            out.append(tok)
            batch = [tok]
        return self.llm.detokenize(out).decode("utf-8", "replace"), len(out), 0, True

    def _decide_baseline(self, messages: list[Message], tokens: list[int], fmt: ActionFormat, max_tokens: int,
                         temperature: float, seed: int | None, start: float) -> Decision:
        n = min(self.llm.n_tokens, len(tokens))
        have = self.llm.input_ids[:n]
        diff = np.nonzero(have != np.asarray(tokens[:n], dtype=have.dtype))[0]
        cached = int(diff[0]) if len(diff) else n
        grammar = None
        if self.mode == "constrained":
            grammar = self._grammars.get(fmt.key)
            if grammar is None:
                grammar = self._grammars[fmt.key] = LlamaGrammar.from_string(fmt.gbnf, verbose=False)
        out = self.llm.create_chat_completion(messages=messages, grammar=grammar, temperature=temperature,
                                              max_tokens=max_tokens, seed=seed if seed is not None else 0)
        text = out["choices"][0]["message"]["content"] or ""
        usage = out.get("usage", {})
        action, error = parse_reply(fmt, text, free=self.mode == "free")
        if action is None and out["choices"][0].get("finish_reason") == "length":
            error = f"reply cut at max_tokens={max_tokens}: {error}"
        return Decision(text, action, error, time.perf_counter() - start, int(usage.get("prompt_tokens", len(tokens))),
                        cached, int(usage.get("completion_tokens", 0)))
