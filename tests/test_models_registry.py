"""models.toml and `agent models fetch|verify|list`: the exact text a user sees when it goes wrong."""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

import pytest

import backends
from backends import BackendError
from backends.registry import adapter_path, cache_dir, get_entry, hf_adapter_path, load_registry

ROOT = Path(__file__).resolve().parents[1]

GOOD = """
[models.tiny]
backends = ["llamacpp"]
files = ["{a}", "{b}", "{c}"]
file = "tiny.gguf"
sha256 = "{sha}"
size = {size}
parameters = "1K"
quantisation = "none"
context_length = 128
chat_format = "chatml"
licence = "MIT"
"""


@pytest.fixture()
def env(tmp_path, monkeypatch):
    """A private models.toml and cache, with a 3-part model made of real bytes."""
    monkeypatch.setenv("LSO_MODEL_CACHE", str(tmp_path / "cache"))
    data = os.urandom(300_000)
    parts = [data[:100_000], data[100_000:250_000], data[250_000:]]
    paths = []
    for i, chunk in enumerate(parts):
        p = tmp_path / f"part{i}.bin"
        p.write_bytes(chunk)
        paths.append(p)
    toml = tmp_path / "models.toml"
    toml.write_text(GOOD.format(a=paths[0], b=paths[1], c=paths[2], sha=hashlib.sha256(data).hexdigest(), size=len(data)))
    monkeypatch.setenv("LSO_MODELS_TOML", str(toml))
    return toml, data, paths


def test_shipped_models_toml_is_valid_and_names_the_six_models_the_requantised_tuned_and_merged_ones(monkeypatch):
    monkeypatch.delenv("LSO_MODELS_TOML", raising=False)
    reg = load_registry()
    assert list(reg) == ["smollm2-135m", "gemma3-270m", "qwen2.5-coder-0.5b", "qwen2.5-coder-1.5b",
                         "smollm2-135m-q4_0", "qwen2.5-coder-0.5b-q4_0", "gemma3-270m-q4_0", "qwen2.5-coder-1.5b-q4_0",
                         "gpt-3.5-turbo", "gpt-4o-mini",
                         "smollm2-135m-mpc-discrete", "smollm2-135m-q4_0-mpc-discrete",
                         "qwen2.5-coder-0.5b-q4_0-mpc-discrete", "smollm2-135m-q4_0-mpc-dagger",
                         "smollm2-135m-q4_0-mpc-dagger-merged", "qwen2.5-coder-0.5b-q4_0-mpc-discrete-merged"]
    keys = reg["smollm2-135m-mpc-discrete"]  # the keys adapter, trained on the Q4_1 file
    assert keys.base == "smollm2-135m" and keys.strategy == "tuned+discrete"
    assert keys.adapter.endswith("smollm2-135m-mpc-discrete.gguf") and len(keys.adapter_sha256) == 64
    assert reg["smollm2-135m"].sha256 == "b179c9523d0e6a0f98a330c7562b682750a6f8c8c15e5bc70ea373728110db53"
    fast = reg["smollm2-135m-q4_0-mpc-discrete"]  # the keys adapter trained on, and flying, the Q4_0 weights
    assert (fast.base, fast.file_owner, fast.quantisation, fast.strategy) == (
        "smollm2-135m-q4_0", "smollm2-135m-q4_0", "Q4_0", "tuned+discrete")
    q4_0 = reg["smollm2-135m-q4_0"]
    assert (q4_0.quantise_from, q4_0.quantisation, q4_0.sha256, q4_0.size) == ("smollm2-135m", "Q4_0", *SMOLLM2_Q4_0)
    qwen = reg["qwen2.5-coder-0.5b-q4_0-mpc-discrete"]  # Qwen tuned on its own Q4_0 file
    assert (qwen.base, qwen.file_owner, qwen.quantisation, qwen.strategy) == (
        "qwen2.5-coder-0.5b-q4_0", "qwen2.5-coder-0.5b-q4_0", "Q4_0", "tuned+discrete")
    assert reg["qwen2.5-coder-0.5b-q4_0"].quantise_from == "qwen2.5-coder-0.5b"
    dagger = reg["smollm2-135m-q4_0-mpc-dagger"]  # the default after one DAgger round on its own flights
    assert (dagger.base, dagger.strategy) == ("smollm2-135m-q4_0", "tuned+discrete")
    assert reg["gemma3-270m"].sha256.startswith("a5fd3b62") and reg["gemma3-270m"].sha256.endswith("6818")
    assert reg["gemma3-270m"].chat_format == "gemma"  # base model: no template in the GGUF
    for fast, shipped in (("gemma3-270m-q4_0", "gemma3-270m"), ("qwen2.5-coder-1.5b-q4_0", "qwen2.5-coder-1.5b")):
        entry = reg[fast]  # the on-board study's files: Q4_0, inheriting the shipped entry's chat format
        assert (entry.quantise_from, entry.quantisation, entry.chat_format) == (shipped, "Q4_0", reg[shipped].chat_format)
        assert entry.size < reg[shipped].size
    assert reg["gpt-4o-mini"].backends == ("openai",) and reg["gpt-4o-mini"].model == "gpt-4o-mini"


