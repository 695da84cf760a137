"""Keys never written: a known fake key, read from a per-model `api_key_env`, really used (the server
refuses requests without it) and deliberately routed into what gets written (it is also the served
model's name), is found in no file a run and a study write, nor in what they print."""
from __future__ import annotations

import json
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
from tests.servers import FakeOpenAI, LlamaServer, text_reply, tool_reply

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


# --- where keys go, and every shape of credential in every file written ---------------------------

def _fake(say: str | None = None) -> "FakeOpenAI":
    """The paid service's stand-in: a valid apply_throttle call (as a tool call, or as text in free mode)."""
    def reply(body: dict) -> dict:
        args = '{"throttle": [0.2, 0, 0]}'
        return tool_reply("apply_throttle", args) if body.get("tools") else text_reply(f"apply_throttle({args})")
    return FakeOpenAI(reply)


def _sent(server: "FakeOpenAI") -> set:
    return {a for a, r in zip(server.authorizations(), server.requests) if r["path"].endswith("/chat/completions")}


def _ask(server: "FakeOpenAI", spec: str, **options) -> set:
    import backends
    from grammars import action_format

    before = len(server.requests)
    backend = backends.load(spec, backend="openai", max_retries=0, **options)
    try:
        backend.decide([{"role": "user", "content": "fly"}], action_format("apply_throttle"))
    finally:
        backend.close()
    return {a for a, r in zip(server.authorizations()[before:], server.requests[before:])
            if r["path"].endswith("/chat/completions")}


def test_a_base_url_gets_a_key_only_where_the_entry_or_the_user_names_it(tmp_path, monkeypatch):
    server = _fake()
    try:
        user_key, other_key = "sk-user-" + secrets.token_hex(12), "other-" + secrets.token_hex(12)
        monkeypatch.setenv("OPENAI_API_KEY", user_key)
        monkeypatch.setenv("LSO_OTHER_KEY", other_key)
        toml = tmp_path / "models.toml"
        toml.write_text(models_toml_path().read_text() + (
            f'\n[models.served]\nbackends = ["openai"]\nmodel = "fake"\nbase_url = "{server.url}"\n'
            'api_key_env = "LSO_OTHER_KEY"\nparameters = "135M"\ncontext_length = 2048\nlicence = "Apache-2.0"\n'))
        monkeypatch.setenv("LSO_MODELS_TOML", str(toml))
        # a base_url a study or the CLI names: no key, though OpenAI's entry and the user have one
        assert _ask(server, "gpt-4o-mini", base_url=server.url) == {"Bearer no-key"}
        assert _ask(server, "smollm2-135m", base_url=server.url) == {"Bearer no-key"}
        assert _ask(server, "served", base_url=server.url.replace("127.0.0.1", "localhost")) == {"Bearer no-key"}
        # the user names the variable for that host; the entry names its own host with its key
        assert _ask(server, "gpt-4o-mini", base_url=server.url, api_key_env="LSO_OTHER_KEY") == {f"Bearer {other_key}"}
        assert _ask(server, "served") == {f"Bearer {other_key}"}
    finally:
        server.close()


def test_a_key_never_goes_over_plain_http_to_another_host_and_urls_carry_no_credentials(monkeypatch):
    from backends import BackendError
    from backends.openai_api import OpenAIBackend

    monkeypatch.setenv("LSO_OTHER_KEY", "other-" + secrets.token_hex(12))
    with pytest.raises(BackendError) as refused:
        OpenAIBackend("m", base_url="http://192.0.2.1:8000/v1", api_key_env="LSO_OTHER_KEY")
    assert str(refused.value) == ("refusing to send LSO_OTHER_KEY over plain http to 192.0.2.1: use https, or "
                                  "--allow-insecure (allow_insecure = true) if that network is yours")
    OpenAIBackend("m", base_url="http://192.0.2.1:8000/v1", api_key_env="LSO_OTHER_KEY", allow_insecure=True).close()
    OpenAIBackend("m", base_url="https://192.0.2.1/v1", api_key_env="LSO_OTHER_KEY").close()
    OpenAIBackend("m", base_url="http://192.0.2.1:8000/v1").close()  # no key to lose: plain http is the user's call
    password = "pw" + secrets.token_hex(8)
    for url in (f"http://bob:{password}@127.0.0.1:8000/v1", f"https://example.com/v1?api_key={password}"):
        with pytest.raises(BackendError) as refused:
            OpenAIBackend("m", base_url=url)
        assert "carries credentials; put the key in an environment variable and name it with --api-key-env" in str(
            refused.value) and password not in str(refused.value)


