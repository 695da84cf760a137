"""OpenAI-compatible engine (the official `openai` SDK): OpenAI itself or any local server.

Modes: "tools" (function calling as in the paper, tool_choice forcing the function; the default
constrained mode), "json_schema" (strict structured output), "grammar" (llama.cpp server's
`grammar` field: the GBNF itself), "free" (plain text + the tolerant parser). Timeouts and bounded
retries with backoff are the SDK's.

Which key goes where: with no base_url (OpenAI's API) the key in `api_key_env` (default
$OPENAI_API_KEY); a base_url gets only the key its user names with `api_key_env` (the models.toml
entry that names the host, or `--api-key-env`), else a placeholder: a study file naming a host
cannot make the user's key go there. A key never goes over plain http to a host other than this
machine unless `allow_insecure`, and a base_url carrying credentials itself (`user:pass@`,
`?api_key=`) is refused: keys live in environment variables, which every written file is
redacted of. The key is never logged, described or repr'd.
"""
from __future__ import annotations

import math
import os
import re
import time
from typing import Any
from urllib.parse import urlparse

from backends.base import Backend, BackendError, ContextOverflowError, Decision, Message, parse_reply
from backends.secrets import register_key_variable
from grammars import ActionFormat, ParseError
from grammars.actions import loads_reply
from backends.secrets import redact
import ipaddress

try:
    import openai
except ImportError as exc:  # pragma: no cover - depends on the install
    raise BackendError("the openai backend needs the openai SDK: pip install 'llm-spacecraft-operator[openai]'") from exc

__all__ = ["OpenAIBackend", "MODES"]

MODES = ("tools", "json_schema", "grammar", "free")
NO_KEY = "no-key"  # what a server is sent when it is given no key (the SDK needs a value)
_CREDENTIAL_QUERY = re.compile(r"(?i)(?:^|&)(?:api[_-]?key|apikey|key|token|access[_-]?token|secret|password|sig)=")
# how servers word a prompt over the context (OpenAI, llama-cpp-python, vLLM, llama.cpp's server)
_CONTEXT_WORDS = re.compile(r"context length|context window|maximum context|exceeds? the context|too many tokens", re.I)