def test_fetch_assembles_parts_atomically_and_is_idempotent(env):
    toml, data, _ = env
    out = backends.fetch_model("tiny")
    target = cache_dir() / "tiny" / "tiny.gguf"
    assert out == {"name": "tiny", "path": str(target), "fetched": True, "verified": True}
    assert target.read_bytes() == data
    assert not list(target.parent.glob("*.partial-*"))
    again = backends.fetch_model("tiny")
    assert again["fetched"] is False and again["verified"] is True
    [row] = backends.list_models()
    assert row["installed"] is True and row["verified"] is True and row["size"] == len(data)
    assert backends.verify_models() == [{"name": "tiny", "ok": True, "error": None, "path": str(target)}]


def test_wrong_sha256_leaves_no_file_that_looks_complete(env):
    toml, data, paths = env
    paths[1].write_bytes(b"x" * 150_000)  # a corrupt part, same size
    with pytest.raises(BackendError) as err:
        backends.fetch_model("tiny")
    got = hashlib.sha256(data[:100_000] + b"x" * 150_000 + data[250_000:]).hexdigest()
    assert str(err.value) == (f"model 'tiny': the assembled parts have sha256 {got}, expected "
                              f"{hashlib.sha256(data).hexdigest()}; the packages do not hold this model "
                              f"(check the entry in {toml})")
    folder = cache_dir() / "tiny"
    assert [p.name for p in folder.iterdir() if not p.name.startswith(".")] == []  # neither tiny.gguf nor a .partial file
    [row] = backends.list_models()
    assert row["installed"] is False


def test_corrupted_installed_file_is_caught_on_load_and_verify(env):
    toml, data, _ = env
    backends.fetch_model("tiny")
    target = cache_dir() / "tiny" / "tiny.gguf"
    target.write_bytes(data[:-1] + b"\0")  # same size, one byte changed
    got = hashlib.sha256(data[:-1] + b"\0").hexdigest()
    expected = (f"model 'tiny' file {target} has sha256 {got}, expected {hashlib.sha256(data).hexdigest()}: "
                "the file is corrupt or another file; delete it and run `agent models fetch tiny`")
    with pytest.raises(BackendError) as err:
        backends.load("tiny")
    assert str(err.value) == expected
    [row] = backends.verify_models(["tiny"])
    assert row["ok"] is False and row["error"] == expected


def test_missing_model_file_says_how_to_fetch(env):
    toml, _, _ = env
    target = cache_dir() / "tiny" / "tiny.gguf"
    with pytest.raises(BackendError) as err:
        backends.load("tiny")
    assert str(err.value) == f"model 'tiny' is not installed (no file at {target}); run `agent models fetch tiny`"
    with pytest.raises(BackendError) as err:
        backends.load("/nowhere/mistral.gguf")
    assert str(err.value).startswith("model file not found: /nowhere/mistral.gguf; check the path")