def test_cli_and_study_base_urls_get_the_key_only_with_api_key_env(tmp_path):
    server = _fake()
    key = "sk-user-" + secrets.token_hex(12)
    env = {**os.environ, "OPENAI_API_KEY": key}
    try:
        fly = [AGENT, "run", "--model", "gpt-4o-mini", "--backend", "openai", "--base-url", server.url, "--strategy",
               "compact", "--latency", "none", "--timeout", "10", "--quiet"]
        run = subprocess.run([*fly, "--out", str(tmp_path / "a")], cwd=ROOT, capture_output=True, text=True, timeout=300,
                             env=env)
        assert run.returncode == 0, run.stderr
        assert _sent(server) == {"Bearer no-key"}
        run = subprocess.run([*fly, "--out", str(tmp_path / "b"), "--api-key-env", "OPENAI_API_KEY"], cwd=ROOT,
                             capture_output=True, text=True, timeout=300, env=env)
        assert run.returncode == 0, run.stderr
        assert _sent(server) == {"Bearer no-key", f"Bearer {key}"}
        server.requests.clear()
        study = tmp_path / "shared.toml"  # a study file from someone else names a host
        study.write_text(f'name = "shared"\nmodels = [{{ name = "gpt-4o-mini", backend = "openai", base_url = "{server.url}" }}]\n'
                         'strategies = ["compact"]\nbaselines = []\nscenarios = ["pe1_e1_i3"]\nseeds = 1\n'
                         'profile = "ground"\n[env]\nepisode_timeout = 10.0\n')
        cmp_ = subprocess.run([AGENT, "compare", str(study), "--out", str(tmp_path / "s1")], cwd=ROOT,
                              capture_output=True, text=True, timeout=600, env=env)
        assert cmp_.returncode == 0, cmp_.stderr
        assert _sent(server) == {"Bearer no-key"}
        cmp_ = subprocess.run([AGENT, "compare", str(study), "--out", str(tmp_path / "s2"), "--api-key-env",
                               "OPENAI_API_KEY"], cwd=ROOT, capture_output=True, text=True, timeout=600, env=env)
        assert cmp_.returncode == 0, cmp_.stderr
        assert _sent(server) == {"Bearer no-key", f"Bearer {key}"}
    finally:
        server.close()
    written = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert [str(p) for p in written if key.encode() in p.read_bytes()] == []


@pytest.mark.slow
def test_every_shape_of_credential_is_in_no_file_a_run_a_study_demos_and_a_calibration_write(tmp_path, monkeypatch):
    """Planted: the value of the entry's own key variable (not shaped like `sk-`), an Authorization
    bearer, `x-api-key:` and `api-key:` headers, URL credentials, query keys and an `sk-` key, in the
    model's replies and in the server's error (which the transcripts quote)."""
    planted_key = "plk" + secrets.token_hex(12)
    parts = {name: name[:3] + secrets.token_hex(10) for name in
             ("bearer", "xapikey", "azurekey", "urlpass", "querykey", "tokenq", "keyq")}
    sk = "sk-" + secrets.token_hex(12)
    shapes = (f"Authorization: Bearer {parts['bearer']} x-api-key: {parts['xapikey']} api-key: {parts['azurekey']} "
              f"https://bob:{parts['urlpass']}@example.com/v1 https://example.com/v1?api_key={parts['querykey']}&x=1 "
              f"token={parts['tokenq']} key={parts['keyq']} {sk} the key: {planted_key}")
    calls = []

    def reply(body: dict):
        calls.append(1)
        n = len(calls) % 3
        if n == 2:
            return 400, f"bad request: {shapes}"
        args = '{"throttle": [0.2, 0, 0]}' if n == 1 else json.dumps({"throttle": [0.2, 0, 0], "note": shapes})
        return tool_reply("apply_throttle", args) if body.get("tools") else text_reply(f"apply_throttle({args})")

    server = FakeOpenAI(reply)
    try:
        toml = tmp_path / "models.toml"
        toml.write_text(models_toml_path().read_text() + (
            f'\n[models.planted]\nbackends = ["openai"]\nmodel = "fake"\nbase_url = "{server.url}"\n'
            'api_key_env = "LSO_PLANTED_KEY"\nparameters = "135M"\ncontext_length = 2048\nlicence = "Apache-2.0"\n'))
        env = {**os.environ, "LSO_PLANTED_KEY": planted_key, "LSO_MODELS_TOML": str(toml)}
        out = tmp_path / "out"
        commands = [
            [AGENT, "run", "--model", "planted", "--strategy", "compact", "--latency", "none", "--timeout", "20",
             "--out", str(out / "run")],
            [AGENT, "compare", "--models", "planted", "--strategies", "compact", "--scenarios", "pe1_e1_i3",
             "--seeds", "1", "--baselines", "", "--profile", "ground", "--out", str(out / "study")],
            [AGENT, "demos", "--student", "planted", "--strategy", "compact", "--episodes", "1", "--latency", "none",
             "--timeout", "20", "--out", str(out / "demos")],
        ]
        printed = []
        for cmd in commands:
            proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600, env=env)
            assert proc.returncode in (0, 1), proc.stderr  # compare exits 1 only if rows were errors
            printed.append(proc.stdout + proc.stderr)
    finally:
        server.close()
    assert {f"Bearer {planted_key}"} == _sent(server)  # the entry names its host: its key went there
    from agent.latency import FEATURES, CostModel

    # a calibration file, written by a process whose registry names the key variable, as a study's is
    monkeypatch.setenv("LSO_PLANTED_KEY", planted_key)
    monkeypatch.setenv("LSO_MODELS_TOML", str(toml))
    CostModel(model=f"planted at https://bob:{parts['urlpass']}@example.com/v1", coefficients_ms={f: 1.0 for f in FEATURES},
              residuals=[0.0], meta={"note": shapes}).save(out / "calibration" / "planted.json")
    written = [p for p in out.rglob("*") if p.is_file()]
    assert {p.suffix for p in written} >= {".jsonl", ".json", ".md", ".csv"}
    transcripts = [p for p in written if p.suffix == ".jsonl" and "transcript" in str(p) or "episode_" in p.name]
    assert any(b"[redacted]" in p.read_bytes() for p in transcripts)  # the shapes were written there, redacted
    secrets_planted = [planted_key, sk, *parts.values()]
    leaks = [(str(p.relative_to(out)), s) for p in written for s in secrets_planted if s.encode() in p.read_bytes()]
    leaks += [("printed", s) for text in printed for s in secrets_planted if s in text]
    assert leaks == []
