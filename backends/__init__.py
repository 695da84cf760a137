"""One interface over three engines; the reply is constrained so an invalid action cannot be generated.

    backend = backends.load("smollm2-135m")                       # a models.toml entry
    backend = backends.load("~/models/mistral.gguf", backend="llamacpp")
    backend = backends.load("smollm2", backend="openai", base_url="http://127.0.0.1:8000/v1", mode="json_schema")
    decision = backend.decide(messages, grammars.action_format("apply_throttle"))

Engines are registered by name (BACKENDS, `backends.engines`) and imported on first use, so a missing extra only
fails when that engine is asked for, with the pip command to fix it.
"""
from __future__ import annotations

import importlib
import os
from pathlib import Path
from typing import Any

from backends import engines
from backends.base import PROFILE_OPTIONS, Backend, BackendError, ContextOverflowError, Decision
from backends.registry import (ModelEntry, adapter_path, checked_digest, fetch_model, get_entry, hf_adapter_path,
                               list_models, load_registry, model_path, models_toml_path, verify_models)

__all__ = ["load", "engine_for", "Backend", "Decision", "BackendError", "ContextOverflowError", "BACKENDS", "register_backend", "backend_class",
           "list_models", "fetch_model", "verify_models", "load_registry", "get_entry", "ModelEntry",
           "models_toml_path"]

# name -> "module:Class": the one table of engines (`backends.engines`); register_backend adds more
BACKENDS = engines.ENGINES


def register_backend(name: str, target: str | type[Backend], *, local: bool = False) -> None:
    """Make `load(..., backend=name)` build `target` (a Backend subclass or "module:Class"), and the
    name valid in models.toml, `--backend` and a study (`backends.engines.register`)."""
    engines.register(name, target, local=local)


def backend_class(name: str) -> type[Backend]:
    """The engine class registered as `name`, importing its module now."""
    if name not in BACKENDS:
        raise BackendError(f"unknown backend {name!r}; choose from {', '.join(BACKENDS)}")
    module, _, cls = BACKENDS[name].partition(":")
    try:
        return getattr(importlib.import_module(module), cls)
    except ImportError as exc:
        extra = engines.EXTRAS.get(name, name)
        raise BackendError(f"backend {name!r} is not installed ({exc.name or exc}); "
                           f"pip install 'llm-spacecraft-operator[{extra}]'") from None


def _from_entry(entry: ModelEntry, backend: str, mode: str, overrides: dict[str, Any]) -> Backend:
    cls = backend_class(backend)
    if backend == "openai":
        remote = overrides.pop("model", None) or entry.model or entry.name
        # the entry's key goes only to the entry's host: another base_url (a study's, the CLI's) gets
        # the key its user names (api_key_env) or none
        other_host = overrides.get("base_url") not in (None, entry.base_url)
        kwargs = {"model_name": entry.name, "mode": mode, "base_url": entry.base_url,
                  "api_key_env": None if other_host else entry.api_key_env, "n_ctx": entry.context_length}
        kwargs.update(overrides)
        return cls(remote, **kwargs)
    if "sha256" in overrides:
        raise BackendError(f"model '{entry.name}' is a models.toml entry: its sha256 is the entry's; --sha256 is for a "
                           "model given by path")
    path = model_path(entry)
    kwargs = {"model_name": entry.name, "mode": mode, "threads": entry.threads, "chat_format": entry.chat_format,
              "n_ctx": entry.n_ctx or min(entry.context_length, 4096), "sha256": entry.sha256}
    if entry.adapter and backend == "llamacpp":
        kwargs.update(lora_path=adapter_path(entry), adapter_sha256=entry.adapter_sha256)
    elif entry.adapter and backend == "hf":
        kwargs.update(adapter=hf_adapter_path(entry))
    kwargs.update(overrides)
    return cls(path, **kwargs)


def engine_for(spec: str | os.PathLike, backend: str | None = None, *, base_url: str | None = None) -> str:
    """The engine name `load(spec, backend=...)` would use, without loading anything."""
    spec_s = str(spec)
    registry = load_registry()
    if spec_s in registry:
        entry = registry[spec_s]
        backend = backend or entry.default_backend
        if backend not in entry.backends and not (backend == "openai" and base_url):
            raise BackendError(f"model '{spec_s}' runs on {', '.join(entry.backends)}, not {backend!r}; "
                               f"pick one of those or add {backend!r} to its 'backends' in {entry.source_file}")
        return backend
    if backend is not None:
        return backend
    if spec_s.endswith(".gguf"):
        return "llamacpp"
    raise BackendError(f"{spec_s!r} is not a model in {models_toml_path()}; name one of "
                       f"{', '.join(registry)} or pass backend='llamacpp'|'hf'|'openai' with a path or model id")


def load(spec: str | os.PathLike, *, backend: str | None = None, mode: str = "constrained", **overrides: Any) -> Backend:
    """A ready backend for `spec`: a models.toml entry name, or a path / model id with `backend`.

    `mode` is "constrained" (grammar or strict schema; default) or "free" (plain text + tolerant
    parser); the openai engine also takes "tools", "json_schema" or "grammar". `overrides` go to
    the engine (n_ctx, threads, impl, base_url, timeout, max_retries, output, ...); compute-profile
    options the engine does not take (threads for a remote model) are dropped and listed in the
    backend's `not_applicable`.
    Raises BackendError (one line: cause and fix) when the backend cannot run.
    """
    spec_s = str(spec)
    backend = engine_for(spec_s, backend, base_url=overrides.get("base_url"))
    cls = backend_class(backend)
    dropped = tuple(k for k in PROFILE_OPTIONS if k in overrides and k not in cls.profile_options)
    for k in dropped:
        overrides.pop(k)
    engine = _build(cls, spec_s, backend, mode, overrides)
    engine.not_applicable = dropped
    return engine


def _build(cls: type[Backend], spec_s: str, backend: str, mode: str, overrides: dict[str, Any]) -> Backend:
    registry = load_registry()
    if backend == "openai" and "sha256" in overrides:
        raise BackendError("--sha256 checks a model file given by path; a served model has no file here")
    if spec_s in registry:
        entry = registry[spec_s]
        if backend == "openai" and entry.is_local:
            overrides.setdefault("model", spec_s)
            entry = ModelEntry(**{**entry.__dict__, "model": overrides["model"], "backends": ("openai",)})
        return _from_entry(entry, backend, mode, overrides)
    if backend == "openai":
        return cls(spec_s, mode=mode, **overrides)
    path = Path(spec_s).expanduser()
    if not path.exists():
        raise BackendError(f"model file not found: {path}; check the path, or use a models.toml entry "
                           f"({', '.join(n for n, e in registry.items() if e.is_local)})")
    # no entry to check it against: the sha256 given (--sha256), else the one recorded on its first use
    digest = checked_digest(path, overrides.pop("sha256", None), what="model")
    if engines.is_local(backend):
        overrides["sha256"] = digest  # described in the results
    return cls(path, mode=mode, **overrides)