def test_unknown_model_name(env):
    toml, _, _ = env
    with pytest.raises(BackendError) as err:
        get_entry("mistral")
    assert str(err.value) == (f"unknown model 'mistral' in {toml}; known: tiny (add a [models.NAME] entry, "
                              "or pass a file path with backend=...)")


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace('licence = "MIT"', 'licence = "MIT"\nthread = 2'),
     "[models.tiny] unknown field 'thread' (known fields: description, backends, parameters, context_length, "
     "licence, path, packages, no_deps, files, file, sha256, size, quantisation, chat_format, threads, n_ctx, "
     "model, base_url, api_key_env, notes, base, adapter, adapter_sha256, hf_adapter, hf_adapter_sha256, strategy, "
     "quantise_from, merge_from, merge_into)"),
    (lambda t: t.replace('parameters = "1K"\n', ""), "[models.tiny] missing required field 'parameters'"),
    (lambda t: t.replace("context_length = 128", 'context_length = "128"'),
     "[models.tiny] field 'context_length' must be an integer, got string '128'"),
    (lambda t: t.replace('backends = ["llamacpp"]', 'backends = ["vllm"]'),
     "[models.tiny] field 'backends' must list some of llamacpp, hf, openai, got ['vllm']"),
    (lambda t: t.replace('chat_format = "chatml"\n', ""),
     "[models.tiny] missing required field 'chat_format' (needed by the llamacpp/hf backends)"),
    (lambda t: t.replace("[models.tiny]", "[models.tiny"), "not valid TOML"),
])
def test_malformed_models_toml_names_file_entry_and_field(env, edit, message):
    toml, _, _ = env
    toml.write_text(edit(toml.read_text()))
    with pytest.raises(BackendError) as err:
        backends.list_models()
    assert str(err.value).startswith(f"{toml}: ")
    assert message in str(err.value)


def test_remote_models_need_a_key_and_do_not_show_it_in_repr_or_describe(monkeypatch):
    monkeypatch.delenv("LSO_MODELS_TOML", raising=False)
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    with pytest.raises(BackendError) as err:
        backends.load("gpt-4o-mini")
    assert str(err.value) == ("no API key: set OPENAI_API_KEY (or give base_url of a local OpenAI-compatible server)")
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test-secret-123")
    b = backends.load("gpt-4o-mini")
    assert "sk-test-secret-123" not in repr(b) + str(b.describe())  # files and logs: tests/faults/test_fault_keys.py
    assert b.describe()["model"] == "gpt-4o-mini" and b.mode == "tools"
    rows = {r["name"]: r for r in backends.list_models()}
    assert rows["gpt-4o-mini"]["remote"] is True and rows["gpt-4o-mini"]["installed"] is None


def test_unknown_backend_and_missing_extra_messages(monkeypatch):
    monkeypatch.delenv("LSO_MODELS_TOML", raising=False)
    with pytest.raises(BackendError, match=r"^unknown backend 'vllm'; choose from llamacpp, hf, openai$"):
        backends.backend_class("vllm")
    with pytest.raises(BackendError) as err:
        backends.load("smollm2-135m", backend="openai")
    assert str(err.value).startswith("model 'smollm2-135m' runs on llamacpp, hf, not 'openai'")


TUNED = """
[models.tiny-tuned]
description = "tiny, tuned"
base = "tiny"
adapter = "adapters/tiny.gguf"
adapter_sha256 = "{sha}"
strategy = "compact"
"""


def test_tuned_entry_inherits_its_base_and_flies_the_base_file(env):
    toml, data, _ = env
    adapter = toml.parent / "adapters" / "tiny.gguf"
    adapter.parent.mkdir()
    adapter.write_bytes(b"GGUF adapter bytes")
    toml.write_text(toml.read_text() + TUNED.format(sha=hashlib.sha256(adapter.read_bytes()).hexdigest()))
    entry = get_entry("tiny-tuned")
    assert (entry.base, entry.strategy, entry.sha256, entry.context_length) == ("tiny", "compact", get_entry("tiny").sha256, 128)
    assert entry.description == "tiny, tuned"
    out = backends.fetch_model("tiny-tuned")
    assert out["path"] == str(cache_dir() / "tiny" / "tiny.gguf")  # the base's file, not a second copy
    assert sorted(p.name for p in cache_dir().iterdir() if not p.name.startswith(".")) == ["tiny"]
    assert backends.verify_models(["tiny-tuned"])[0]["ok"]
    adapter.write_bytes(b"another adapter")
    row = backends.verify_models(["tiny-tuned"])[0]
    assert not row["ok"] and "adapter" in row["error"] and "adapter_sha256" in row["error"]
    adapter.unlink()
    row = backends.verify_models(["tiny-tuned"])[0]
    assert row["error"].startswith(f"model 'tiny-tuned': adapter {adapter} is missing")


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace('base = "tiny"', 'base = "tinny"'), "[models.tiny-tuned] field 'base' names 'tinny', which is not an entry"),
    (lambda t: t.replace('adapter_sha256 = "', 'adapter_sha = "'), "[models.tiny-tuned] unknown field 'adapter_sha'"),
    (lambda t: t.replace('adapter = "adapters/tiny.gguf"\n', ""), "[models.tiny-tuned] missing required field 'adapter'"),
    (lambda t: t.replace("0" * 64, "0" * 63), "[models.tiny-tuned] field 'adapter_sha256' must be a 64-character"),
])
def test_malformed_tuned_entry_names_the_field(env, edit, message):
    toml, _, _ = env
    toml.write_text(edit(toml.read_text() + TUNED.format(sha="0" * 64)))
    with pytest.raises(BackendError) as err:
        load_registry()
    assert message in str(err.value)


