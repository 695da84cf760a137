"""`agent run` and `agent compare` killed with SIGKILL mid-episode, as a power cut would: the
transcript is valid up to its last decision and `agent replay` plots it; the study's rerun resumes,
running again the episode that was cut, with no episode twice and none lost."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from comparison.running.store import ResultStore

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[2]
AGENT = str(Path(sys.executable).with_name("agent"))


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines() if path.exists() else []


def _wait(cond, what: str, timeout: float = 600) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.05)


def _valid_to_last_decision(path: Path) -> list[dict]:
    """Every line but a possibly cut last one is JSON; decisions are numbered 1..n without a gap."""
    lines = _lines(path)
    records = []
    for i, line in enumerate(lines):
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            assert i == len(lines) - 1, f"line {i + 1} of {len(lines)} is not JSON"
    decisions = [r for r in records if r["type"] == "decision"]
    assert records[0]["type"] == "header" and [d["index"] for d in decisions] == list(range(1, len(decisions) + 1))
    assert not any(r["type"] == "result" for r in records)  # it was cut before the end
    return decisions


def test_agent_run_killed_mid_episode_leaves_a_transcript_that_replay_plots(tmp_path):
    out = tmp_path / "run"
    cmd = [AGENT, "run", "--model", "smollm2-135m", "--strategy", "compact", "--latency", "none", "--quiet",
           "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    transcript = out / "pe1_e3_i3_seed0" / "transcript.jsonl"
    _wait(lambda: sum('"type": "decision"' in ln for ln in _lines(transcript)) >= 3, "three decisions")
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    decisions = _valid_to_last_decision(transcript)
    assert len(decisions) >= 3

    replay = subprocess.run([AGENT, "replay", str(transcript), "--out", str(tmp_path / "plots")],
                            capture_output=True, text=True, timeout=300)
    assert replay.returncode == 0, replay.stderr
    assert "no result record: the run was cut short" in replay.stdout
    for png in ("distance.png", "trajectory.png"):
        assert (tmp_path / "plots" / png).stat().st_size > 10_000
    kept = transcript.read_text()
    again = subprocess.run(cmd[:-2] + ["--timeout", "10", "--out", str(out)], cwd=ROOT, capture_output=True, timeout=600)
    assert again.returncode == 0
    assert transcript.read_text() == kept and (out / "pe1_e3_i3_seed0-2" / "result.json").exists()  # kept, not overwritten


def test_agent_compare_killed_mid_model_episode_resumes_with_nothing_twice_and_nothing_lost(tmp_path):
    study = tmp_path / "kill.toml"
    study.write_text('name = "kill"\nmodels = ["smollm2-135m"]\nstrategies = ["compact"]\nbaselines = ["naive"]\n'
                     'scenarios = ["pe1_e1_i3"]\nseeds = 2\nprofile = "onboard"\n[env]\nepisode_timeout = 40.0\n')
    out = tmp_path / "out"
    cmd = [AGENT, "compare", str(study), "--out", str(out), "--batch-size", "1", "--workers", "1"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    results = out / "results.jsonl"
    folder = out / "transcripts"
    cut = {}

    def mid_second_model_episode() -> bool:  # one model episode done, the next one 2 decisions in
        if len(_lines(results)) < 1:
            return False
        for t in folder.glob("smollm2*__1.jsonl") if folder.exists() else []:
            if sum('"type": "decision"' in ln for ln in _lines(t)) >= 2:
                cut["path"] = t
                return True
        return False

    _wait(mid_second_model_episode, "the second model episode to be under way")
    os.killpg(proc.pid, signal.SIGKILL)  # the study, its worker included
    proc.wait()
    before = [json.loads(ln) for ln in _lines(results)]
    assert [r["job"]["seed"] for r in before] == [0] and before[0]["status"] == "ok"
    _valid_to_last_decision(cut["path"])
    shutil.copy(cut["path"], tmp_path / "cut.jsonl")
    replay = subprocess.run([AGENT, "replay", str(tmp_path / "cut.jsonl")], capture_output=True, text=True, timeout=300)
    assert replay.returncode == 0, replay.stderr

    assert subprocess.run(cmd, cwd=ROOT, capture_output=True, timeout=900).returncode == 0
    raw = [json.loads(ln) for ln in _lines(results)]
    assert raw[0] == before[0]  # what was written stays as it was
    keys = [r["key"] for r in raw]
    assert len(keys) == len(set(keys)) == 4 and all(r["status"] == "ok" for r in raw)  # nothing twice, none lost
    assert set(ResultStore(results).records()) == set(keys)
