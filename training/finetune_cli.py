"""`agent finetune` and `agent export` (registered through an entry point; agent never imports training)."""
from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path
from typing import Any
from backends.registry import path_sha256
from backends.secrets import redact
from training.export import ExportError, export_adapter, fetch_converter, models_toml_block
from training.finetune import FinetuneConfig, FinetuneError, finetune
import backends


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Add `finetune` and `export` to `agent`; each sets `func(args) -> int`."""
    ft = subparsers.add_parser("finetune", help="fine-tune a local model on a chat dataset (CPU; LoRA or full weights)",
                               description="Train on DIR/train.jsonl, evaluate DIR/validation.jsonl, save to OUT "
                                           "(adapter/, checkpoints/, summary.json). Then `agent export OUT ...`.")
    ft.add_argument("--base", required=True, help="models.toml entry (e.g. smollm2-135m, qwen2.5-coder-0.5b) or a .gguf file")
    ft.add_argument("--data", required=True, help="dataset folder: train.jsonl, validation.jsonl (and manifest.json)")
    ft.add_argument("--out", required=True, help="run folder (checkpoints, adapter, summary.json)")
    ft.add_argument("--method", choices=["lora", "full"], default="lora", help="LoRA adapter (default) or every weight")
    ft.add_argument("--rank", type=int, default=16, help="LoRA rank r over all linear layers (default %(default)s)")
    ft.add_argument("--alpha", type=float, help="LoRA alpha (default 2 x rank)")
    ft.add_argument("--dropout", type=float, default=0.05, help="LoRA dropout (default %(default)s)")
    ft.add_argument("--epochs", type=float, default=1.0)
    ft.add_argument("--max-steps", type=int, default=-1, help="stop after this many optimiser steps (overrides --epochs)")
    ft.add_argument("--lr", type=float, help="peak learning rate, cosine decay (default 2e-4 LoRA, 5e-5 full)")
    ft.add_argument("--batch-size", type=int, default=8)
    ft.add_argument("--grad-accum", type=int, default=1, help="batches per optimiser step")
    ft.add_argument("--max-length", type=int, default=512, help="longer examples are left out (counted in the summary)")
    ft.add_argument("--precision", choices=["fp32", "bf16", "bf16-base"], default="fp32",
                    help="bf16: matmuls autocast to bfloat16; bf16-base: also the frozen base stored in bfloat16 (LoRA)")
    ft.add_argument("--threads", type=int, help="torch CPU threads (default: 2)")
    ft.add_argument("--seed", type=int, default=0)
    ft.add_argument("--eval-steps", type=int, help="evaluate the held-out split every N steps (default: 4 times a run)")
    ft.add_argument("--save-steps", type=int, help="checkpoint every N steps (default: as --eval-steps)")
    ft.add_argument("--logging-steps", type=int, default=5)
    ft.add_argument("--max-train-examples", type=int, help="use only the first N training examples")
    ft.add_argument("--max-eval-examples", type=int, help="use only the first N held-out examples")
    ft.add_argument("--resume", action="store_true", help="go on from the last checkpoint in OUT/checkpoints")
    ft.add_argument("--from-adapter", help="start LoRA from this peft adapter folder (e.g. the last DAgger round's "
                                           "RUN/adapter) instead of zero")
    ft.set_defaults(func=_finetune)

    ex = subparsers.add_parser("export", help="convert a fine-tune to a GGUF LoRA adapter (llama.cpp's converter)",
                               description="Convert RUN/adapter with llama.cpp's convert_lora_to_gguf.py and print "
                                           "(or --register) the models.toml entry that flies it.")
    ex.add_argument("run", nargs="?", help="the folder `agent finetune --out` wrote")
    ex.add_argument("--out", help="the GGUF adapter to write, e.g. adapters/smollm2-135m-mpc.gguf")
    ex.add_argument("--outtype", choices=["f32", "f16", "bf16", "q8_0"], default="q8_0",
                    help="adapter tensor type (default %(default)s: the smallest; same held-out loss as f16 here)")
    ex.add_argument("--checkpoint", help="export OUT/checkpoints/checkpoint-N (give N) instead of the final adapter")
    ex.add_argument("--name", help="models.toml entry name for the tuned model (default: the file's stem)")
    ex.add_argument("--strategy", help="the strategy it was trained for (default: tuned+discrete when its data "
                                       "replied with perform_action, else tuned)")
    ex.add_argument("--description", default="", help="one line for `agent models list`")
    ex.add_argument("--hf-adapter", help="also copy the peft adapter here (float16) for the hf backend")
    ex.add_argument("--register", action="store_true", help="append the entry to the models.toml in force")
    ex.add_argument("--fetch-converter", action="store_true",
                    help="only make llama.cpp's converters present (what scripts/setup.sh runs), then exit")
    ex.set_defaults(func=_export)


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def _finetune(args: argparse.Namespace) -> int:
    cfg = FinetuneConfig(
        base=args.base, data=args.data, out=args.out, method=args.method, lora_rank=args.rank, lora_alpha=args.alpha,
        lora_dropout=args.dropout, epochs=args.epochs, max_steps=args.max_steps, learning_rate=args.lr,
        batch_size=args.batch_size, grad_accum=args.grad_accum, max_length=args.max_length, precision=args.precision,
        threads=args.threads, seed=args.seed, eval_steps=args.eval_steps, save_steps=args.save_steps,
        logging_steps=args.logging_steps, max_train_examples=args.max_train_examples,
        max_eval_examples=args.max_eval_examples, resume=args.resume,
        from_adapter=args.from_adapter)
    try:
        s = finetune(cfg)
    except FinetuneError as exc:
        return _fail(str(exc))
    before = "-" if s["eval_loss_before"] is None else f"{s['eval_loss_before']:.4f}"
    print(f"{s['base']} {s['method']}: {s['steps']} steps ({s['epochs']:.2f} epochs) on {s['train_examples']} examples "
          f"in {s['wall_s']:.0f} s, {s['tokens_per_s']:.0f} tok/s; held-out loss {before} -> {s['eval_loss']:.4f}")
    print(f"saved {s['saved']}; next: agent export {args.out} --out adapters/NAME.gguf --register")
    return 0


def _copy_peft(src: Path, dst: Path) -> None:
    """The peft adapter in float16 (half the bytes; peft casts it back to the base's dtype on load)."""
    from safetensors.torch import load_file, save_file

    dst.mkdir(parents=True, exist_ok=True)
    shutil.copy(src / "adapter_config.json", dst / "adapter_config.json")
    tensors = {k: v.half().contiguous() for k, v in load_file(src / "adapter_model.safetensors").items()}
    save_file(tensors, dst / "adapter_model.safetensors")


def _relative_to(path: Path, folder: Path) -> str:
    try:
        return str(path.resolve().relative_to(folder.resolve()))
    except ValueError:
        return str(path.resolve())


def _trained_for(run: Path) -> str:
    """The strategy whose prompt a run's data was rendered with (its config names the action format)."""
    try:
        fmt = json.loads((run / "config.json").read_text()).get("action_format")
    except (OSError, ValueError):
        fmt = None
    return "tuned+discrete" if fmt == "perform_action" else "tuned"


def _export(args: argparse.Namespace) -> int:
    try:
        if args.fetch_converter:
            print(f"llama.cpp converters in {fetch_converter()}")
            return 0
        if not args.run or not args.out:
            return _fail("give the fine-tune's folder and --out FILE.gguf, e.g. agent export runs/ft --out adapters/NAME.gguf")
        info: dict[str, Any] = export_adapter(args.run, args.out, outtype=args.outtype, checkpoint=args.checkpoint)
    except ExportError as exc:
        return _fail(str(exc))

    toml = backends.models_toml_path()
    out = Path(args.out)
    hf_rel = None
    if args.hf_adapter:
        _copy_peft(Path(info["adapter_dir"]), Path(args.hf_adapter))  # the very adapter just converted
        hf_rel = _relative_to(Path(args.hf_adapter), toml.parent)
    name = args.name or out.stem
    strategy = args.strategy or _trained_for(Path(args.run))

    block = models_toml_block(name, info, adapter_rel=_relative_to(out, toml.parent), hf_adapter_rel=hf_rel,
                              strategy=strategy, description=args.description,
                              hf_adapter_sha256=path_sha256(Path(args.hf_adapter)) if args.hf_adapter else None)
    print(f"wrote {out} ({info['size'] / 1e6:.1f} MB, {info['outtype']}, sha256 {info['sha256']})")
    if args.register:
        if name in backends.load_registry():
            return _fail(f"{toml} already has an entry {name!r}; pick another --name or edit the file")
        with open(toml, "a") as f:
            f.write("\n" + block)
        backends.load_registry()  # fails loudly now, not at the next run, if the entry is wrong
        print(f"registered [models.{name}] in {toml}: agent run --model {name}")
    else:
        print(f"add to {toml}:\n\n{block}")

    (Path(args.run) / "export.json").write_text(redact(json.dumps({**info, "name": name, "entry": block}, indent=2)))
    return 0
