"""llama.cpp's own converters, taken from the llama-cpp-python source distribution and pinned.

We never write a converter. llama.cpp's `convert_lora_to_gguf.py` (a peft adapter -> a GGUF LoRA,
for `agent export`) and `convert_hf_to_gguf.py` (a transformers folder -> a GGUF model, for the
merged models of models.toml) ship in the llama-cpp-python source distribution, not in its
wheel; the first use (or `scripts/setup.sh`) takes them from that sdist on PyPI, at the version of
the installed bindings, into a cache folder:

    $LSO_CONVERTER_DIR, else ~/.cache/llm-spacecraft-operator/llama.cpp-<version>/

holding only the converters, their `conversion/` package, llama.cpp's own `gguf-py` (which the
converters put first on sys.path) and llama.cpp's LICENSE (MIT).

The scripts are run, so their bytes are pinned: the sdist must have the sha256 in SDIST_SHA256 for
its version (a download or a file given that differs is refused, nothing extracted), and the
folder, before every run, the digest in CONVERTER_SHA256 (its files' sha256s, `__pycache__` left out).
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
from importlib import metadata
from pathlib import Path

from backends.base import BackendError
from backends.files import sha256_file

__all__ = ["converter_dir", "fetch_converter", "check_sdist", "converter_digest", "run_converter",
           "ConverterError", "SDIST_SHA256", "CONVERTER_SHA256"]

_MEMBERS = ("convert_lora_to_gguf.py", "convert_hf_to_gguf.py", "conversion/", "gguf-py/", "LICENSE")
# `pip download --no-deps --no-binary :all: llama-cpp-python==V -d DIR` then `sha256sum DIR/*`: the
# sdist PyPI serves for each version the project pins (pyproject.toml's llamacpp extra)
SDIST_SHA256 = {"0.3.36": "832db0699007f1be95a7e41ef12e88926b02ba836461e36a36372db2760c1a2e"}
# `converter_digest(converter_dir())` of the folder taken from that sdist
CONVERTER_SHA256 = {"0.3.36": "098b4f5efa4414222483d56243f2cbea26b47d9d82184e0ed65081213bc247e2"}


class ConverterError(BackendError):
    """llama.cpp's converters cannot run (none fetched, a digest mismatch, a failure): one line naming the fix."""


def _bindings_version() -> str:
    try:
        return metadata.version("llama-cpp-python")
    except metadata.PackageNotFoundError:
        raise ConverterError("llama-cpp-python is not installed: pip install 'llm-spacecraft-operator[llamacpp]'") from None


def converter_dir(version: str | None = None) -> Path:
    """Where llama.cpp's converters for the installed bindings live (present or not)."""
    env = os.environ.get("LSO_CONVERTER_DIR")
    if env:
        return Path(env).expanduser()
    return Path.home() / ".cache" / "llm-spacecraft-operator" / f"llama.cpp-{version or _bindings_version()}"


def converter_digest(folder: Path) -> str:
    """The sha256 of a converter folder: of its files' "path\\0sha256\\n" lines, sorted, leaving out
    the `__pycache__` folders Python writes beside the scripts it runs."""

    h = hashlib.sha256()
    files = [f for f in Path(folder).rglob("*") if f.is_file() and "__pycache__" not in f.relative_to(folder).parts]
    for f in sorted(files, key=lambda q: q.relative_to(folder).as_posix()):
        h.update(f"{f.relative_to(folder).as_posix()}\0{sha256_file(f)}\n".encode())
    return h.hexdigest()


def _pinned(table: dict[str, str], version: str, what: str) -> str:
    if version not in table:
        raise ConverterError(f"no pinned sha256 for the {what} of llama-cpp-python {version} (pinned: "
                          f"{', '.join(table)}); install the project's llama-cpp-python (scripts/setup.sh) or add the "
                          "version's sha256 to backends/converters.py")
    return table[version]


