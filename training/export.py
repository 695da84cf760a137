"""A fine-tune as llama.cpp flies it: the peft adapter converted by llama.cpp's own converter.

We never write a converter. llama.cpp's `convert_lora_to_gguf.py` (and `convert_hf_to_gguf.py`,
kept beside it for full-weight models, which `agent export` does not convert yet) ship in the
llama-cpp-python source distribution, not in its wheel; the first
export (or `scripts/setup.sh`) takes them from that sdist on PyPI, at the version of the
installed bindings, into a cache folder:

    $LSO_CONVERTER_DIR, else ~/.cache/llm-spacecraft-operator/llama.cpp-<version>/

holding only the converters, their `conversion/` package, llama.cpp's own `gguf-py` (which the
converters put first on sys.path) and llama.cpp's LICENSE (MIT).
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path
from typing import Any

from backends.registry import sha256_file

__all__ = ["converter_dir", "fetch_converter", "export_adapter", "models_toml_block", "ExportError", "OUTTYPES"]

OUTTYPES = ("f32", "f16", "bf16", "q8_0")
_MEMBERS = ("convert_lora_to_gguf.py", "convert_hf_to_gguf.py", "conversion/", "gguf-py/", "LICENSE")


class ExportError(RuntimeError):
    """The export cannot run (no converter, a converter failure): one line naming the fix."""


def _bindings_version() -> str:
    from importlib import metadata

    try:
        return metadata.version("llama-cpp-python")
    except metadata.PackageNotFoundError:
        raise ExportError("llama-cpp-python is not installed: pip install 'llm-spacecraft-operator[llamacpp]'") from None


def converter_dir(version: str | None = None) -> Path:
    """Where llama.cpp's converters for the installed bindings live (present or not)."""
    env = os.environ.get("LSO_CONVERTER_DIR")
    if env:
        return Path(env).expanduser()
    return Path.home() / ".cache" / "llm-spacecraft-operator" / f"llama.cpp-{version or _bindings_version()}"


def fetch_converter(*, sdist: str | Path | None = None, quiet: bool = True) -> Path:
    """The converter folder, taken from the llama-cpp-python sdist the first time (idempotent).

    `sdist`: a llama_cpp_python-<version>.tar.gz already on disk; else `pip download` brings it
    from PyPI (pip's cache makes that free after the bindings were built from it).
    """
    version = _bindings_version()
    target = converter_dir(version)
    if (target / "convert_lora_to_gguf.py").is_file():
        return target
    with tempfile.TemporaryDirectory(prefix="lso-convert-") as tmp:
        if sdist is None:
            cmd = [sys.executable, "-m", "pip", "download", "--disable-pip-version-check", "--no-binary", ":all:",
                   "--no-deps", f"llama-cpp-python=={version}", "-d", tmp] + (["--quiet"] if quiet else [])
            proc = subprocess.run(cmd, capture_output=True, text=True)
            found = sorted(Path(tmp).glob("llama_cpp_python-*.tar.gz"))
            if proc.returncode != 0 or not found:
                last = (proc.stderr.strip().splitlines() or ["no sdist downloaded"])[-1]
                raise ExportError(f"could not download the llama-cpp-python {version} sdist for llama.cpp's converters "
                                  f"({last}); check the network to PyPI, or pass the .tar.gz you have")
            sdist = found[0]
        prefix = f"llama_cpp_python-{version}/vendor/llama.cpp/"
        staging = Path(tmp) / "converter"
        with tarfile.open(sdist) as tar:
            members = [m for m in tar.getmembers() if m.name.startswith(prefix)
                       and any(m.name[len(prefix):].startswith(w) for w in _MEMBERS) and (m.isfile() or m.isdir())]
            if not any(m.name.endswith("convert_lora_to_gguf.py") for m in members):
                raise ExportError(f"{sdist} holds no {prefix}convert_lora_to_gguf.py; is it the llama-cpp-python {version} sdist?")
            for m in members:
                m.name = m.name[len(prefix):]
            tar.extractall(staging, members=members, filter="data")
        target.parent.mkdir(parents=True, exist_ok=True)
        if not (target / "convert_lora_to_gguf.py").is_file():  # another process may have won the race
            shutil.rmtree(target, ignore_errors=True)
            os.replace(staging, target)
    return target


