"""Fine-tune a models.toml base model on a chat dataset, on the CPU: LoRA (default) or full weights.

    summary = finetune(FinetuneConfig(base="qwen2.5-coder-0.5b", data="datasets/mpc", out="runs/ft"))

Why the pieces are what they are:
- The base weights are the very GGUF that llama.cpp flies (transformers loads it with `gguf_file=`,
  de-quantised), so a LoRA adapter learns on top of the quantised weights it will run with.
- Every example is tokenised by llama.cpp itself (`LlamaCppBackend.prompt_tokens` for the prompt,
  `reply_tokens` for the reply, token by token as the constrained decoder emits it): the training
  tokens are the inference tokens, not a near copy made by another tokenizer. The loss is on the
  reply tokens (and the end-of-turn token) only.
- The training loop is transformers' Trainer: checkpoints, `resume`, a fixed seed, evaluation of
  the held-out split, and our rich progress bar as a callback.
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from backends import BackendError
from backends.llamacpp import LlamaCppBackend
from backends.secrets import redact
from grammars import action_format
from training.progress import RichProgress
import backends

__all__ = ["FinetuneConfig", "finetune", "Encoder", "resolve_base", "read_split", "dataset_format", "FinetuneError"]

METHODS = ("lora", "full")
# fp32; bf16 = fp32 weights, matmuls autocast to bfloat16 (AMX/AVX-512 BF16); bf16-base = also the frozen
# base weights stored in bfloat16 (LoRA only: full training would round its updates away)
PRECISIONS = ("fp32", "bf16", "bf16-base")
SPLITS = ("train", "validation")


class FinetuneError(ValueError):
    """Bad input to a fine-tune (dataset, base model, options): one line naming the fix."""


@dataclass
class FinetuneConfig:
    """Everything a run depends on; written to OUT/config.json so a run can be told apart and resumed."""

    base: str
    data: str
    out: str
    method: str = "lora"
    lora_rank: int = 16
    lora_alpha: float | None = None  # None: 2 x rank
    lora_dropout: float = 0.05
    epochs: float = 1.0
    max_steps: int = -1
    learning_rate: float | None = None  # None: 2e-4 for LoRA, 5e-5 for full weights
    batch_size: int = 8
    grad_accum: int = 1
    warmup_ratio: float = 0.03
    weight_decay: float = 0.0
    max_length: int = 512
    precision: str = "fp32"
    threads: int | None = None
    seed: int = 0
    eval_steps: int | None = None  # None: 4 evaluations a run
    save_steps: int | None = None  # None: as eval_steps
    logging_steps: int = 5
    max_train_examples: int | None = None
    max_eval_examples: int | None = None
    resume: bool = False
    from_adapter: str | None = None  # a peft adapter folder to go on from (a DAgger round), LoRA only
    extra: dict[str, Any] = field(default_factory=dict)

    def check(self) -> None:
        if self.method not in METHODS:
            raise FinetuneError(f"method {self.method!r}: choose {' or '.join(METHODS)}")
        if self.precision not in PRECISIONS:
            raise FinetuneError(f"precision {self.precision!r}: choose {' or '.join(PRECISIONS)}")
        for name in ("lora_rank", "batch_size", "grad_accum", "max_length"):
            if getattr(self, name) < 1:
                raise FinetuneError(f"{name} {getattr(self, name)}: give a positive integer")
        if self.precision == "bf16-base" and self.method == "full":
            raise FinetuneError("precision bf16-base keeps the frozen base in bfloat16: LoRA only; use bf16 for full weights")
        if self.from_adapter is not None:
            if self.method != "lora":
                raise FinetuneError("--from-adapter starts a LoRA run from an adapter: use --method lora")
            if not (Path(self.from_adapter) / "adapter_config.json").is_file():
                raise FinetuneError(f"--from-adapter {self.from_adapter}: no adapter_config.json there; give a peft "
                                    "adapter folder, e.g. runs/ft/adapter")
        if self.epochs <= 0 and self.max_steps <= 0:
            raise FinetuneError("give a positive --epochs or --max-steps")

    @property
    def lr(self) -> float:
        return self.learning_rate if self.learning_rate is not None else (2e-4 if self.method == "lora" else 5e-5)


# --- base model and tokens ----------------------------------------------------------------------

def resolve_base(base: str) -> tuple[Path, str, str]:
    """(GGUF path, chat_format, name) of a models.toml entry or a GGUF file."""

    registry = backends.load_registry()
    if base in registry:
        entry = registry[base]
        if entry.base:
            raise FinetuneError(f"{base!r} is already a tuned model (of {entry.base!r}); fine-tune its base instead")
        if "llamacpp" not in entry.backends:
            raise FinetuneError(f"{base!r} has no GGUF file (backends {', '.join(entry.backends)}); pick a local model")
        return backends.registry.model_path(entry), entry.chat_format, base
    path = Path(base).expanduser()
    if path.suffix == ".gguf" and path.is_file():
        return path, "gguf", path.stem
    local = [n for n, e in registry.items() if e.is_local and not e.base]
    raise FinetuneError(f"base {base!r} is neither a models.toml entry nor a .gguf file; name one of {', '.join(local)}")


class Encoder:
    """Chat examples -> input_ids / labels, with llama.cpp's own tokens (see the module docstring)."""

    def __init__(self, gguf: Path, chat_format: str = "gguf") -> None:
        self.backend = LlamaCppBackend(gguf, chat_format=chat_format, n_ctx=512, threads=1)
        self.end = self.backend.llm.token_eos()
        self.pad = self.end

    def prompt(self, messages: list[dict[str, str]]) -> list[int]:
        return self.backend.prompt_tokens(messages)

    def encode(self, messages: list[dict[str, str]], fmt: Any) -> dict[str, list[int]]:
        """The prompt (no loss) then the reply as the decoder emits it plus the end-of-turn token (loss)."""
        if not messages or messages[-1].get("role") != "assistant":
            raise FinetuneError("an example's last message must be the assistant's reply")
        prompt = self.prompt(messages[:-1])
        reply = self.backend.reply_tokens(messages[-1]["content"], fmt) + [self.end]
        return {"input_ids": prompt + reply, "labels": [-100] * len(prompt) + reply}

    def close(self) -> None:
        self.backend.close()