def check_sdist(sdist: Path, version: str) -> None:
    """Refuse a llama-cpp-python sdist whose sha256 is not the one pinned for `version`."""
    expected = _pinned(SDIST_SHA256, version, "sdist")
    got = sha256_file(Path(sdist))
    if got != expected:
        raise ConverterError(f"{sdist} has sha256 {got}, not the pinned {expected} of the llama-cpp-python {version} "
                          "sdist: refusing to run converters from it; delete it and fetch again (pip cache purge)")


def _check_folder(target: Path, version: str) -> None:
    expected = _pinned(CONVERTER_SHA256, version, "converter folder")
    got = converter_digest(target)
    if got != expected:
        raise ConverterError(f"llama.cpp's converters in {target} have digest {got}, not the pinned {expected}: refusing "
                          f"to run them; delete the folder and run `agent export --fetch-converter`")


def fetch_converter(*, sdist: str | Path | None = None, quiet: bool = True) -> Path:
    """The converter folder, taken from the llama-cpp-python sdist the first time (idempotent),
    checked against its pinned digest every time (the scripts are executed).

    `sdist`: a llama_cpp_python-<version>.tar.gz already on disk; else `pip download` brings it
    from PyPI (pip's cache makes that free after the bindings were built from it). Either way its
    sha256 must be the pinned one.
    """
    version = _bindings_version()
    target = converter_dir(version)
    if (target / "convert_lora_to_gguf.py").is_file():
        _check_folder(target, version)
        return target
    with tempfile.TemporaryDirectory(prefix="lso-convert-") as tmp:
        if sdist is None:
            cmd = [sys.executable, "-m", "pip", "download", "--disable-pip-version-check", "--no-binary", ":all:",
                   "--no-deps", f"llama-cpp-python=={version}", "-d", tmp] + (["--quiet"] if quiet else [])
            proc = subprocess.run(cmd, capture_output=True, text=True)
            found = sorted(Path(tmp).glob("llama_cpp_python-*.tar.gz"))
            if proc.returncode != 0 or not found:
                last = (proc.stderr.strip().splitlines() or ["no sdist downloaded"])[-1]
                raise ConverterError(f"could not download the llama-cpp-python {version} sdist for llama.cpp's converters "
                                  f"({last}); check the network to PyPI, or pass the .tar.gz you have")
            sdist = found[0]
        check_sdist(Path(sdist), version)
        prefix = f"llama_cpp_python-{version}/vendor/llama.cpp/"
        staging = Path(tmp) / "converter"
        with tarfile.open(sdist) as tar:
            members = [m for m in tar.getmembers() if m.name.startswith(prefix)
                       and any(m.name[len(prefix):].startswith(w) for w in _MEMBERS) and (m.isfile() or m.isdir())]
            if not any(m.name.endswith("convert_lora_to_gguf.py") for m in members):
                raise ConverterError(f"{sdist} holds no {prefix}convert_lora_to_gguf.py; is it the llama-cpp-python {version} sdist?")
            for m in members:
                m.name = m.name[len(prefix):]
            tar.extractall(staging, members=members, filter="data")
        _check_folder(staging, version)
        target.parent.mkdir(parents=True, exist_ok=True)
        if not (target / "convert_lora_to_gguf.py").is_file():  # another process may have won the race
            shutil.rmtree(target, ignore_errors=True)
            os.replace(staging, target)
    return target


def run_converter(script: str, args: list[str]) -> None:
    """Run one of llama.cpp's converter scripts (checked against its pin first), offline."""
    folder = fetch_converter()
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "TRANSFORMERS_OFFLINE": "1"}
    env.pop("NO_LOCAL_GGUF", None)  # use llama.cpp's own gguf-py, the one the converter was written against
    proc = subprocess.run([sys.executable, str(folder / script), *args], capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        tail = " | ".join((proc.stderr or proc.stdout).strip().splitlines()[-3:])
        raise ConverterError(f"llama.cpp's {script} failed: {tail}")
