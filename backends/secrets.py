"""API keys come from the environment and are never written: `redact` is applied to every string
on its way to a file or a log (transcripts, results, reports, error lines).

Which variables hold keys: OPENAI_API_KEY, every `api_key_env` of the models.toml in force, and
any variable an engine registered at run time. Their values are replaced wherever they appear,
whatever their shape, and so is anything shaped like a credential: an auth header's value
(`Authorization`, `Proxy-Authorization`, `x-api-key`, `api-key`, `x-auth-token`), a bearer token,
an OpenAI-style `sk-...` key, a URL's `user:password@`, and a key in a query (`?api_key=`,
`key=`, `token=`, `access_token=`, `secret=`, `password=`).
"""
from __future__ import annotations

import os
import re

__all__ = ["redact", "secrets", "key_variables", "register_key_variable", "MARK"]

MARK = "[redacted]"
_REGISTERED = {"OPENAI_API_KEY"}
_SHAPES = [
    # Authorization: Bearer xyz / "authorization": "Basic xyz" / x-api-key: xyz / "api-key": "xyz"
    re.compile(r"(?i)((?:proxy-)?authorization[\"']?\s*[:=]\s*[\"']?)(?:(?:bearer|basic|token)\s+)?[^\s\"',;}]+"),
    re.compile(r"(?i)((?<![\w-])(?:x-)?(?:api-key|auth-token)[\"']?\s*[:=]\s*[\"']?)[^\s\"',;}]+"),
    re.compile(r"(?i)(\bbearer\s+)[A-Za-z0-9._~+/=-]{8,}"),
    re.compile(r"()\bsk-[A-Za-z0-9_-]{16,}"),
    # scheme://user:password@host (and a token as the user: scheme://token@host)
    re.compile(r"(?i)(\b[a-z][a-z0-9+.-]*://)[^\s/@\"'<>]+@"),
    # ?api_key=... &key=... token=... in a URL or a line of text
    re.compile(r"(?i)((?<![\w-])(?:api[_-]?key|apikey|key|token|access[_-]?token|auth[_-]?token|secret|password|passwd)=)"
               r"[^\s&#\"',;}]+"),
]
_CHEAP = ("authorization", "bearer", "sk-", "api-key", "auth-token", "://", "key=", "token=", "secret=", "password=",
          "passwd=")
MIN_LENGTH = 8  # shorter values would redact ordinary words


def register_key_variable(name: str) -> None:
    """Treat the value of environment variable `name` as a secret from now on (this process)."""
    _REGISTERED.add(name)


def key_variables() -> set[str]:
    """Every environment variable known to hold a key."""
    names = set(_REGISTERED)
    try:
        from backends.registry import load_registry

        names |= {e.api_key_env for e in load_registry().values()}
    except Exception:  # noqa: BLE001 - a broken models.toml must not stop redaction of the rest
        pass
    return names


def secrets() -> list[str]:
    """The current values of the key variables, longest first (so no key is half-replaced)."""
    values = {v for k in key_variables() if (v := os.environ.get(k)) and len(v) >= MIN_LENGTH}
    return sorted(values, key=len, reverse=True)


def redact(text: str, values: list[str] | None = None) -> str:
    """`text` with every key value (default: `secrets()`) and every credential-shaped string replaced."""
    for v in secrets() if values is None else values:
        if v in text:
            text = text.replace(v, MARK)
    low = text.lower()
    if any(word in low for word in _CHEAP):  # cheap test first: this runs per record
        for shape in _SHAPES:
            text = shape.sub(lambda m: m.group(1) + MARK + ("@" if m.group(0).endswith("@") else ""), text)
    return text