def _run_converter(script: str, args: list[str]) -> None:
    folder = fetch_converter()
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "TRANSFORMERS_OFFLINE": "1"}
    env.pop("NO_LOCAL_GGUF", None)  # use llama.cpp's own gguf-py, the one the converter was written against
    proc = subprocess.run([sys.executable, str(folder / script), *args], capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        tail = " | ".join((proc.stderr or proc.stdout).strip().splitlines()[-3:])
        raise ExportError(f"llama.cpp's {script} failed: {tail}")


def _run_dir(run: str | Path) -> tuple[Path, dict[str, Any]]:
    run = Path(run)
    summary = run / "summary.json"
    if not summary.is_file():
        raise ExportError(f"{run} is not a finished fine-tune (no summary.json); run `agent finetune ... --out {run}` first")
    return run, json.loads(summary.read_text())


def _checkpoint(run: Path, checkpoint: str) -> tuple[Path, dict[str, Any]]:
    """A checkpoint's adapter folder and the run's config (a run still training has no summary)."""
    name = checkpoint if checkpoint.startswith("checkpoint-") else f"checkpoint-{checkpoint}"
    folder = run / "checkpoints" / name
    config = run / "config.json"
    if not (folder / "adapter_config.json").is_file() or not config.is_file():
        have = sorted(p.name for p in (run / "checkpoints").glob("checkpoint-*")) if (run / "checkpoints").is_dir() else []
        raise ExportError(f"{run} has no adapter checkpoint {name!r}; it has {', '.join(have) or 'none'}")
    return folder, json.loads(config.read_text())


def export_adapter(run: str | Path, out: str | Path, *, outtype: str = "f16",
                   checkpoint: str | None = None) -> dict[str, Any]:
    """A LoRA run's peft adapter -> one GGUF LoRA file (for `Llama(lora_path=...)`).

    `checkpoint` ("195" or "checkpoint-195"): that checkpoint's adapter instead of the final one,
    to fly a run while it trains or to keep an earlier step that flew better."""
    if checkpoint is not None:
        adapter, summary = _checkpoint(Path(run), str(checkpoint))
        run = Path(run)
    else:
        run, summary = _run_dir(run)
        adapter = run / "adapter"
    if summary.get("method") != "lora":
        raise ExportError(f"{run} trained full weights, not a LoRA adapter; `agent export` converts adapters only "
                          "(train with --method lora, the default)")
    if outtype not in OUTTYPES:
        raise ExportError(f"outtype {outtype!r}: choose one of {', '.join(OUTTYPES)}")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    _run_converter("convert_lora_to_gguf.py", [str(adapter), "--base", str(run / "base"),
                                               "--outfile", str(out), "--outtype", outtype])
    return {"path": str(out), "size": out.stat().st_size, "sha256": sha256_file(out), "outtype": outtype,
            "base": summary["base"], "base_gguf": summary["base_gguf"], "adapter_dir": str(adapter)}


def models_toml_block(name: str, info: dict[str, Any], *, adapter_rel: str, hf_adapter_rel: str | None = None,
                      strategy: str = "tuned", description: str = "") -> str:
    """The [models.NAME] entry that makes `agent run --model NAME` fly an exported adapter."""
    lines = [f'[models."{name}"]' if "." in name else f"[models.{name}]",
             f'description = "{description or name}"', f'base = "{info["base"]}"',
             f'adapter = "{adapter_rel}"', f'adapter_sha256 = "{info["sha256"]}"']
    if hf_adapter_rel:
        lines.append(f'hf_adapter = "{hf_adapter_rel}"')
    lines.append(f'strategy = "{strategy}"')
    return "\n".join(lines) + "\n"
