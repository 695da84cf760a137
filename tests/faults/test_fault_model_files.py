"""Model files gone bad, and a model too big for its cap: each is named for what it is.

Missing, truncated and corrupted files are one-line errors naming the file (a file rewritten in
place with its old size and mtime included: the verification record holds the ctime, which every
write moves and nothing sets back). In a study, a memory cap below the model's needs is
`out_of_memory`, proven by loading it again without the cap; a truncated GGUF under the same cap
is an `error` that names the file; a worker that segfaults under a cap is an `error`, not a guess
at memory; and out-of-memory rows run again when the profile's cap changes."""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import threading
import time
from pathlib import Path

import pytest

from agent.cli import main
from comparison.reading.report import write_report
from comparison.running.runner import run_study
from comparison.running.study import build
from backends.registry import get_entry, model_path, models_toml_path

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture()
def registry(tmp_path, monkeypatch):
    """The shipped models.toml plus `copy` (SmolLM2 at a path of ours) and `absent` (a file nobody has)."""
    source = model_path(get_entry("smollm2-135m"))
    copy = tmp_path / "copy.gguf"
    shutil.copyfile(source, copy)
    entry = get_entry("smollm2-135m")
    extra = (f'\n[models.copy]\nbackends = ["llamacpp"]\npath = "{copy}"\nsha256 = "{entry.sha256}"\nsize = {entry.size}\n'
             'parameters = "135M"\nquantisation = "Q4_1"\ncontext_length = 8192\nchat_format = "gguf"\nlicence = "Apache-2.0"\n'
             f'\n[models.absent]\nbackends = ["llamacpp"]\npath = "{tmp_path / "absent.gguf"}"\nsha256 = "{"0" * 64}"\n'
             'size = 1000\nparameters = "1M"\nquantisation = "none"\ncontext_length = 2048\nchat_format = "chatml"\nlicence = "MIT"\n')
    toml = tmp_path / "models.toml"
    toml.write_text(models_toml_path().read_text() + extra)
    monkeypatch.setenv("LSO_MODELS_TOML", str(toml))
    monkeypatch.setenv("LSO_MODEL_CACHE", str(tmp_path / "cache"))
    return copy, entry


