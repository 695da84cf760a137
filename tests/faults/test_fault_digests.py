"""Bytes checked before they are loaded, where no models.toml sha256 covered them: a peft adapter
folder (the hf backend's half of a tuned model) against its entry's `hf_adapter_sha256`, or the
digest recorded on its first use; a model given as a path against `--sha256`, or likewise the digest
recorded on its first use. A folder or file changed since is refused in one line naming it."""
from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

import pytest

import backends
from agent.cli import main
from backends import BackendError
from backends.registry import get_entry, hf_adapter_path, model_path, models_toml_path

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = "adapters/smollm2-135m-mpc-discrete-peft"
SHIPPED_DIGEST = "8a1c6c08d2d61101a079cba665fc2fa490c9a80925936a3bdadab1e43e0ac812"  # path_sha256 of it


def path_sha256(folder: Path) -> str:
    """A folder's digest as models.toml's hf_adapter_sha256 documents it: the sha256 of its files'
    "relative/path\\0sha256\\n" lines, sorted by path."""
    lines = sorted(f"{f.relative_to(folder).as_posix()}\0{hashlib.sha256(f.read_bytes()).hexdigest()}\n"
                   for f in folder.rglob("*") if f.is_file())
    return hashlib.sha256("".join(lines).encode()).hexdigest()


def _flip(path: Path) -> None:
    """Rewrite 4 KiB in the middle in place, size and mtime as they were (only the ctime moves)."""
    st = path.stat()
    with open(path, "r+b") as f:
        f.seek(st.st_size // 2)
        block = f.read(4096)
        f.seek(st.st_size // 2)
        f.write(bytes(b ^ 0xFF for b in block))
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))


@pytest.fixture()
def adapter(tmp_path, monkeypatch):
    """A copy of a shipped peft adapter, named by two entries: `pinned` (with the shipped digest)
    and `unpinned` (without one, as a user's own entry)."""
    copy = tmp_path / "peft"
    shutil.copytree(ROOT / SHIPPED, copy)
    text = models_toml_path().read_text()
    block = text[text.index("[models.smollm2-135m-mpc-discrete]"):].split("\n\n")[0]
    pinned = block.replace("[models.smollm2-135m-mpc-discrete]", "[models.pinned]").replace(f'"{SHIPPED}"', f'"{copy}"')
    unpinned = "\n".join(line for line in pinned.replace("[models.pinned]", "[models.unpinned]").splitlines()
                         if not line.startswith("hf_adapter_sha256"))
    toml = tmp_path / "models.toml"
    toml.write_text(text + "\n" + pinned + "\n\n" + unpinned + "\n")
    monkeypatch.setenv("LSO_MODELS_TOML", str(toml))
    monkeypatch.setenv("LSO_MODELS_DIR", str(ROOT))  # the shipped entries' adapters/ stay where they are
    monkeypatch.setenv("LSO_MODEL_CACHE", str(tmp_path / "cache"))
    return copy


def test_the_shipped_peft_adapters_have_the_digests_their_entries_pin():
    assert get_entry("smollm2-135m-mpc-discrete").hf_adapter_sha256 == SHIPPED_DIGEST == path_sha256(ROOT / SHIPPED)
    for name in ("smollm2-135m-mpc-discrete", "smollm2-135m-q4_0-mpc-discrete", "smollm2-135m-q4_0-mpc-dagger",
                 "qwen2.5-coder-0.5b-q4_0-mpc-discrete"):
        entry = get_entry(name)
        assert entry.hf_adapter_sha256 == path_sha256(ROOT / entry.hf_adapter), name


def test_a_peft_adapter_changed_in_place_is_refused_before_the_hf_backend_loads_it(adapter):
    assert hf_adapter_path(get_entry("pinned")) == adapter
    _flip(adapter / "adapter_model.safetensors")
    got = path_sha256(adapter)
    with pytest.raises(BackendError) as refused:
        backends.load("pinned", backend="hf")
    assert str(refused.value) == (
        f"model 'pinned': peft adapter folder {adapter} has sha256 {got}, expected {SHIPPED_DIGEST}: restore the "
        f"folder, or update field 'hf_adapter_sha256' in {os.environ['LSO_MODELS_TOML']}")


def test_an_unpinned_peft_adapter_is_held_to_the_digest_of_its_first_use(adapter):
    assert hf_adapter_path(get_entry("unpinned")) == adapter  # first use: recorded
    assert hf_adapter_path(get_entry("unpinned")) == adapter  # the same bytes: accepted
    (adapter / "extra.json").write_text("{}")  # a file added is a change too
    with pytest.raises(BackendError) as refused:
        hf_adapter_path(get_entry("unpinned"))
    assert str(refused.value).startswith(f"model 'unpinned': peft adapter folder {adapter} changed since its first use "
                                         f"(sha256 {path_sha256(adapter)}, recorded {SHIPPED_DIGEST} in ")


def test_a_model_given_by_path_is_checked_against_sha256_or_its_first_use(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("LSO_MODEL_CACHE", str(tmp_path / "cache"))
    copy = tmp_path / "model.gguf"
    shutil.copyfile(model_path(get_entry("smollm2-135m")), copy)
    digest = get_entry("smollm2-135m").sha256
    wrong = "0" * 64
    assert main(["run", "--quiet", "--model", str(copy), "--backend", "llamacpp", "--sha256", wrong,
                 "--timeout", "10", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert err == (f"error: model {copy} has sha256 {digest}, expected {wrong}: the wrong or a corrupt file; "
                   "restore it, or give the sha256 it should have\n")

    engine = backends.load(str(copy), backend="llamacpp")  # first use without --sha256: recorded
    assert engine.describe()["sha256"] == digest
    engine.close()
    _flip(copy)
    changed = hashlib.sha256(copy.read_bytes()).hexdigest()
    with pytest.raises(BackendError) as refused:
        backends.load(str(copy), backend="llamacpp")
    assert str(refused.value).startswith(f"model {copy} changed since its first use (sha256 {changed}, recorded {digest} in ")
    assert str(refused.value).endswith(f"restore it, or if it was replaced on purpose pass --sha256 {changed}")
