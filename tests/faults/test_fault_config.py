"""Malformed models.toml and study files, as a user writes them: one line naming the file, the entry or
field and the fix, exit status 2, no traceback, and nothing written."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from agent.cli import main

ROOT = Path(__file__).resolve().parents[2]

MODELS = [
    ('[models.m]\nbackends = ["llamacpp"]\n', "[models.m] missing required field 'parameters'"),
    ('[models.m\n', "not valid TOML"),
    ('[models.m]\nbackends = "llamacpp"\nparameters = "1M"\ncontext_length = 1\nlicence = "MIT"\n',
     "[models.m] field 'backends' must be a list of backend names, got string 'llamacpp'"),
    ('[model.m]\n', "unknown top-level table 'model'"),
    (b"\xff\xfe\x00", "not valid TOML"),
]
STUDIES = [
    ('name = "s"\nbaselines = ["naive"]\n', "scenarios must be a non-empty list"),
    ('scenarios = ["pe1_e1_i3"]\nbaselines = ["naive"]\nseeds = -1\n', "seeds must be >= 1"),
    ('scenarios = ["pe1_e1_i3"\n', "not valid TOML"),
    ('scenarios = ["pe1_e1_i3"]\nmodels = [{ name = "x", base_url = "http://127.0.0.1:1/v1" }]\n',
     "base_url needs backend = \"openai\""),
    ('scenarios = ["pe1_e1_i3"]\nbaselines = ["naive"]\n[run]\nspeed = 2\n', "[run] allows only"),
    # checked whole before anything flies (each of these once made every row an error and exit 0)
    ('scenarios = ["pe1_e1_i3"]\nmodels = ["smollm2-13m"]\n', "model 'smollm2-13m': 'smollm2-13m' is not a model in"),
    ('scenarios = ["pe1_e1_i3"]\nmodels = [{ name = "smollm2-135m", backend = "llama" }]\n',
     "model 'smollm2-135m': unknown backend 'llama'; choose from llamacpp, hf, openai"),
    ('scenarios = ["pe1_e1_i3"]\nbaselines = ["naive"]\n[env]\nepisode_timout = 60\n', "[env] for pe1_e1_i3: "),
    ('scenarios = ["pe1_e1_i3"]\nbaselines = ["naive"]\n[run]\ninterval = -5\n',
     "[run] interval = -5: must be a positive number of seconds"),
    ('scenarios = ["pe1_e1_i3"]\nbaselines = ["naive"]\n[run]\non_failure = "drift"\n', "choose coast or hold"),
    ('scenarios = ["pe1_e1_i3"]\nbaselines = ["naive"]\nprofile = "p"\n[profiles.p]\nmemory_gib = 0.01\n',
     "memory_gib 0.01 is below 0.25 GiB"),
    ('scenarios = ["pe1_e1_i3"]\nbaselines = ["naive"]\nprofile = "p"\n[profiles.p]\nthreads = 100000\n',
     "threads 100000 is more than 1024"),
    ('scenarios = ["pe1_e1_i3"]\nbaselines = ["naive"]\nprofile = "p"\n[profiles.p]\nn_ctx = 1000000000\n',
     "n_ctx 1000000000 is more than"),
    ('scenarios = ["pe1_e1_i3"]\nbaselines = ["naive"]\nprofile = "p"\n[profiles.p]\nthreads = 1024\n',
     "profile 'p' asks 1024 threads a batch; this machine has"),
    (b"\xff\xfe", "not valid TOML"),
]


def _write(path: Path, text: str | bytes) -> Path:
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


@pytest.mark.parametrize("text,message", MODELS)
def test_a_malformed_models_toml_is_one_line_naming_it(tmp_path, monkeypatch, capsys, text, message):
    toml = _write(tmp_path / "models.toml", text)
    monkeypatch.setenv("LSO_MODELS_TOML", str(toml))
    assert main(["run", "--model", "m", "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {toml}: ") and message in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


@pytest.mark.parametrize("text,message", STUDIES)
def test_a_malformed_study_file_is_one_line_naming_it(tmp_path, capsys, text, message):
    study = _write(tmp_path / "bad.toml", text)
    assert main(["compare", str(study), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {study}: ") and message in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_the_installed_command_prints_no_traceback_for_a_broken_models_toml(tmp_path):
    toml = _write(tmp_path / "models.toml", "[models.m\n")
    proc = subprocess.run([str(Path(sys.executable).with_name("agent")), "models", "list"], capture_output=True,
                          text=True, timeout=120, env={**os.environ, "LSO_MODELS_TOML": str(toml)})
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith(f"error: {toml}: not valid TOML") and proc.stderr.count("\n") == 1
