"""Fine-tuning end to end on a real small model: four LoRA steps on SmolLM2-135M, exported with
llama.cpp's own converter, flown by llama.cpp (and the hf backend through peft).

One tiny run (module fixture) serves every test: the loss falls, the GGUF adapter is the trained
one (llama.cpp's held-out loss with it matches the Trainer's), its replies parse, the registry
flies it by name, and the tokens trained on are the tokens llama.cpp decodes.
"""
from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("peft")
pytest.importorskip("datasets")

import backends  # noqa: E402
from grammars import action_format  # noqa: E402
from benchmarks.toy_dataset import write_dataset  # noqa: E402
from training.export import converter_dir, export_adapter  # noqa: E402
from training.finetune import Encoder, FinetuneConfig, FinetuneError, dataset_format, finetune, read_split, resolve_base  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1800)]  # ~1 min quiet; a loaded shared CPU is 10x slower
BASE = "smollm2-135m"
EVAL_N = 8


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("toy"), scenarios=("pe1_e1_i3",), seeds=2)


@pytest.fixture(scope="module")
def run(data, tmp_path_factory):
    if not (converter_dir() / "convert_lora_to_gguf.py").is_file():
        pytest.skip("llama.cpp's converters are not fetched (scripts/setup.sh does it: agent export --fetch-converter)")
    out = tmp_path_factory.mktemp("ft")
    summary = finetune(FinetuneConfig(base=BASE, data=str(data), out=str(out), max_steps=4, batch_size=4,
                                      learning_rate=1e-3, eval_steps=100, save_steps=2, logging_steps=1,
                                      max_eval_examples=EVAL_N))
    adapter = export_adapter(out, out / "tuned.gguf", outtype="q8_0")
    return out, summary, adapter


def _reply_nll(gguf: Path, examples: list[dict], lora: str | None) -> float:
    """Mean negative log-likelihood of the reply tokens under llama.cpp (with or without the adapter)."""
    from llama_cpp import Llama

    llm = Llama(str(gguf), n_ctx=512, logits_all=True, lora_path=lora, n_threads=2, verbose=False)
    total, n = 0.0, 0
    for ex in examples:
        llm.reset()
        llm.eval(ex["input_ids"])
        scores = np.asarray(llm.scores[: len(ex["input_ids"])], dtype=np.float64)
        for i, label in enumerate(ex["labels"]):
            if label >= 0:
                z = scores[i - 1]
                total += float(np.log(np.exp(z - z.max()).sum()) + z.max() - z[label])
                n += 1
    llm.close()
    return total / n


def test_a_few_steps_lower_the_training_and_held_out_loss(run):
    out, s, _ = run
    assert s["steps"] == 4 and s["train_examples"] > 30 and s["eval_examples"] == EVAL_N
    assert s["last_logged_loss"] < 0.7 * s["first_logged_loss"]
    assert s["eval_loss"] < 0.7 * s["eval_loss_before"]
    assert 0.0 <= s["eval_reply_exact_before"] <= 1.0 and 0.0 <= s["eval_reply_exact"] <= 1.0  # what greedy would fly
    assert s["eval_token_accuracy"] > 0.5  # the grammar's forced tokens alone are most of a reply
    assert s["tokens_per_s"] > 0 and s["trainable_parameters"] == 4_884_480  # r=16 on all 7 linear layers x 30
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["checkpoint-2", "checkpoint-4"]
    assert json.loads((out / "summary.json").read_text())["eval_loss"] == s["eval_loss"]


def test_exported_gguf_adapter_is_the_trained_one(run, data):
    """llama.cpp with the adapter scores the held-out replies as the Trainer did; without it, as before."""
    out, s, adapter = run
    assert 1e6 < adapter["size"] < 20e6
    gguf, chat_format, _ = resolve_base(BASE)
    enc = Encoder(gguf, chat_format)
    rows = read_split(data, "validation")[:EVAL_N]
    fmt = dataset_format(data, rows[0]["messages"][-1]["content"])
    examples = [enc.encode(r["messages"], fmt) for r in rows]
    enc.close()
    tuned = _reply_nll(gguf, examples, adapter["path"])
    untuned = _reply_nll(gguf, examples, None)
    assert abs(tuned - s["eval_loss"]) < 0.1, (tuned, s["eval_loss"])
    assert abs(untuned - s["eval_loss_before"]) < 0.1, (untuned, s["eval_loss_before"])


def test_a_checkpoint_exports_on_its_own(run, tmp_path):
    """Flying a run while it trains, or keeping an earlier step: checkpoint 2's adapter is not the final one."""
    from training.export import ExportError

    out, _, final = run
    early = export_adapter(out, tmp_path / "step2.gguf", outtype="q8_0", checkpoint="2")
    assert early["size"] == pytest.approx(final["size"], rel=0.01) and early["sha256"] != final["sha256"]
    assert early["adapter_dir"].endswith("checkpoint-2")
    with pytest.raises(ExportError, match="no adapter checkpoint 'checkpoint-3'; it has checkpoint-2, checkpoint-4"):
        export_adapter(out, tmp_path / "x.gguf", checkpoint="3")


def _tuned_registry(tmp_path, monkeypatch, run) -> str:
    out, _, adapter = run
    shipped = backends.models_toml_path().read_text()
    toml = tmp_path / "models.toml"
    (tmp_path / "adapters").mkdir()
    shutil.copy(adapter["path"], tmp_path / "adapters" / "tiny.gguf")
    shutil.copytree(out / "adapter", tmp_path / "adapters" / "tiny-peft")
    toml.write_text(shipped + f'''
[models.smollm2-tiny]
description = "SmolLM2-135M after 4 LoRA steps (test)"
base = "{BASE}"
adapter = "adapters/tiny.gguf"
adapter_sha256 = "{adapter['sha256']}"
hf_adapter = "adapters/tiny-peft"
strategy = "compact"
''')
    monkeypatch.setenv("LSO_MODELS_TOML", str(toml))
    return "smollm2-tiny"