QUANTISED = """
[models.small]
backends = ["llamacpp"]
path = "{src}"
sha256 = "{sha}"
size = {size}
parameters = "135M"
quantisation = "Q4_1"
context_length = 8192
chat_format = "gguf"
licence = "Apache-2.0"

[models.small-q4_0]
description = "small as Q4_0"
quantise_from = "small"
quantisation = "Q4_0"
sha256 = "{q_sha}"
size = {q_size}

[models.small-q4_0-tuned]
base = "small-q4_0"
adapter = "{adapter}"
adapter_sha256 = "{adapter_sha}"
strategy = "tuned+discrete"
"""


def test_every_shipped_adapter_is_in_the_repository_with_the_sha256_models_toml_names(monkeypatch):
    """A fresh clone flies the tuned models with nothing trained by hand: their files must be here."""
    monkeypatch.delenv("LSO_MODELS_TOML", raising=False)
    tuned = [e for e in load_registry().values() if e.adapter]
    assert len(tuned) == 4
    for entry in tuned:  # the loaders' own resolution and sha256 check (BackendError on a mismatch)
        assert adapter_path(entry, force=True).parent == ROOT / "adapters", entry.name
        assert (hf_adapter_path(entry) / "adapter_model.safetensors").is_file(), entry.name


SMOLLM2_Q4_0 = ("aa4256f3b46eb4add75ece1c0eeac1c6e4f1ec0c93e6fbe64fe1770f4ad09ae8", 91726912)


@pytest.fixture()
def quantised(tmp_path, monkeypatch):
    """A private models.toml whose Q4_0 entry is made from the real SmolLM2 Q4_1 file."""
    monkeypatch.delenv("LSO_MODELS_TOML", raising=False)
    shipped = get_entry("smollm2-135m-mpc-discrete")
    src = backends.registry.model_path(get_entry("smollm2-135m"))
    adapter = backends.adapter_path(shipped)
    monkeypatch.setenv("LSO_MODEL_CACHE", str(tmp_path / "cache"))
    toml = tmp_path / "models.toml"
    text = QUANTISED.format(src=src, sha=get_entry("smollm2-135m").sha256, size=src.stat().st_size,
                            q_sha=SMOLLM2_Q4_0[0], q_size=SMOLLM2_Q4_0[1], adapter=adapter,
                            adapter_sha=shipped.adapter_sha256)
    toml.write_text(text)
    monkeypatch.setenv("LSO_MODELS_TOML", str(toml))
    return toml, text