def _run_error(capsys, *args: str) -> str:
    assert main(["run", "--quiet", "--timeout", "10", *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ")
    return err.strip()


def test_missing_truncated_and_rewritten_model_files_are_one_line_errors_naming_the_file(registry, capsys, tmp_path):
    copy, entry = registry
    assert main(["models", "verify", "copy"]) == 0  # hashed once; the record lets later loads skip the hash
    stat = copy.stat()
    with open(copy, "r+b") as f:  # corrupt 4 KiB in the middle, same size, then put the mtime back
        f.seek(entry.size // 2)
        f.write(os.urandom(4096))
    os.utime(copy, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    assert copy.stat().st_mtime_ns == stat.st_mtime_ns and copy.stat().st_size == stat.st_size
    record = json.loads((tmp_path / "cache" / ".verified" / "copy.json").read_text())
    assert record["mtime_ns"] == stat.st_mtime_ns and record["ctime_ns"] != copy.stat().st_ctime_ns  # the ctime tells
    got = hashlib.sha256(copy.read_bytes()).hexdigest()
    assert _run_error(capsys, "--model", "copy") == (
        f"error: model 'copy' file {copy} has sha256 {got}, expected {entry.sha256}: the file is corrupt or another "
        "file; delete it and run `agent models fetch copy`")

    with open(copy, "r+b") as f:
        f.truncate(entry.size // 3)
    assert _run_error(capsys, "--model", "copy") == (
        f"error: model 'copy' file {copy} is {entry.size // 3} bytes, expected {entry.size}: the file is incomplete "
        "or another file; delete it and run `agent models fetch copy`")
    assert _run_error(capsys, "--model", str(copy), "--backend", "llamacpp").startswith(
        f"error: llama.cpp could not load {copy} (")  # no entry to check it against: llama.cpp refuses it
    copy.unlink()
    assert _run_error(capsys, "--model", "copy") == (
        f"error: model 'copy' is not installed (no file at {copy}); run `agent models fetch copy`")


def _study(models: list[str], gib: float) -> object:
    return build({"name": "files", "models": models, "strategies": ["compact"], "scenarios": ["pe1_e1_i3"],
                  "baselines": ["naive"],
                  "seeds": 1, "profiles": {"tiny": {"threads": 1, "memory_gib": gib, "n_ctx": 8192}},
                  "profile": "tiny", "env": {"episode_timeout": 15.0}}, "files.toml")


def test_a_cap_below_the_model_is_out_of_memory_a_truncated_file_an_error_and_a_new_cap_reruns(registry, tmp_path):
    copy, entry = registry
    truncated = tmp_path / "truncated.gguf"
    truncated.write_bytes(copy.read_bytes()[: entry.size // 2])
    out = tmp_path / "study"
    records = run_study(_study(["smollm2-135m", str(truncated), "absent"], 0.8), out).records()
    by_model = {r["job"]["model"]: r for r in records.values()}
    # the naive baseline flies under the same 0.8 GiB cap (its process maps about 0.5; the model with an 8k context, 1.1)
    assert by_model[None]["status"] == "ok"
    assert by_model["smollm2-135m"]["status"] == "out_of_memory"
    assert by_model["smollm2-135m"]["error"].startswith("does not fit in 0.8 GiB (it loads without the cap): ")
    assert by_model[str(truncated)]["status"] == "error"
    assert by_model[str(truncated)]["error"].startswith(f"BackendError: llama.cpp could not load {truncated} (")
    assert by_model["absent"]["status"] == "error" and by_model["absent"]["error"].startswith(
        f"BackendError: model 'absent' has no file on {os.uname().nodename} (its entry's path is {tmp_path}/absent.gguf)")

    assert "**out of memory**: does not fit in 0.8 GiB" in write_report(out).read_text()

    again = run_study(_study(["smollm2-135m", str(truncated), "absent"], 2.0), out).records()  # the cap changed
    assert again[by_model["smollm2-135m"]["key"]]["status"] == "ok"
    assert again[by_model[str(truncated)]["key"]]["status"] == "error"  # errors are always retried; still broken
    lines = (out / "results.jsonl").read_text().splitlines()
    assert len(lines) == 4 + 3 and len(again) == 4  # appended, never rewritten (naive done: not rerun)


def test_a_worker_that_segfaults_under_a_cap_is_an_error_row_and_the_study_goes_on(tmp_path):
    study = build({"name": "segv", "models": ["smollm2-135m"], "strategies": ["compact"], "baselines": ["naive"],
                   "scenarios": ["pe1_e1_i3"], "seeds": 2, "profiles": {"capped": {"threads": 1, "memory_gib": 2.0}},
                   "profile": "capped", "env": {"episode_timeout": 60.0}}, "segv.toml")
    results = tmp_path / "results.jsonl"
    killed: list[int] = []

    def saboteur() -> None:  # the first model episode done, the worker crashes in the second
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline:
            for line in results.read_text().splitlines() if results.exists() else []:
                rec = json.loads(line)
                if rec["job"]["model"] and rec["status"] == "ok":
                    time.sleep(0.3)
                    os.kill(rec["worker_pid"], signal.SIGSEGV)
                    killed.append(rec["worker_pid"])
                    return
            time.sleep(0.05)

    thread = threading.Thread(target=saboteur, daemon=True)
    thread.start()
    records = run_study(study, tmp_path, workers=1, batch_size=2).records()
    thread.join(timeout=5)
    assert killed
    model = sorted((r for r in records.values() if r["job"]["model"]), key=lambda r: r["job"]["seed"])
    assert [r["status"] for r in model] == ["ok", "error"]
    assert model[1]["error"] == "worker killed by SIGSEGV before finishing this episode"
    assert [r["status"] for r in records.values() if r["job"]["policy"]] == ["ok", "ok"]  # the study went on