# --- dataset ------------------------------------------------------------------------------------

def read_split(data: str | Path, split: str) -> list[dict[str, Any]]:
    """DIR/{split}.jsonl through Hugging Face `datasets`, each row checked for the chat shape."""
    path = Path(data) / f"{split}.jsonl"
    if not path.is_file():
        raise FinetuneError(f"no {path}; a dataset folder holds train.jsonl and validation.jsonl "
                            "(`agent dataset build ... --out DIR` writes them)")
    import datasets

    datasets.disable_progress_bars()
    try:
        rows = datasets.load_dataset("json", data_files=str(path), split="train")
    except Exception as exc:  # datasets wraps JSON errors in several types
        raise FinetuneError(f"{path} is not JSON lines of {{\"messages\": [...]}} ({str(exc).splitlines()[0]})") from None
    if "messages" not in rows.column_names:
        raise FinetuneError(f"{path}: rows need a 'messages' list (OpenAI chat fine-tuning format), got columns {rows.column_names}")
    out = list(rows)
    if not out:
        raise FinetuneError(f"{path} has no examples")
    return out


def dataset_format(data: str | Path, first_reply: str) -> Any:
    """The action format the replies are written in: the manifest's, else the one the first reply parses as."""

    manifest = Path(data) / "manifest.json"
    name = None
    if manifest.is_file():
        name = json.loads(manifest.read_text()).get("action_format")
    reasoning = '"reasoning"' in first_reply
    names = [name] if name else ["apply_throttle", "perform_action"]
    for n in names:
        try:
            fmt = action_format(n, reasoning=reasoning)
            fmt.parse(first_reply)
            return fmt
        except Exception:
            continue
    raise FinetuneError(f"the first reply {first_reply[:80]!r} is not a {' or '.join(names)} reply as the grammar writes it")


def _encode_split(encoder: Encoder, rows: list[dict[str, Any]], fmt: Any, max_length: int, split: str) -> tuple[list[dict], int]:
    out, dropped = [], 0
    for i, row in enumerate(rows):
        try:
            ex = encoder.encode(row["messages"], fmt)
        except ValueError as exc:
            raise FinetuneError(f"{split}.jsonl line {i + 1}: {exc}") from None
        if len(ex["input_ids"]) > max_length:
            dropped += 1
            continue
        out.append(ex)
    return out, dropped


class PadCollator:
    """Right-pads a batch: pad id for inputs, -100 for labels (ignored by the loss), 0 in the mask."""

    def __init__(self, pad_id: int) -> None:
        self.pad_id = pad_id

    def __call__(self, features: list[dict[str, list[int]]]) -> dict[str, Any]:
        import torch

        n = max(len(f["input_ids"]) for f in features)
        ids = [f["input_ids"] + [self.pad_id] * (n - len(f["input_ids"])) for f in features]
        labels = [f["labels"] + [-100] * (n - len(f["labels"])) for f in features]
        mask = [[1] * len(f["input_ids"]) + [0] * (n - len(f["input_ids"])) for f in features]
        return {"input_ids": torch.tensor(ids), "labels": torch.tensor(labels), "attention_mask": torch.tensor(mask)}