def test_quantise_from_makes_the_q4_0_file_once_on_first_use_and_a_tuned_entry_flies_it(quantised):
    import gguf

    entry = get_entry("small-q4_0")
    assert (entry.parameters, entry.context_length, entry.quantisation) == ("135M", 8192, "Q4_0")  # inherited; own type
    made = backends.registry.model_path(entry)  # no fetch asked for: made on first use
    assert made == cache_dir() / "small-q4_0" / "small-q4_0.gguf"
    assert backends.registry.sha256_file(made) == SMOLLM2_Q4_0[0] and made.stat().st_size == SMOLLM2_Q4_0[1]
    types = {t.tensor_type.name for t in gguf.GGUFReader(str(made)).tensors if t.name.endswith("attn_q.weight")}
    assert types == {"Q4_0"}
    assert sorted(p.name for p in made.parent.iterdir()) == [".small-q4_0.gguf.lock", "small-q4_0.gguf"]  # no partial
    mtime = made.stat().st_mtime_ns
    assert backends.fetch_model("small-q4_0") == {"name": "small-q4_0", "path": str(made), "fetched": False, "verified": True}
    assert made.stat().st_mtime_ns == mtime  # not made twice
    tuned = get_entry("small-q4_0-tuned")
    assert (tuned.file_owner, tuned.quantisation) == ("small-q4_0", "Q4_0")
    assert backends.registry.model_path(tuned) == made
    assert backends.verify_models(["small-q4_0-tuned"])[0]["ok"]


def test_quantise_from_with_another_sha256_says_so_and_leaves_no_file(quantised):
    toml, text = quantised
    toml.write_text(text.replace(SMOLLM2_Q4_0[0], "0" * 64))
    with pytest.raises(BackendError) as err:
        backends.fetch_model("small-q4_0")
    message = str(err.value)
    assert message.startswith("model 'small-q4_0': llama.cpp (llama-cpp-python ")
    assert f"quantised small to Q4_0 with sha256 {SMOLLM2_Q4_0[0]}, expected {'0' * 64}" in message
    assert "update the entry's sha256 and size" in message
    folder = cache_dir() / "small-q4_0"
    assert not folder.exists() or [p.name for p in folder.iterdir() if not p.name.startswith(".")] == []


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace('quantise_from = "small"', 'quantise_from = "smal"'),
     "[models.small-q4_0] field 'quantise_from' names 'smal', which is not another entry"),
    (lambda t: t.replace('quantise_from = "small"', 'quantise_from = "small"\npath = "x.gguf"'),
     "[models.small-q4_0] field 'path' is not allowed with 'quantise_from'"),
    (lambda t: t.replace('quantisation = "Q4_0"\n', ""),
     "[models.small-q4_0] missing required field 'quantisation' (an entry with 'quantise_from' is a re-quantised model"),
    (lambda t: t.replace('quantisation = "Q4_0"', 'quantisation = "Q4_0"\nquantise_from_x = 1'),
     "[models.small-q4_0] unknown field 'quantise_from_x'"),
])
def test_malformed_quantised_entry_names_the_field(quantised, edit, message):
    toml, text = quantised
    toml.write_text(edit(text))
    with pytest.raises(BackendError) as err:
        load_registry()
    assert message in str(err.value)


def test_unknown_quantisation_type_lists_llama_cpp_s_types(tmp_path):
    from backends.quantise import quantise

    with pytest.raises(BackendError) as err:
        quantise(tmp_path / "in.gguf", tmp_path / "out.gguf", "Q4_9")
    assert str(err.value).startswith("llama.cpp has no quantisation 'Q4_9'; choose from ")
    assert "Q4_0" in str(err.value) and "Q8_0" in str(err.value)


def _make_in_a_process(name: str, out) -> None:
    try:
        out.put(str(backends.registry.model_path(get_entry(name))))
    except Exception as exc:  # reported to the test, which names it
        out.put(f"{type(exc).__name__}: {exc}")


def test_a_second_worker_needing_the_q4_0_file_while_the_first_makes_it_waits_for_it(quantised):
    """A study's workers start a little apart; the second must wait for the first's file, not
    delete its half-written one (what a 2-worker study hit: FileNotFoundError on the partial)."""
    import multiprocessing
    import time

    ctx = multiprocessing.get_context("spawn")
    out = ctx.Queue()
    folder = cache_dir() / "small-q4_0"
    first = ctx.Process(target=_make_in_a_process, args=("small-q4_0-tuned", out))
    first.start()
    deadline = time.monotonic() + 120
    while not list(folder.glob("*.partial-*")) and first.is_alive() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert list(folder.glob("*.partial-*")), "the first process never started writing"
    second = ctx.Process(target=_make_in_a_process, args=("small-q4_0-tuned", out))
    second.start()
    got = [out.get(timeout=120) for _ in range(2)]
    for p in (first, second):
        p.join(timeout=60)
    made = folder / "small-q4_0.gguf"
    assert got == [str(made)] * 2
    assert backends.registry.sha256_file(made) == SMOLLM2_Q4_0[0]