class OpenAIBackend(Backend):
    """Chat completions against `base_url` (default: OpenAI's API)."""

    name = "openai"
    remote = True  # the server's own compute, not this process's, runs the model
    profile_options = ("n_ctx",)  # the prompt budget applies; threads belong to the server

    def __init__(self, model: str, *, model_name: str | None = None, mode: str = "constrained",
                 base_url: str | None = None, api_key_env: str | None = None, timeout: float = 30.0,
                 max_retries: int = 2, n_ctx: int | None = None, json_schema_style: str = "auto",
                 allow_insecure: bool = False) -> None:
        mode = "tools" if mode == "constrained" else mode
        if mode not in MODES:
            raise BackendError(f"openai mode must be 'constrained' or one of {', '.join(MODES)}, got {mode!r}")
        self.model, self.model_name, self.mode = model, model_name or model, mode
        self.base_url = base_url
        self.timeout, self.max_retries = float(timeout), int(max_retries)
        self.json_schema_style = json_schema_style
        self._n_ctx = int(n_ctx or 16385)
        key = self._key(base_url, api_key_env, allow_insecure)
        self._client = openai.OpenAI(api_key=key, base_url=base_url, timeout=self.timeout, max_retries=self.max_retries)

    @staticmethod
    def _key(base_url: str | None, api_key_env: str | None, allow_insecure: bool) -> str:
        """The key to send to `base_url` under the rules in the module's docstring (a placeholder: none)."""
        if base_url is not None:
            check_base_url(base_url)
        if base_url is None and api_key_env is None:
            api_key_env = "OPENAI_API_KEY"  # OpenAI's own API: its usual variable
        if api_key_env is None:
            return NO_KEY
        register_key_variable(api_key_env)  # whatever this process writes from now on is redacted of it
        key = os.environ.get(api_key_env)
        url = urlparse(base_url) if base_url is not None else None
        local = url is not None and is_loopback(url.hostname or "")
        if not key:
            if url is None or not local:
                raise BackendError(f"no API key: set {api_key_env} (or give base_url of a local OpenAI-compatible server)")
            return NO_KEY
        if url is not None and url.scheme == "http" and not local and not allow_insecure:
            raise BackendError(f"refusing to send {api_key_env} over plain http to {url.hostname}: use https, or "
                               "--allow-insecure (allow_insecure = true) if that network is yours")
        return key

    @property
    def context_length(self) -> int:
        return self._n_ctx

    def count_tokens(self, text: str) -> int:
        """An upper-side estimate (no local tokenizer for remote models): a token per digit and per
        punctuation mark (the small models' tokenizers split numbers digit by digit), ~3.5 characters
        a token for the rest; within 3% above the SmolLM2, Qwen2.5 and Gemma 3 counts of our prompts."""
        digits = sum(c.isdigit() for c in text)
        marks = sum(not c.isalnum() and not c.isspace() for c in text)
        return max(1, digits + marks + math.ceil((len(text) - digits - marks) / 3.5))

    def describe(self) -> dict[str, Any]:
        return {"backend": self.name, "model": self.model_name, "remote_model": self.model, "base_url": self.base_url,
                "mode": self.mode, "timeout_s": self.timeout, "max_retries": self.max_retries, "n_ctx": self._n_ctx,
                "path": None, "sha256": None, "threads": None, "remote": True,
                "not_applicable": list(self.not_applicable)}

    def close(self) -> None:
        self._client.close()

    def __repr__(self) -> str:
        return f"<OpenAIBackend {self.model_name!r} mode={self.mode} base_url={self.base_url!r}>"

    def _request(self, fmt: ActionFormat) -> dict[str, Any]:
        if fmt.preamble_max_chars and self.mode in ("tools", "json_schema"):
            raise BackendError(f"openai mode {self.mode!r} cannot put free text before the call; use mode 'grammar' "
                               "(a llama.cpp server) or 'free'")
        if self.mode == "tools":
            return {"tools": [fmt.tool], "tool_choice": {"type": "function", "function": {"name": fmt.name}}}
        if self.mode == "json_schema":
            if self.json_schema_style == "llamacpp":  # llama-cpp-python's server: json_object + schema
                return {"response_format": {"type": "json_object", "schema": fmt.json_schema}}
            return {"response_format": {"type": "json_schema",
                                        "json_schema": {"name": fmt.name, "schema": fmt.json_schema, "strict": True}}}
        if self.mode == "grammar":
            return {"extra_body": {"grammar": fmt.gbnf}}
        return {}

    def _where(self) -> str:
        return self.base_url or "the OpenAI API"

    def _decide(self, messages: list[Message], fmt: ActionFormat, *, max_tokens: int, temperature: float,
                seed: int | None) -> Decision:
        start = time.perf_counter()
        kwargs: dict[str, Any] = {"model": self.model, "messages": messages, "max_tokens": max_tokens,
                                  "temperature": temperature, **self._request(fmt)}
        if seed is not None:
            kwargs["seed"] = seed
        try:
            try:
                resp = self._client.chat.completions.create(**kwargs)
            except openai.APIStatusError as exc:
                # llama-cpp-python's server rejects OpenAI's json_schema type (500/422 validation
                # error) but takes {"type": "json_object", "schema": ...}: switch once, remember it.
                if self.mode != "json_schema" or self.json_schema_style != "auto" or exc.status_code not in (400, 422, 500):
                    raise
                self.json_schema_style = "llamacpp"
                kwargs.update(self._request(fmt))
                resp = self._client.chat.completions.create(**kwargs)
        except openai.APITimeoutError:
            raise BackendError(f"{self._where()} did not answer within {self.timeout:g} s "
                               f"({self.max_retries} retries); check the server or raise timeout") from None
        except openai.APIConnectionError as exc:
            raise BackendError(f"cannot connect to {self._where()} ({exc.__cause__ or exc}); is the server running? "
                               "start it (python -m llama_cpp.server --model FILE) or fix base_url") from None
        except openai.AuthenticationError:
            raise BackendError(f"{self._where()} rejected the API key (401); set a valid key in the environment") from None
        except openai.NotFoundError as exc:
            raise BackendError(f"{self._where()} has no model {self.model!r} ({exc.status_code}); fix the model id") from None
        except openai.APIStatusError as exc:
            if _CONTEXT_WORDS.search(_short(exc)):
                raise ContextOverflowError(f"{self._where()} says the prompt is over the model's context "
                                           f"({exc.status_code}: {_short(exc)}); give the server's context as n_ctx") from None
            raise BackendError(f"{self._where()} refused the request ({exc.status_code}: {_short(exc)}); "
                               f"mode {self.mode!r} may be unsupported there, try another mode") from None
        latency = time.perf_counter() - start
        choice = resp.choices[0]
        msg = choice.message
        usage = resp.usage
        prompt_tokens = getattr(usage, "prompt_tokens", 0) or 0
        completion_tokens = getattr(usage, "completion_tokens", 0) or 0
        details = getattr(usage, "prompt_tokens_details", None)
        cached = getattr(details, "cached_tokens", 0) or 0
        if self.mode == "tools":
            calls = [c for c in (msg.tool_calls or []) if getattr(c, "function", None) is not None]
            if not calls:
                text = msg.content or ""
                action, error = None, f"no {fmt.name} tool call in the reply"
            else:
                call = calls[0]
                text = call.function.arguments or ""
                action, error = None, None
                if call.function.name != fmt.name:
                    error = f"called {call.function.name!r}, not {fmt.name!r}"
                else:
                    try:
                        action = fmt.from_arguments(loads_reply(text, "tool arguments are"), strict=True)
                    except ParseError as exc:
                        error = exc.reason
        else:
            text = msg.content or ""
            action, error = parse_reply(fmt, text, free=self.mode == "free")
        if action is None and choice.finish_reason == "length":
            error = f"reply cut at max_tokens={max_tokens}: {error}"
        return Decision(text, action, error, latency, prompt_tokens, cached, completion_tokens,
                        info={"finish_reason": choice.finish_reason})


def is_loopback(host: str) -> bool:
    """Whether `host` is this machine (localhost, 127.0.0.0/8, ::1): a key sent there stays here."""

    if host.lower() in ("localhost", "localhost.localdomain"):
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback or host == "0.0.0.0"
    except ValueError:
        return False


def check_base_url(base_url: str) -> None:
    """A base_url that carries credentials itself is refused (they would be written wherever the URL
    is, and sent wherever a study names it): the key belongs in an environment variable."""

    url = urlparse(base_url)
    if url.scheme not in ("http", "https") or not url.hostname:
        raise BackendError(f"base_url {redact(base_url)!r} is not an http(s) URL with a host, e.g. http://127.0.0.1:8080/v1")
    if url.username is not None or url.password is not None or _CREDENTIAL_QUERY.search(url.query):
        raise BackendError(f"base_url {redact(base_url)} carries credentials; put the key in an environment variable "
                           "and name it with --api-key-env (api_key_env in models.toml)")


def _short(exc: Exception) -> str:
    text = str(getattr(exc, "message", exc))
    return text.splitlines()[0][:200] if text else type(exc).__name__