def argmax_logits(logits: Any, labels: Any) -> Any:
    """Keep only each position's greedy token for the metrics (the logits themselves are vocab-wide)."""
    return logits.argmax(dim=-1)


def reply_metrics(eval_pred: Any) -> dict[str, float]:
    """Held-out replies the model reproduces exactly when it decodes greedily (every reply token its
    top choice given the ones before), and the share of reply tokens it gets right. The loss says
    how sure it is; this says what it would fly."""
    preds, labels = np.asarray(eval_pred.predictions), np.asarray(eval_pred.label_ids)
    target = labels[:, 1:]
    guess = preds[:, :-1][:, : target.shape[1]]
    mask = target != -100
    right = (guess == target) | ~mask
    rows = mask.any(axis=1)
    return {"reply_exact": float(right.all(axis=1)[rows].mean()) if rows.any() else float("nan"),
            "token_accuracy": float((guess == target)[mask].mean()) if mask.any() else float("nan")}


# --- the run --------------------------------------------------------------------------------------

def load_model(gguf: Path, precision: str = "fp32") -> Any:
    """The base in transformers from its GGUF, de-quantised (no hub: local files only)."""
    import torch
    from transformers import AutoModelForCausalLM
    from transformers.utils import logging as hf_logging

    import transformers.modeling_gguf_pytorch_utils as gguf_utils

    hf_logging.disable_progress_bar()
    bar, gguf_utils.tqdm = gguf_utils.tqdm, lambda items, **_: items  # the de-quantising loop's own tqdm bar
    try:
        model = AutoModelForCausalLM.from_pretrained(str(gguf.parent), gguf_file=gguf.name, local_files_only=True,
                                                     dtype=torch.float32)
    except (OSError, ValueError) as exc:
        raise FinetuneError(f"transformers cannot load {gguf} ({str(exc).splitlines()[0]}); "
                            "is it a GGUF of an architecture transformers knows?") from None
    finally:
        gguf_utils.tqdm = bar
    # The tensors are plain floats now; the GGUF marker would only make Trainer refuse to train them.
    if any(not p.is_floating_point() for p in model.parameters()):
        raise FinetuneError(f"transformers kept {gguf.name}'s weights packed (GGUF kernels); training needs them de-quantised")
    model.hf_quantizer, model.is_quantized = None, False
    if precision == "bf16-base":
        model = model.to(torch.bfloat16)
    if hasattr(model.config, "quantization_config"):
        del model.config.quantization_config
    if not model.config.architectures:
        model.config.architectures = [type(model).__name__]  # llama.cpp's converters read the architecture here
    return model


def _prepare(model: Any, cfg: FinetuneConfig) -> Any:
    if cfg.method == "full":
        return model
    from peft import LoraConfig, PeftModel, get_peft_model

    if cfg.from_adapter:  # its own rank and targets; trained on from where it stopped
        return PeftModel.from_pretrained(model, cfg.from_adapter, is_trainable=True)
    lora = LoraConfig(r=cfg.lora_rank, lora_alpha=cfg.lora_alpha or 2 * cfg.lora_rank, lora_dropout=cfg.lora_dropout,
                      target_modules="all-linear", task_type="CAUSAL_LM")
    return get_peft_model(model, lora)


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")

    tmp.write_text(redact(json.dumps(data, indent=2, default=str)))
    os.replace(tmp, path)


