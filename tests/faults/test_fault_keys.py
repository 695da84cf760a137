"""Keys never written: a known fake key, read from a per-model `api_key_env`, really used (the server
refuses requests without it) and deliberately routed into what gets written (it is also the served
model's name), is found in no file a run and a study write, nor in what they print."""
from __future__ import annotations

import os
import secrets
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from agent.transcript import read
from backends.secrets import redact
from backends.registry import models_toml_path
from tests.servers import LlamaServer

ROOT = Path(__file__).resolve().parents[2]
AGENT = str(Path(sys.executable).with_name("agent"))


@pytest.mark.slow
def test_a_fake_key_is_in_no_file_a_run_and_a_study_write(tmp_path):
    key = "lso-fake-" + secrets.token_hex(16)
    server = LlamaServer(tmp_path / "server.log", alias=key, api_key=key).start()
    try:
        with pytest.raises(urllib.error.HTTPError) as refused:  # the server enforces the key
            urllib.request.urlopen(server.url + "/models", timeout=30)
        assert refused.value.code == 401
        toml = tmp_path / "models.toml"
        toml.write_text(models_toml_path().read_text() + (
            f'\n[models.served]\nbackends = ["openai"]\nmodel = "{key}"\nbase_url = "{server.url}"\n'
            'api_key_env = "LSO_FAKE_KEY"\nparameters = "135M"\ncontext_length = 2048\nlicence = "Apache-2.0"\n'))
        env = {**os.environ, "LSO_FAKE_KEY": key, "LSO_MODELS_TOML": str(toml)}
        run = subprocess.run([AGENT, "run", "--model", "served", "--scenario", "pe1_e1_i3", "--strategy", "compact",
                              "--latency", "none",
                              "--timeout", "15", "--max-tokens", "48", "--out", str(tmp_path / "run")],
                             cwd=ROOT, capture_output=True, text=True, timeout=600, env=env)
        assert run.returncode == 0, run.stderr
        study = tmp_path / "keys.toml"
        study.write_text('name = "keys"\nmodels = ["served"]\nstrategies = ["compact"]\nbaselines = ["naive"]\n'
                         'scenarios = ["pe1_e1_i3"]\nseeds = 1\nprofile = "onboard"\n[env]\nepisode_timeout = 15.0\n'
                         '[run]\nmax_tokens = 48\n')
        cmp_ = subprocess.run([AGENT, "compare", str(study), "--out", str(tmp_path / "study")], cwd=ROOT,
                              capture_output=True, text=True, timeout=600, env=env)
        assert cmp_.returncode == 0, cmp_.stderr
    finally:
        server.stop()
    header = next(read(tmp_path / "run" / "pe1_e1_i3_seed0" / "transcript.jsonl"))
    assert header["operator"]["remote_model"] == "[redacted]"  # it would have been written there
    records = list(read(tmp_path / "run" / "pe1_e1_i3_seed0" / "transcript.jsonl"))
    decisions = [r for r in records if r["type"] == "decision"]
    answered = [d for d in decisions if not (d["error"] or "").startswith("backend unavailable")]
    assert len(decisions) == 3 and answered  # the server answered: it took the key, so the key was sent
    written = [p for folder in ("run", "study") for p in (tmp_path / folder).rglob("*") if p.is_file()]
    assert {p.suffix for p in written} >= {".jsonl", ".json", ".md", ".csv", ".png"}
    leaks = [str(p) for p in written if key.encode() in p.read_bytes()]
    leaks += [name for name, text in (("run output", run.stdout + run.stderr),
                                      ("compare output", cmp_.stdout + cmp_.stderr)) if key in text]
    assert leaks == []


@pytest.mark.parametrize("text,expected", [
    ("Authorization: Bearer abc.def-123456789", "Authorization: [redacted]"),
    ('{"headers": {"authorization": "Basic dXNlcjpwYXNzd29yZA=="}}', '{"headers": {"authorization": "[redacted]"}}'),
    ("retrying with bearer tok_0123456789abcdef", "retrying with bearer [redacted]"),
    ("Incorrect API key provided: sk-proj-AbCdEf0123456789xyz.", "Incorrect API key provided: [redacted]."),
    ("key=MY-OWN-KEY-42 in the url", "key=[redacted] in the url"),
    ("nothing to hide: throttle [0.5, 0, 0]", "nothing to hide: throttle [0.5, 0, 0]"),
])
def test_credential_shapes_and_registered_key_values_are_redacted(monkeypatch, text, expected):
    import backends.secrets as sec

    monkeypatch.setenv("SOME_SERVICE_KEY", "MY-OWN-KEY-42")
    monkeypatch.setattr(sec, "_REGISTERED", sec._REGISTERED | {"SOME_SERVICE_KEY"})
    assert redact(text) == expected
