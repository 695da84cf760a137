"""Fine-tuning throughput on this CPU: training tokens/s by model, method and precision.

    python -m benchmarks training [--data DIR] [--rounds N] [--only smollm2-135m]

One training step (forward, backward, AdamW update) on the same examples (8 by default) of the dataset, as
`agent finetune` runs it (LoRA r=16 on all linear layers, or every weight), for each variant in
turn, `rounds` times round-robin after a warm-up, so that a change of machine load hits every
variant alike: compare rows of one model within one run. The median step gives tokens/s; the
load average is printed with each model.
"""
from __future__ import annotations

import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.toy_dataset import write_dataset

VARIANTS = [("lora", "fp32"), ("lora", "bf16"), ("lora", "bf16-base"), ("full", "fp32"), ("full", "bf16")]
MODELS = ("smollm2-135m", "qwen2.5-coder-0.5b")


def _batch(data: Path, base: str, n: int = 8):
    from training.finetune import Encoder, PadCollator, dataset_format, read_split, resolve_base

    gguf, chat_format, _ = resolve_base(base)
    rows = read_split(data, "train")[:n]
    fmt = dataset_format(data, rows[0]["messages"][-1]["content"])
    enc = Encoder(gguf, chat_format)
    examples = [enc.encode(r["messages"], fmt) for r in rows]
    pad = enc.pad
    enc.close()
    return gguf, PadCollator(pad)(examples)


def _variant(gguf: Path, method: str, precision: str):
    import torch

    from training.finetune import FinetuneConfig, _prepare, load_model

    model = _prepare(load_model(gguf, precision), FinetuneConfig(base="", data="", out="", method=method))
    model.train()
    params = [p for p in model.parameters() if p.requires_grad]
    return model, torch.optim.AdamW(params, lr=1e-5), sum(p.numel() for p in params)


def _step(model, opt, batch, precision: str) -> float:
    import torch

    start = time.perf_counter()
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision != "fp32"):
        loss = model(**batch).loss
    loss.backward()
    opt.step()
    opt.zero_grad(set_to_none=True)
    return time.perf_counter() - start


def run(data: Path, models=MODELS, variants=VARIANTS, rounds: int = 3, threads: int = 2, batch_size: int = 8) -> list[dict]:
    import torch

    torch.set_num_threads(threads)
    rows = []
    for base in models:
        gguf, batch = _batch(data, base, batch_size)
        tokens = int(batch["attention_mask"].sum())
        load0 = os.getloadavg()[0]
        built = {}
        for v in variants:
            if base != "smollm2-135m" and v[0] == "full":
                continue  # 0.5B x AdamW state in fp32 is 8 GB: not a CPU run we recommend
            built[v] = _variant(gguf, *v)
            _step(built[v][0], built[v][1], batch, v[1])  # warm-up (kernel selection, allocations)
        times = {v: [] for v in built}
        for _ in range(rounds):
            for v, (model, opt, _) in built.items():
                times[v].append(_step(model, opt, batch, v[1]))
        load1 = os.getloadavg()[0]
        for v, ts in times.items():
            med = statistics.median(ts)
            rows.append({"base": base, "method": v[0], "precision": v[1], "trainable": built[v][2],
                         "step_s": med, "tokens": tokens, "tokens_per_s": tokens / med, "load": (load0, load1)})
            print(format_row(rows[-1]), flush=True)
        del built
    return rows


def format_row(r: dict) -> str:
    return (f"| {r['base']} | {r['method']} | {r['precision']} | {r['trainable'] / 1e6:.1f}M | {r['step_s']:.2f} s | "
            f"{r['tokens_per_s']:.0f} | {r['load'][0]:.1f} / {r['load'][1]:.1f} |")


def main(argv: list[str]) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m benchmarks training")
    p.add_argument("--data", help="dataset folder (default: a toy one flown by the predictive baseline)")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--only", help="comma-separated base names")
    p.add_argument("--batch", type=int, default=8, help="examples per step (default %(default)s)")
    p.add_argument("--variants", help="comma-separated method:precision, e.g. lora:fp32,lora:bf16 (default: all)")
    a = p.parse_args(argv)
    data = Path(a.data) if a.data else None
    if data is None:
        data = write_dataset(Path(tempfile.mkdtemp()) / "toy")
    models = [m for m in MODELS if not a.only or m in a.only.split(",")]
    variants = [tuple(v.split(":")) for v in a.variants.split(",")] if a.variants else VARIANTS
    print(f"training step throughput, {a.threads} torch threads, {time.strftime('%Y-%m-%d %H:%M')}, "
          f"batch of {a.batch} examples; median of {a.rounds} round-robin steps")
    print("| base | method | precision | trainable | step | train tok/s | load before / after |")
    print("|---|---|---|---|---|---|---|")
    run(data, models, variants, rounds=a.rounds, threads=a.threads, batch_size=a.batch)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