def finetune(cfg: FinetuneConfig, *, console: Any = None) -> dict[str, Any]:
    """Train, evaluate the held-out split, save the adapter (or weights); returns the summary it writes.

    OUT/adapter (peft) or OUT/model (full weights), OUT/base (the base's config, for the GGUF
    converter), OUT/checkpoints (resumable), OUT/summary.json.
    """
    cfg.check()
    out = Path(cfg.out)
    ckpt_dir = out / "checkpoints"
    if out.exists() and any(ckpt_dir.glob("checkpoint-*")) and not cfg.resume:
        raise FinetuneError(f"{out} already holds checkpoints; add --resume to go on from the last, or pick another --out")
    if cfg.resume and not any(ckpt_dir.glob("checkpoint-*")):
        raise FinetuneError(f"--resume: no checkpoint in {ckpt_dir} to resume from")
    gguf, chat_format, base_name = resolve_base(cfg.base)
    train_rows = read_split(cfg.data, "train")[: cfg.max_train_examples]
    eval_rows = read_split(cfg.data, "validation")[: cfg.max_eval_examples]
    fmt = dataset_format(cfg.data, train_rows[0]["messages"][-1]["content"])

    import torch
    from transformers import PrinterCallback, Trainer, TrainingArguments, set_seed

    torch.set_num_threads(cfg.threads or min(2, os.cpu_count() or 1))
    encoder = Encoder(gguf, chat_format)
    try:
        train_set, dropped_train = _encode_split(encoder, train_rows, fmt, cfg.max_length, "train")
        eval_set, dropped_eval = _encode_split(encoder, eval_rows, fmt, cfg.max_length, "validation")
        pad = encoder.pad
    finally:
        encoder.close()
    if not train_set:
        raise FinetuneError(f"every training example is longer than max_length={cfg.max_length} tokens; raise --max-length")

    out.mkdir(parents=True, exist_ok=True)
    _write_json(out / "config.json", {**asdict(cfg), "base_gguf": str(gguf), "action_format": fmt.name})
    set_seed(cfg.seed)
    model = load_model(gguf, cfg.precision)
    base_dir = out / "base"
    model.config.save_pretrained(base_dir)
    model = _prepare(model, cfg)
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)

    steps_per_epoch = math.ceil(len(train_set) / (cfg.batch_size * cfg.grad_accum))
    total = cfg.max_steps if cfg.max_steps > 0 else math.ceil(steps_per_epoch * cfg.epochs)
    eval_steps = cfg.eval_steps or max(1, math.ceil(total / 4))
    args = TrainingArguments(
        output_dir=str(ckpt_dir), use_cpu=True, seed=cfg.seed, data_seed=cfg.seed,
        num_train_epochs=cfg.epochs, max_steps=cfg.max_steps,
        per_device_train_batch_size=cfg.batch_size, per_device_eval_batch_size=cfg.batch_size,
        gradient_accumulation_steps=cfg.grad_accum, learning_rate=cfg.lr, weight_decay=cfg.weight_decay,
        lr_scheduler_type="cosine", warmup_steps=math.ceil(cfg.warmup_ratio * total),
        bf16=cfg.precision != "fp32", eval_strategy="steps", eval_steps=eval_steps,
        save_strategy="steps", save_steps=cfg.save_steps or eval_steps, save_total_limit=2,
        logging_steps=cfg.logging_steps, logging_first_step=True, report_to="none", disable_tqdm=True,
        include_num_input_tokens_seen="non_padding", dataloader_num_workers=0, remove_unused_columns=False,
        prediction_loss_only=False)
    progress = RichProgress(console=console, description=f"{base_name} {cfg.method}")
    trainer = Trainer(model=model, args=args, train_dataset=train_set, eval_dataset=eval_set,
                      data_collator=PadCollator(pad), callbacks=[progress],
                      compute_metrics=reply_metrics, preprocess_logits_for_metrics=argmax_logits)
    trainer.remove_callback(PrinterCallback)

    start = time.perf_counter()
    before = None if cfg.resume else trainer.evaluate()
    initial_eval = None if before is None else before["eval_loss"]
    result = trainer.train(resume_from_checkpoint=True if cfg.resume else None)
    train_s = time.perf_counter() - start
    after = trainer.evaluate()
    final_eval = after["eval_loss"]

    if cfg.method == "lora":
        model.save_pretrained(out / "adapter")
        saved = out / "adapter"
    else:
        model.save_pretrained(out / "model")
        saved = out / "model"
    history = [h for h in trainer.state.log_history if "loss" in h or "eval_loss" in h]
    summary = {
        "base": base_name, "base_gguf": str(gguf), "method": cfg.method, "precision": cfg.precision,
        "action_format": fmt.name, "saved": str(saved), "base_config": str(base_dir),
        "train_examples": len(train_set), "eval_examples": len(eval_set),
        "dropped_over_max_length": {"train": dropped_train, "validation": dropped_eval},
        "trainable_parameters": trainable, "steps": trainer.state.global_step, "epochs": trainer.state.epoch,
        "train_loss": result.training_loss, "eval_loss_before": initial_eval, "eval_loss": final_eval,
        "eval_reply_exact_before": None if before is None else before.get("eval_reply_exact"),
        "eval_reply_exact": after.get("eval_reply_exact"), "eval_token_accuracy": after.get("eval_token_accuracy"),
        "first_logged_loss": next((h["loss"] for h in history if "loss" in h), None),
        "last_logged_loss": next((h["loss"] for h in reversed(history) if "loss" in h), None),
        "tokens_seen": trainer.state.num_input_tokens_seen, "wall_s": train_s,
        "tokens_per_s": progress.tokens_per_s, "threads": torch.get_num_threads(), "seed": cfg.seed,
        "history": history, "config": asdict(cfg),
    }
    _write_json(out / "summary.json", summary)
    return summary