def test_tuned_entry_answers_constrained_replies_that_parse(run, tmp_path, monkeypatch, data):
    name = _tuned_registry(tmp_path, monkeypatch, run)
    assert backends.verify_models([name])[0]["ok"]
    model = backends.load(name)
    assert model.describe()["adapter"].endswith("tiny.gguf")
    fmt = action_format("apply_throttle")
    rows = read_split(data, "validation")[:4]
    for row in rows:
        d = model.decide(row["messages"][:-1], fmt)
        assert d.ok, d.error
        assert all(-1 <= x <= 1 for x in d.action.throttle)
    model.close()


def test_tokens_trained_on_are_the_tokens_llamacpp_decodes(run, tmp_path, monkeypatch, data):
    """The prompt and the reply tokens the constrained decoder evaluates are the fine-tune's own."""
    name = _tuned_registry(tmp_path, monkeypatch, run)
    model = backends.load(name)
    gguf, chat_format, _ = resolve_base(BASE)
    enc = Encoder(gguf, chat_format)
    fmt = action_format("apply_throttle")
    for row in read_split(data, "validation")[:3]:
        prompt = row["messages"][:-1]
        model.reset_cache()
        d = model.decide(prompt, fmt)
        evaluated = [int(t) for t in model.llm.input_ids[: model.llm.n_tokens]]
        trained = enc.encode(prompt + [{"role": "assistant", "content": d.text}], fmt)
        n_prompt = trained["labels"].index(next(t for t in trained["labels"] if t >= 0))
        assert n_prompt == d.prompt_tokens
        # llama.cpp evaluates the prompt and every reply token but the trailing forced ones
        assert len(evaluated) > n_prompt + 5 and evaluated == trained["input_ids"][: len(evaluated)]
    enc.close()
    model.close()


def test_agent_run_flies_the_tuned_entry_by_name_with_its_strategy(run, tmp_path, monkeypatch):
    name = _tuned_registry(tmp_path, monkeypatch, run)
    from agent.build import build_operator

    assert build_operator(model=name).strategy.name == "compact"  # the entry's, since none was given
    proc = subprocess.run([sys.executable, "-m", "agent.cli", "run", "--model", name, "--timeout", "12",
                           "--latency", "none", "--quiet", "--out", str(tmp_path / "run")],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(next((tmp_path / "run").glob("*/result.json")).read_text())
    assert result["decisions"] >= 2 and result["failures"] == 0


def test_hf_backend_flies_the_peft_adapter(run, tmp_path, monkeypatch, data):
    name = _tuned_registry(tmp_path, monkeypatch, run)
    model = backends.load(name, backend="hf")
    assert model.describe()["adapter"].endswith("tiny-peft")
    d = model.decide(read_split(data, "validation")[0]["messages"][:-1], action_format("apply_throttle"))
    assert d.ok, d.error


def test_a_new_run_goes_on_from_a_trained_adapter(run, data, tmp_path):
    """A DAgger round starts from the last round's adapter: its held-out loss before training is the
    last round's after, not the base's."""
    out, s, _ = run
    again = finetune(FinetuneConfig(base=BASE, data=str(data), out=str(tmp_path / "round2"), max_steps=1, batch_size=4,
                                    learning_rate=1e-3, eval_steps=100, save_steps=100, logging_steps=1,
                                    max_eval_examples=EVAL_N, from_adapter=str(out / "adapter")))
    assert again["eval_loss_before"] == pytest.approx(s["eval_loss"], abs=1e-3)
    assert again["eval_loss_before"] < 0.7 * s["eval_loss_before"]
    assert again["trainable_parameters"] == s["trainable_parameters"]


def test_resume_goes_on_from_the_last_checkpoint(run, data):
    out, s, _ = run
    with pytest.raises(FinetuneError, match="already holds checkpoints; add --resume"):
        finetune(FinetuneConfig(base=BASE, data=str(data), out=str(out), max_steps=4))
    resumed = finetune(FinetuneConfig(base=BASE, data=str(data), out=str(out), max_steps=5, batch_size=4,
                                      learning_rate=1e-3, eval_steps=100, save_steps=100, logging_steps=1,
                                      max_eval_examples=EVAL_N, resume=True))
    assert resumed["steps"] == 5 and resumed["eval_loss_before"] is None
    assert math.isfinite(resumed["eval_loss"])


def test_bad_inputs_name_the_fix(tmp_path, data):
    with pytest.raises(FinetuneError, match="neither a models.toml entry nor a .gguf file"):
        finetune(FinetuneConfig(base="mistral", data=str(data), out=str(tmp_path / "a")))
    with pytest.raises(FinetuneError, match="no .*train.jsonl; a dataset folder holds"):
        finetune(FinetuneConfig(base=BASE, data=str(tmp_path), out=str(tmp_path / "b")))
    with pytest.raises(FinetuneError, match="no adapter_config.json there; give a peft adapter folder"):
        finetune(FinetuneConfig(base=BASE, data=str(data), out=str(tmp_path / "d"), from_adapter=str(tmp_path)))
    bad = tmp_path / "bad"
    bad.mkdir()
    for split in ("train", "validation"):
        (bad / f"{split}.jsonl").write_text(json.dumps({"messages": [
            {"role": "user", "content": "hi"}, {"role": "assistant", "content": "full throttle!"}]}) + "\n")
    with pytest.raises(FinetuneError, match="is not a apply_throttle or perform_action reply"):
        finetune(FinetuneConfig(base=BASE, data=str(bad), out=str(tmp_path / "c")))
