"""The `agent` command as a user meets it: outputs on disk, one-line errors, exit codes."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from agent.cli import main

ROOT = Path(__file__).resolve().parents[1]


def agent(*args, env=None):
    """Run the installed console script, as a user would."""
    exe = Path(sys.executable).with_name("agent")
    return subprocess.run([str(exe), *args], capture_output=True, text=True, cwd=ROOT, timeout=600,
                          env={**os.environ, **(env or {})})


def test_run_a_baseline_writes_transcript_result_and_two_plots(tmp_path):
    out = tmp_path / "run"
    assert main(["run", "--policy", "naive", "--scenario", "pe1_e1_i3", "--episodes", "2", "--seed", "3",
                 "--out", str(out), "--quiet"]) == 0
    for seed in (3, 4):
        folder = out / f"pe1_e1_i3_seed{seed}"
        result = json.loads((folder / "result.json").read_text())
        assert result["seed"] == seed and result["operator"] == "naive"
        assert 0 < result["closest_approach"] < 2700
        assert (folder / "distance.png").stat().st_size > 10_000
        assert (folder / "trajectory.png").stat().st_size > 10_000
        lines = (folder / "transcript.jsonl").read_text().splitlines()
        assert json.loads(lines[0])["type"] == "header" and json.loads(lines[-1])["type"] == "result"
    assert len((out / "results.jsonl").read_text().splitlines()) == 2


def test_replay_prints_and_plots_a_finished_run(tmp_path, capsys):
    out = tmp_path / "run"
    main(["run", "--policy", "predictive", "--scenario", "pe1_e3_i3", "--out", str(out), "--quiet"])
    transcript = out / "pe1_e3_i3_seed0" / "transcript.jsonl"
    plots = tmp_path / "replay"
    capsys.readouterr()
    assert main(["replay", str(transcript), "--out", str(plots)]) == 0
    printed = capsys.readouterr().out
    assert "closest_approach" in printed and "decisions" in printed
    assert (plots / "distance.png").exists() and (plots / "trajectory.png").exists()


@pytest.mark.parametrize("args,message", [
    (["run", "--scenario", "pe9_e1_i1", "--policy", "naive"], "pe1_e1_i1"),
    (["run", "--strategy", "augmnted", "--model", "smollm2-135m"], "unknown strategy part 'augmnted'"),
    (["run", "--model", "no-such-model"], "no-such-model"),
    (["run", "--model", "/nowhere/mistral.gguf", "--backend", "llamacpp"], "/nowhere/mistral.gguf"),
    (["run", "--latency", "soon", "--policy", "naive"], "latency 'soon' is not valid"),
    (["run", "--latency", "calibrated", "--cost-model", "results/calibration/smollm2-135m@onboard.json",
      "--model", "smollm2-135m", "--threads", "2"], "calibrated with threads=1, this run has 2"),
    (["replay", "/nowhere/transcript.jsonl"], "no transcript at /nowhere/transcript.jsonl"),
])
def test_user_errors_print_one_line_naming_the_fix_and_exit_2(args, message):
    proc = agent(*args)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert message in lines[0]
    assert "Traceback" not in proc.stderr


def test_models_list_verify_and_fetch_report_the_installed_default_model():
    listing = agent("models", "list")
    assert listing.returncode == 0
    row = next(ln for ln in listing.stdout.splitlines() if "smollm2-135m" in ln)
    assert "yes" in row and "98 MB" in row
    verify = agent("models", "verify", "smollm2-135m")
    assert verify.returncode == 0 and verify.stdout.startswith("smollm2-135m: ok")
    fetch = agent("models", "fetch", "smollm2-135m")  # idempotent: nothing to do, still verified
    assert fetch.returncode == 0 and "already installed, verified" in fetch.stdout


def test_a_second_run_into_the_same_folder_keeps_the_first_runs_files(tmp_path):
    out = tmp_path / "run"
    args = ["run", "--policy", "naive", "--scenario", "pe1_e1_i3", "--out", str(out), "--quiet", "--timeout", "20"]
    assert main(args) == 0
    first = (out / "pe1_e1_i3_seed0" / "transcript.jsonl").read_text()
    assert main(args) == 0
    assert (out / "pe1_e1_i3_seed0" / "transcript.jsonl").read_text() == first
    assert (out / "pe1_e1_i3_seed0-2" / "transcript.jsonl").exists()
    assert len((out / "results.jsonl").read_text().splitlines()) == 2


@pytest.mark.slow
def test_calibrated_run_uses_the_cached_cost_model_and_reports_its_fit(tmp_path):
    cache = tmp_path / "costs"
    cache.mkdir()
    committed = ROOT / "results/calibration/smollm2-135m@onboard.json"
    (cache / "smollm2-135m@llamacpp-1t-2048ctx.json").write_text(committed.read_text())
    out = tmp_path / "run"
    proc = agent("run", "--model", "smollm2-135m", "--latency", "calibrated", "--threads", "1", "--n-ctx", "2048", "--timeout", "20",
                 "--scenario", "pe1_e1_i3", "--out", str(out), "--quiet", env={"LSO_CALIBRATION_CACHE": str(cache)})
    assert proc.returncode == 0, proc.stderr
    assert "calibrating once" not in proc.stdout and "cost model: " in proc.stdout
    assert "cost model vs measured latency: wall: median error" in proc.stdout
    result = json.loads((out / "pe1_e1_i3_seed0" / "result.json").read_text())
    assert result["info"]["latency"] == "calibrated" and result["charged_latency_total"] > 0
    assert result["latency_fit"]["thread_cpu"]["n"] == result["decisions"] - result["fewshot_decisions"]

def test_a_defect_of_ours_keeps_its_traceback_while_a_users_mistake_is_one_line(monkeypatch, capsys):
    """Only the user-error types become one line: a plain ValueError from our code is a bug and propagates."""
    import agent.cli as cli

    def broken(args):
        raise ValueError("an internal invariant broke")

    monkeypatch.setattr(cli, "_run", broken)
    with pytest.raises(ValueError, match="an internal invariant broke"):
        main(["run", "--policy", "naive"])
    monkeypatch.undo()
    assert main(["run", "--policy", "naive", "--interval", "-1"]) == 2
    assert capsys.readouterr().err == "error: --interval -1: must be greater than 0\n"


@pytest.mark.parametrize("args,message", [
    (["compare", "--report", "/nowhere/study"], "/nowhere/study: no results.jsonl here"),
    (["compare", "studies/baselines.toml", "--workers", "0"], "--workers 0: must be at least 1"),
    (["run", "--policy", "naive", "--timeout", "0"], "--timeout 0: must be greater than 0"),
])
def test_more_user_errors_are_one_line(args, message, capsys):
    assert main(args) == 2
    assert capsys.readouterr().err.startswith(f"error: {message}")
    assert not Path("/nowhere").exists()


@pytest.mark.slow
def test_agent_run_on_a_remote_model_notes_that_threads_do_not_apply_and_flies(llama_server, tmp_path):
    proc = agent("run", "--backend", "openai", "--base-url", llama_server.url, "--model", "smollm2", "--threads", "1",
                 "--strategy", "compact", "--timeout", "10", "--latency", "none", "--max-tokens", "48", "--quiet",
                 "--out", str(tmp_path / "run"))
    assert proc.returncode == 0, proc.stderr
    assert "note: --threads does not apply to a remote model (it runs on the server's compute); ignored" in proc.stdout
    result = json.loads((tmp_path / "run" / "pe1_e3_i3_seed0" / "result.json").read_text())
    assert result["decisions"] == 2
