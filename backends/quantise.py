"""Re-quantise a GGUF file with llama.cpp's own quantiser (the one in the llama-cpp-python bindings).

Why: prompt tokens are most of an on-board decision's cost, and llama.cpp's CPU kernels are not
equally fast for every type. On this project's AVX-512 CPU, SmolLM2-135M as Q4_0 (repacked into
llama.cpp's interleaved layout at load) reads a 52-token prompt in 79 ms on one thread, against
223 ms for the Q4_1 file it ships as. A models.toml entry with `quantise_from` is made this way,
once, from its source entry's file; the result is byte-for-byte reproducible (same sha256 with
1 or 2 threads), so it is checked like any other model file.
"""
from __future__ import annotations

import logging
from pathlib import Path

from backends.base import BackendError

__all__ = ["quantise", "ftype_of"]


def ftype_of(quantisation: str) -> int:
    """llama.cpp's file-type number for a name such as "Q4_0" or "Q8_0"."""
    import llama_cpp

    value = getattr(llama_cpp, f"LLAMA_FTYPE_MOSTLY_{quantisation.upper()}", None)
    if not isinstance(value, int):
        known = sorted(n.removeprefix("LLAMA_FTYPE_MOSTLY_") for n in dir(llama_cpp) if n.startswith("LLAMA_FTYPE_MOSTLY_"))
        raise BackendError(f"llama.cpp has no quantisation {quantisation!r}; choose from {', '.join(known)}")
    return value


def quantise(src: str | Path, dst: str | Path, quantisation: str, *, threads: int = 0) -> None:
    """Write `src` re-quantised to `quantisation` at `dst` (an already quantised source is allowed)."""
    import llama_cpp

    params = llama_cpp.llama_model_quantize_default_params()
    params.ftype = ftype_of(quantisation)
    params.allow_requantize = True
    params.nthread = threads
    log = logging.getLogger("llama-cpp-python")  # the bindings' log filter: drop the per-tensor lines
    level = log.level
    log.setLevel(logging.CRITICAL)  # its WARN maps to ERROR in the bindings (one level off)
    try:
        rc = llama_cpp.llama_model_quantize(str(src).encode(), str(dst).encode(), params)
    finally:
        log.setLevel(level)
    if rc != 0:
        raise BackendError(f"llama.cpp could not quantise {src} to {quantisation} (return code {rc}); "
                           f"check that the file is a GGUF model and that {Path(dst).parent} is writable")