def test_a_study_worker_flying_the_drivers_copy_of_models_toml_still_finds_the_adapters(env, monkeypatch):
    """models.toml edited while a study runs: workers fly the driver's text from a copy in the
    cache, whose folder holds no adapters/; the tuned entries' adapters must still resolve (a
    study lost 90 episodes to "adapter ... is missing" this way)."""
    from comparison.running.worker import use_registry

    toml, _, _ = env
    adapter = toml.parent / "adapters" / "tiny.gguf"
    adapter.parent.mkdir()
    adapter.write_bytes(b"GGUF adapter bytes")
    driver_text = toml.read_text() + TUNED.format(sha=hashlib.sha256(adapter.read_bytes()).hexdigest())
    toml.write_text(driver_text + '\n# edited after the study started\n')
    monkeypatch.setenv("LSO_MODELS_DIR", "")  # recorded, so the worker's setting is undone after the test
    use_registry({"path": str(toml), "text": driver_text})
    copy = Path(os.environ["LSO_MODELS_TOML"])
    assert copy != toml and copy.read_text() == driver_text  # the driver's entries, not the edited file
    assert backends.adapter_path(get_entry("tiny-tuned")) == adapter


MERGED = """
[models.small]
backends = ["llamacpp", "hf"]
path = "{src}"
sha256 = "{sha}"
size = {size}
parameters = "135M"
quantisation = "Q4_1"
context_length = 8192
chat_format = "gguf"
licence = "Apache-2.0"

[models.small-q4_0]
quantise_from = "small"
quantisation = "Q4_0"
sha256 = "{q_sha}"
size = {q_size}

[models.small-q4_0-tuned]
base = "small-q4_0"
adapter = "{adapter}"
adapter_sha256 = "{adapter_sha}"
hf_adapter = "{hf_adapter}"
hf_adapter_sha256 = "{hf_sha}"
strategy = "tuned+discrete"

[models.small-q4_0-tuned-merged]
merge_from = "small-q4_0-tuned"
quantisation = "Q4_0"
sha256 = "{m_sha}"
size = {m_size}
"""
DAGGER_MERGED = "smollm2-135m-q4_0-mpc-dagger-merged"


@pytest.fixture()
def merged(tmp_path, monkeypatch):
    """A private models.toml whose merged entry is made from the real SmolLM2 file and the default's adapter."""
    monkeypatch.delenv("LSO_MODELS_TOML", raising=False)
    shipped, made = get_entry("smollm2-135m-q4_0-mpc-dagger"), get_entry(DAGGER_MERGED)
    src = backends.registry.model_path(get_entry("smollm2-135m"))
    monkeypatch.setenv("LSO_MODEL_CACHE", str(tmp_path / "cache"))
    toml = tmp_path / "models.toml"
    text = MERGED.format(src=src, sha=get_entry("smollm2-135m").sha256, size=src.stat().st_size,
                         q_sha=SMOLLM2_Q4_0[0], q_size=SMOLLM2_Q4_0[1], adapter=backends.adapter_path(shipped),
                         adapter_sha=shipped.adapter_sha256, hf_adapter=hf_adapter_path(shipped),
                         hf_sha=shipped.hf_adapter_sha256, m_sha=made.sha256, m_size=made.size)
    toml.write_text(text)
    monkeypatch.setenv("LSO_MODELS_TOML", str(toml))
    return toml, text


def test_the_shipped_merged_entries_inherit_their_tuned_model_but_not_its_adapter(monkeypatch):
    monkeypatch.delenv("LSO_MODELS_TOML", raising=False)
    for name, tuned, into in ((DAGGER_MERGED, "smollm2-135m-q4_0-mpc-dagger", "smollm2-135m"),
                              ("qwen2.5-coder-0.5b-q4_0-mpc-discrete-merged", "qwen2.5-coder-0.5b-q4_0-mpc-discrete",
                               "qwen2.5-coder-0.5b")):
        entry = get_entry(name)
        assert (entry.merge_from, entry.merge_into, entry.quantisation) == (tuned, into, "Q4_0")
        # merged into the Q4_1 / Q4_K_M file the Q4_0 base was made from, not into the Q4_0 file
        assert get_entry(tuned).quantise_from == into
        assert (entry.strategy, entry.base, entry.adapter, entry.hf_adapter) == ("tuned+discrete", None, None, None)
        assert entry.file_owner == name and entry.chat_format == get_entry(tuned).chat_format


