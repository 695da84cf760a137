"""A tuned model as one GGUF file: its LoRA adapter merged into the weights, then quantised.

Why: llama.cpp applies a LoRA adapter as extra matrix products beside every weight it adapts (210
of them for SmolLM2's r=16 adapter), which costs a tuned SmolLM2-135M about a quarter of each
decision on one thread (158 against 121 ms p50 merged, `make bench`'s decision table). Merged, the
file runs at the speed of its base.

Why merge into the file the base was re-quantised from: the adapters were trained on the Q4_0
weights, but their change to each weight is far smaller than a Q4_0 step, so re-quantising
"Q4_0 + adapter" to Q4_0 rounds most of it away (32 of 221 greedy replies the same as the
adapter's, in a one-off comparison on one episode's prompts, not kept). Added to the Q4_1 (or
Q4_K_M) weights the Q4_0 file was made from, which lie off the Q4_0 grid, the change survives the
rounding on average (177 of 221 the same there; 42 of 48 in `make bench`'s decision table). `backends.registry` chooses that file by default (`merge_into`).

The steps are library code end to end: transformers de-quantises the GGUF (`gguf_file=`), peft
merges (`merge_and_unload`), llama.cpp's own `convert_hf_to_gguf.py` writes an f32 GGUF
(backends.converters: pinned) and llama.cpp's quantiser makes the final type (backends.quantise).
All run on one CPU thread in float32, so the file is the same bytes on every run (its sha256 is
in models.toml).
"""
from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from backends.base import BackendError
from backends.converters import run_converter
from backends.quantise import quantise

__all__ = ["merge_adapter"]


def merge_adapter(base_gguf: str | Path, peft_dir: str | Path, out: str | Path, quantisation: str) -> None:
    """Write `base_gguf` + the peft adapter in `peft_dir`, merged and quantised to `quantisation`, at `out`."""
    try:
        import torch
        from peft import PeftModel
        from transformers import AutoModelForCausalLM, AutoTokenizer
    except ImportError as exc:
        raise BackendError(f"merging an adapter needs torch, transformers and peft ({exc.name} is missing): "
                           "pip install 'llm-spacecraft-operator[hf,train]'") from None
    base_gguf, out = Path(base_gguf), Path(out)
    # a merge killed midway leaves its work folder (2.5 GB of float32 for the 0.5B): the caller holds
    # the target's lock (backends.registry._making), so any left here is stale
    for stale in out.parent.glob(".merge-*"):
        shutil.rmtree(stale, ignore_errors=True)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # one summation order: the same bytes on every machine and run
    try:
        with tempfile.TemporaryDirectory(prefix=".merge-", dir=out.parent) as tmp:
            folder = Path(tmp) / "hf"
            where = dict(gguf_file=base_gguf.name, local_files_only=True)
            tokenizer = AutoTokenizer.from_pretrained(str(base_gguf.parent), **where)
            model = AutoModelForCausalLM.from_pretrained(str(base_gguf.parent), dtype=torch.float32, **where)
            model = PeftModel.from_pretrained(model, str(peft_dir)).merge_and_unload()
            # de-quantised from a GGUF, transformers marks the model as not serialisable; its weights
            # are plain float32 tensors now, so the mark (and the GGUF's quantisation note) goes
            model.hf_quantizer = None
            if hasattr(model.config, "quantization_config"):
                del model.config.quantization_config
            model.save_pretrained(str(folder))
            tokenizer.save_pretrained(str(folder))
            del model
            f32 = Path(tmp) / "merged-f32.gguf"
            run_converter("convert_hf_to_gguf.py", [str(folder), "--outtype", "f32", "--outfile", str(f32)])
            quantise(f32, out, quantisation, threads=1)
    finally:
        torch.set_num_threads(threads)
