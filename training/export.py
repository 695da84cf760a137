"""A fine-tune as llama.cpp flies it: the peft adapter converted by llama.cpp's own converter
(`convert_lora_to_gguf.py`, fetched and pinned by backends.converters)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from backends.converters import (CONVERTER_SHA256, SDIST_SHA256, ConverterError, check_sdist, converter_dir,
                                 converter_digest, fetch_converter, run_converter)
from backends.registry import sha256_file

__all__ = ["converter_dir", "fetch_converter", "check_sdist", "converter_digest", "export_adapter",
           "models_toml_block", "ExportError", "OUTTYPES", "SDIST_SHA256", "CONVERTER_SHA256"]

OUTTYPES = ("f32", "f16", "bf16", "q8_0")
ExportError = ConverterError  # the export's own refusals and the converters' are one kind of error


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
    run_converter("convert_lora_to_gguf.py", [str(adapter), "--base", str(run / "base"),
                                               "--outfile", str(out), "--outtype", outtype])
    return {"path": str(out), "size": out.stat().st_size, "sha256": sha256_file(out), "outtype": outtype,
            "base": summary["base"], "base_gguf": summary["base_gguf"], "adapter_dir": str(adapter)}


def models_toml_block(name: str, info: dict[str, Any], *, adapter_rel: str, hf_adapter_rel: str | None = None,
                      strategy: str = "tuned", description: str = "", hf_adapter_sha256: str | None = None) -> str:
    """The [models.NAME] entry that makes `agent run --model NAME` fly an exported adapter."""
    lines = [f'[models."{name}"]' if "." in name else f"[models.{name}]",
             f'description = "{description or name}"', f'base = "{info["base"]}"',
             f'adapter = "{adapter_rel}"', f'adapter_sha256 = "{info["sha256"]}"']
    if hf_adapter_rel:
        lines.append(f'hf_adapter = "{hf_adapter_rel}"')
        if hf_adapter_sha256:  # the folder checked like the GGUF adapter
            lines.append(f'hf_adapter_sha256 = "{hf_adapter_sha256}"')
    lines.append(f'strategy = "{strategy}"')
    return "\n".join(lines) + "\n"