def test_merge_from_makes_one_file_with_the_registered_sha256_that_flies_without_an_adapter(merged):
    import gguf

    entry = get_entry("small-q4_0-tuned-merged")
    assert entry.merge_into == "small"  # the default: the file the tuned model's Q4_0 base was made from
    made = backends.registry.model_path(entry)  # no fetch asked for: made on first use (one thread, float32)
    assert made == cache_dir() / "small-q4_0-tuned-merged" / "small-q4_0-tuned-merged.gguf"
    assert backends.registry.sha256_file(made) == entry.sha256 and made.stat().st_size == entry.size
    tensors = gguf.GGUFReader(str(made)).tensors
    assert {t.tensor_type.name for t in tensors if t.name.endswith("attn_q.weight")} == {"Q4_0"}
    assert not any("lora" in t.name for t in tensors)
    assert sorted(p.name for p in made.parent.iterdir()) == [".small-q4_0-tuned-merged.gguf.lock",
                                                             "small-q4_0-tuned-merged.gguf"]  # no partial, no f32
    b = backends.load("small-q4_0-tuned-merged", threads=1)
    try:
        assert b.describe().get("adapter") is None
        from agent.operator import LLMOperator
        op = LLMOperator(b, entry.strategy)
        user = "t 20; d 2383; you move 24.1 forward, 1.6 left, 0.2 down; closest in 96s: d1 138, evader 0.05 forward, 1 right, 0.03 up"
        d = b.decide([{"role": "system", "content": op.conversation.system}, {"role": "user", "content": user}], op.format)
        assert d.action is not None and d.forced_tokens == 15 and d.completion_tokens == 18
    finally:
        b.close()


def test_merge_from_with_another_sha256_says_so_and_leaves_no_file(merged):
    toml, text = merged
    entry_sha = get_entry("small-q4_0-tuned-merged").sha256
    toml.write_text(text.replace(entry_sha, "0" * 64))
    with pytest.raises(BackendError) as err:
        backends.fetch_model("small-q4_0-tuned-merged")
    message = str(err.value)
    assert message.startswith("model 'small-q4_0-tuned-merged': merging small-q4_0-tuned's adapter into small and "
                              f"quantising to Q4_0 made sha256 {entry_sha}, expected {'0' * 64}")
    folder = cache_dir() / "small-q4_0-tuned-merged"
    assert [p.name for p in folder.iterdir() if not p.name.startswith(".")] == []


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace('merge_from = "small-q4_0-tuned"', 'merge_from = "small-q4_0"'),
     "[models.small-q4_0-tuned-merged] field 'merge_from' must name a tuned model with a peft adapter"),
    (lambda t: t.replace('merge_from = "small-q4_0-tuned"', 'merge_from = "small-tuned"'),
     "[models.small-q4_0-tuned-merged] field 'merge_from' names 'small-tuned', which is not another entry"),
    (lambda t: t.replace('merge_from = "small-q4_0-tuned"', 'merge_from = "small-q4_0-tuned"\nadapter = "x.gguf"'),
     "[models.small-q4_0-tuned-merged] field 'adapter' is not allowed with 'merge_from'"),
    (lambda t: t.replace('merge_from = "small-q4_0-tuned"', 'merge_from = "small-q4_0-tuned"\nmerge_into = "small-q4_0"'),
     "[models.small-q4_0-tuned-merged] field 'merge_into' must name an untuned model with a file of its own"),
    (lambda t: t.replace('merge_from = "small-q4_0-tuned"\nquantisation = "Q4_0"\n', 'merge_from = "small-q4_0-tuned"\n'),
     "[models.small-q4_0-tuned-merged] missing required field 'quantisation' (an entry with 'merge_from' is a merged model"),
])
def test_malformed_merged_entry_names_the_field(merged, edit, message):
    toml, text = merged
    toml.write_text(edit(text))
    with pytest.raises(BackendError) as err:
        load_registry()
    assert message in str(err.value)
