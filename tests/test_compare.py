"""`agent compare`: a study runs end to end, resumes after a kill without duplicates, and a model
served through base_url takes part, marked remote. (Memory caps, broken model files and killed
workers: tests/faults.)"""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from comparison.reading.report import write_report
from comparison.running.runner import run_study
from comparison.running.store import ResultStore
from comparison.running.study import StudyError, build, load

ROOT = Path(__file__).resolve().parents[1]
AGENT = str(Path(sys.executable).with_name("agent"))


def _rows(report: str, heading: str) -> list[list[str]]:
    part = report.split(f"## {heading}")[1].split("\n## ")[0]
    lines = [ln for ln in part.splitlines() if ln.startswith("| ") and "---" not in ln]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    return [header] + [[c.strip() for c in ln.strip("|").split("|")] for ln in lines[1:]]


def test_shipped_studies_are_valid_and_expand_to_the_promised_grid():
    onboard = load(ROOT / "studies/onboard.toml")
    assert onboard.profile.threads == 1 and onboard.profile.memory_gib == 2.0 and onboard.profile.latency == "calibrated"
    models = {(j.model, j.profile.memory_gib) for j in onboard.jobs if j.model}
    assert models == {("smollm2-135m-q4_0", 2.0), ("gemma3-270m", 2.0), ("qwen2.5-coder-0.5b-q4_0", 2.0),
                      ("qwen2.5-coder-1.5b-q4_0", 2.0), ("qwen2.5-coder-1.5b-q4_0", 4.0)}
    assert {j.policy for j in onboard.jobs if j.policy} == {"naive", "predictive", "lambert"}
    assert len(onboard.jobs) == (5 + 3) * 4 * 10 and len({j.key for j in onboard.jobs}) == len(onboard.jobs)
    assert onboard.calibration_dir is None  # its cost models live in results/onboard/calibration
    # the other games fly the on-board study's files (Q4_0 where it loads) and its cost models
    local = {"smollm2-135m-q4_0", "gemma3-270m", "qwen2.5-coder-0.5b-q4_0", "qwen2.5-coder-1.5b-q4_0"}
    for game, scenarios in (("lbg1", {"lbg1_lg0_i2", "lbg1_lg1_i2", "lbg1_lg2_i2"}),
                            ("sb1", {"sb1_e1_i2", "sb1_e1_i3", "sb1_e1_i5"})):
        study = load(ROOT / f"studies/{game}.toml")
        assert study.profile.name == "onboard" and study.profile.latency == "calibrated"
        assert {j.scenario for j in study.jobs} == scenarios
        assert Path(study.calibration_dir).resolve() == (ROOT / "results/onboard/calibration").resolve()
        assert {j.model for j in study.jobs if j.model} == local and len(study.jobs) == (4 + 3) * 3 * 5
    experts = load(ROOT / "studies/experts-lbg1-sb1.toml")  # the experts under the 1 s they plan with
    assert {j.policy for j in experts.jobs} == {"mpc", "predictive", "lambert"} and len(experts.jobs) == 3 * 11 * 5
    assert experts.profile.latency == "1000" and not any(j.model for j in experts.jobs)
    paper = load(ROOT / "studies/paper.toml")
    # The README's 20 cells: 47 kept by design, less the 10 that seed 0 showed never burn or never
    # write a call (the fine-tuning prompt untuned among them), and the 13 without hand-written
    # replies and 4 free ones that more seeds could not make their model's closest
    # (tests/test_study_cuts.py), each 4 scenarios x 3 seeds.
    cells = {(j.model, j.strategy, j.mode) for j in paper.jobs if j.model}
    assert {s for _, s, _ in cells} == {"augmented+fewshot", "compact+fewshot"}
    assert len(cells) == 20 and len(paper.jobs) == (20 + 3) * 4 * 3
    assert len({j.key for j in paper.jobs}) == len(paper.jobs)


@pytest.mark.parametrize("data,message", [
    ({"scenarios": ["pe1_e9_i3"], "baselines": ["naive"]}, "unknown scenario 'pe1_e9_i3'"),
    ({"scenarios": ["pe1_e1_i3"], "baselines": ["smart"]}, "unknown baseline 'smart'"),
    ({"scenarios": ["pe1_e1_i3"], "models": ["smollm2-135m"], "strategies": ["cot+fewshot"]}, "fewshot replies"),
    ({"scenarios": ["pe1_e1_i3"], "baselines": ["naive"], "profile": "space"}, "profile 'space' is not defined"),
    ({"scenarios": ["pe1_e1_i3"], "baselines": ["naive"], "colour": 1}, "unknown key 'colour'"),
    ({"scenarios": ["pe1_e1_i3"], "baselines": ["naive"], "profiles": {"tiny": {"memory_gib": -1}}, "profile": "tiny"}, "memory_gib"),
])
def test_bad_studies_name_the_field(data, message):
    with pytest.raises(StudyError, match=message):
        build(data, "my-study.toml")


def _baseline_study(seeds: int):
    return {"name": "resume", "scenarios": ["pe1_e1_i3", "pe1_e2_i3"], "baselines": ["naive", "predictive"],
            "seeds": seeds, "profiles": {"exact": {"latency": "none"}}, "profile": "exact",
            "env": {"episode_timeout": 60.0}}


def test_resume_after_a_kill_gives_the_clean_runs_episode_set_without_duplicates(tmp_path):
    study_file = tmp_path / "resume.toml"
    study_file.write_text('name = "resume"\nscenarios = ["pe1_e1_i3", "pe1_e2_i3"]\nbaselines = ["naive", "predictive"]\n'
                          'seeds = 4\nprofile = "exact"\n[profiles.exact]\nlatency = "none"\n[env]\nepisode_timeout = 60.0\n')
    assert load(study_file).jobs == build(_baseline_study(seeds=4), "x").jobs
    killed, clean = tmp_path / "killed", tmp_path / "clean"
    cmd = [AGENT, "compare", str(study_file), "--out", str(killed), "--batch-size", "2", "--workers", "1"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    results = killed / "results.jsonl"
    deadline = time.time() + 300
    while time.time() < deadline and (not results.exists() or len(results.read_text().splitlines()) < 3):
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the whole study, workers included, mid-run
    proc.wait()
    partial = len(results.read_text().splitlines())
    assert 3 <= partial < 16, "the kill should land mid-study"

    assert subprocess.run(cmd, cwd=ROOT, capture_output=True, timeout=600).returncode == 0
    run_study(build(_baseline_study(seeds=4), "resume.toml"), clean, workers=1)

    raw = [json.loads(ln) for ln in results.read_text().splitlines()]
    ok_keys = [r["key"] for r in raw if r["status"] == "ok"]
    assert len(ok_keys) == len(set(ok_keys)) == 16  # every episode exactly once
    resumed = ResultStore(results).records()
    fresh = ResultStore(clean / "results.jsonl").records()
    assert set(resumed) == set(fresh)
    for key in fresh:  # same seeds, same simulator: the same episodes, bit for bit
        assert resumed[key]["result"]["closest_approach"] == fresh[key]["result"]["closest_approach"]


@pytest.mark.slow
def test_small_study_end_to_end_report_has_every_column_with_real_values(tmp_path):
    study = build({"name": "small", "models": ["smollm2-135m"], "strategies": ["compact+fewshot", "augmented+fewshot"],
                   "baselines": ["lambert"], "scenarios": ["pe1_e1_i3", "pe1_e3_i3"], "seeds": 2, "profile": "onboard",
                   "env": {"episode_timeout": 40.0}}, "small.toml")
    store = run_study(study, tmp_path)
    records = store.records()
    assert len(records) == 2 * 2 * 2 + 2 * 2 and all(r["status"] == "ok" for r in records.values()), \
        [r.get("error") for r in records.values() if r["status"] != "ok"]
    rec = next(r for r in records.values() if r["job"]["model"])
    assert rec["environment"]["cpu"] and rec["environment"]["packages"]["llama-cpp-python"]
    assert rec["operator"]["sha256"] == "b179c9523d0e6a0f98a330c7562b682750a6f8c8c15e5bc70ea373728110db53"
    assert rec["job"]["profile"]["threads"] == 1 and rec["peak_memory_mb"] > 50

    report = write_report(tmp_path).read_text()
    for scenario in ("PE1_E1_I3", "PE1_E3_I3"):
        rows = _rows(report, scenario)
        header, body = rows[0], rows[1:]
        model_rows = [r for r in body if r[0].startswith("smollm2-135m")]
        assert len(model_rows) == 2 and any(r[0] == "lambert" for r in body)
        for row in model_rows:
            cells = dict(zip(header, row))
            for col, cell in cells.items():
                assert cell not in ("-", "", "nan"), f"{scenario} {row[1]}: column {col!r} is empty"
            assert float(cells["avg [m]"]) >= float(cells["avg CA, continuous [m]"]) > 0
            assert float(cells["measured p50 [ms]"]) > 10
            # latency charged as measured: each decision's charge is its wall time
            assert float(cells["charged p50 [ms]"]) == pytest.approx(float(cells["measured p50 [ms]"]), rel=0.05)
            assert cells["params"] == "135M" and float(cells["file [MB]"]) == pytest.approx(98.4, abs=0.1)
    assert "Published, not ours" in report and "328.2" in report
    for png in ("closest_vs_latency", "closest_vs_size", "distance_over_time", "latency_hist"):
        assert (tmp_path / "plots" / f"{png}.png").stat().st_size > 5000
    assert len((tmp_path / "results.csv").read_text().splitlines()) == 1 + len(records)

    # --report regenerates from the results alone, without flying
    (tmp_path / "report.md").unlink()
    assert subprocess.run([AGENT, "compare", "--report", str(tmp_path)], capture_output=True, timeout=300).returncode == 0
    assert (tmp_path / "report.md").read_text() == report


@pytest.mark.slow
def test_a_model_served_through_base_url_completes_an_onboard_study_and_is_marked_remote(llama_server, tmp_path):
    study = build({"name": "remote", "models": [{"name": "smollm2-135m", "backend": "openai", "base_url": llama_server.url}],
                   "strategies": ["compact"], "baselines": ["naive"], "scenarios": ["pe1_e1_i3"], "seeds": 1,
                   "profile": "onboard", "env": {"episode_timeout": 20.0}, "run": {"max_tokens": 48}}, "remote.toml")
    records = run_study(study, tmp_path).records()
    served = next(r for r in records.values() if r["job"]["model"])
    naive = next(r for r in records.values() if r["job"]["policy"])
    assert served["status"] == "ok", served.get("error")
    # threads and the 2 GiB cap bind this process, not the server: recorded as not applicable
    assert served["remote"] is True and served["not_applicable"] == ["threads", "memory_gib"] and served["cores"] is None
    assert served["operator"]["base_url"] == llama_server.url and served["operator"]["not_applicable"] == ["threads"]
    res = served["result"]
    assert res["decisions"] >= 1 and res["charged_latency_total"] >= res["latency_mean"] * res["decisions"] > 0
    assert naive["status"] == "ok" and naive["remote"] is False and len(naive["cores"]) == 1
    rows = _rows(write_report(tmp_path).read_text(), "PE1_E1_I3")
    cells = dict(zip(rows[0], next(r for r in rows[1:] if r[0].startswith("smollm2"))))
    assert cells["model / baseline"] == "smollm2-135m@openai (remote)" and cells["peak mem [MB]"] == "-"
    assert float(cells["measured p50 [ms]"]) > 0


WALL_CLOCK = {"latency_mean", "latency_p50", "latency_p95", "latency_max", "wall_time", "latency_fit"}


@pytest.mark.slow
def test_a_calibrated_study_calibrates_once_and_reruns_to_the_last_digit(tmp_path):
    data = {"name": "cal", "models": ["smollm2-135m"], "strategies": ["compact+fewshot"], "scenarios": ["pe1_e1_i3"],
            "seeds": 2, "profiles": {"cal": {"threads": 1, "memory_gib": 2.0, "n_ctx": 2048, "latency": "calibrated"}},
            "profile": "cal", "env": {"episode_timeout": 30.0},
            "calibration": {"dir": str(tmp_path / "costs"), "workload": "quick"}}
    study = build(data, "cal.toml")
    first = run_study(study, tmp_path / "first", workers=1).records()
    cost_file = tmp_path / "costs" / "smollm2-135m@cal.json"
    stored = json.loads(cost_file.read_text())
    assert stored["profile"]["threads"] == 1 and stored["clock"] == "thread_cpu"
    assert len(stored["samples"]) >= 8 and stored["machine"]["cpu"] and len(stored["meta"]["load_average_before"]) == 3
    assert all(v >= 0 for v in stored["coefficients_ms"].values()) and stored["coefficients_ms"]["new_prompt_tokens"] > 0
    before = (cost_file.read_bytes(), cost_file.stat().st_mtime_ns)

    second = run_study(study, tmp_path / "second", workers=1).records()
    assert (cost_file.read_bytes(), cost_file.stat().st_mtime_ns) == before  # reused, never re-measured
    assert set(first) == set(second) and all(r["status"] == "ok" for r in first.values())
    for key, rec in first.items():
        a, b = rec["result"], second[key]["result"]
        assert {k: v for k, v in a.items() if k not in WALL_CLOCK} == {k: v for k, v in b.items() if k not in WALL_CLOCK}
        assert rec["series"] == second[key]["series"]
        assert rec["cost_model"]["digest"] == second[key]["cost_model"]["digest"]
    seed0, seed1 = (first[f"smollm2-135m@default|compact+fewshot|cal|pe1_e1_i3|{s}"]["result"] for s in (0, 1))
    assert seed0["charged_latency_total"] != seed1["charged_latency_total"]  # the seeds' jitter differs

    report = write_report(tmp_path / "first").read_text()
    assert "## Latency cost models" in report and "file not found" not in report
    assert "## Is the difference significant?" not in report  # no baseline, no second model: nothing to compare


def test_report_columns_say_which_closest_approach_they_show_and_old_records_stay_honest(tmp_path):
    from comparison.reading.report import aggregate, metric_label

    study = build({"name": "metric", "baselines": ["naive"], "scenarios": ["pe1_e1_i3"], "seeds": 1,
                   "profile": "exact", "profiles": {"exact": {"latency": "none"}}, "run": {"action_duration": 5.0}},
                  "metric.toml")
    records = list(run_study(study, tmp_path, workers=1).records().values())
    res = records[0]["result"]
    assert res["info"]["action_duration"] == 5.0
    assert res["closest_approach"] - res["closest_approach_continuous"] > 5.0  # sampled every 5 s at 78 m/s
    report = write_report(tmp_path).read_text()
    header, row = _rows(report, "PE1_E1_I3")[:2]
    cells = dict(zip(header, row))
    assert float(cells["avg [m]"]) == pytest.approx(res["closest_approach"], abs=0.05)
    assert float(cells["avg CA, continuous [m]"]) == pytest.approx(res["closest_approach_continuous"], abs=0.05)
    assert "KSPDG's sampled figure" in report and "at the end of every step the loop flew (5 s steps)" in report
    # a record from before the sampled metric holds the continuous figure under closest_approach
    old = json.loads(json.dumps(records[0]))
    for k in [k for k in old["result"] if "_continuous" in k]:
        del old["result"][k]
    old["result"]["closest_approach"] = res["closest_approach_continuous"]
    (row,) = aggregate([old])["pe1_e1_i3"]
    assert row["avg"] == row["avg_continuous"] == pytest.approx(res["closest_approach_continuous"])
    assert "minimum over the continuous trajectory" in metric_label([old])


def test_a_model_may_fly_its_own_strategies_beside_the_studys():
    study = build({"name": "own", "models": ["smollm2-135m", {"name": "smollm2-135m-mpc-discrete", "strategies": ["tuned+discrete"]}],
                   "strategies": ["compact+fewshot"], "scenarios": ["pe1_e1_i3", "pe1_e3_i3"], "seeds": 2}, "own.toml")
    cells = {(j.model, j.strategy) for j in study.jobs}
    assert cells == {("smollm2-135m", "compact+fewshot"), ("smollm2-135m-mpc-discrete", "tuned+discrete")}
    assert len(study.jobs) == 2 * 2 * 2 and len({j.key for j in study.jobs}) == 8
    with pytest.raises(StudyError, match="model 'x': strategies must be a non-empty list"):
        build({"models": [{"name": "x", "strategies": []}], "scenarios": ["pe1_e1_i3"]}, "bad.toml")
    with pytest.raises(StudyError, match="model 'x'"):
        build({"models": [{"name": "x", "strategies": ["no-such-part"]}], "scenarios": ["pe1_e1_i3"]}, "bad.toml")


def test_a_slow_model_may_fly_fewer_seeds_than_the_study():
    study = build({"name": "few", "models": ["smollm2-135m", {"name": "qwen2.5-coder-0.5b", "seeds": 2},
                                            {"name": "gemma3-270m", "seeds": [7]}],
                   "baselines": ["naive"], "scenarios": ["pe1_e1_i3", "pe1_e3_i3"], "seeds": 5}, "few.toml")
    seeds = {}
    for j in study.jobs:
        seeds.setdefault(j.model or j.policy, set()).add(j.seed)
    assert seeds == {"smollm2-135m": {0, 1, 2, 3, 4}, "qwen2.5-coder-0.5b": {0, 1}, "gemma3-270m": {7},
                     "naive": {0, 1, 2, 3, 4}}
    assert len(study.jobs) == (5 + 2 + 1 + 5) * 2
    with pytest.raises(StudyError, match="model 'x': seeds must be >= 1"):
        build({"models": [{"name": "x", "seeds": 0}], "scenarios": ["pe1_e1_i3"]}, "bad.toml")
    with pytest.raises(StudyError, match="model 'x': seeds must be a count or a list of integers"):
        build({"models": [{"name": "x", "seeds": [1.5]}], "scenarios": ["pe1_e1_i3"]}, "bad.toml")


def test_models_flag_keeps_what_the_study_file_says_about_each_chosen_model(tmp_path):
    """`agent compare studies/finetune.toml --models TUNED` once flew the tuned model on the study's
    untuned prompt (compact+fewshot, 3x its decision time) because --models dropped its table."""
    import argparse

    from comparison.cli import _study

    study_file = tmp_path / "s.toml"
    study_file.write_text('models = [{ name = "smollm2-135m-q4_0-mpc-discrete", strategies = ["tuned+discrete"] },\n'
                          '          { name = "gemma3-270m", seeds = 1 }, "smollm2-135m"]\n'
                          'strategies = ["compact+fewshot"]\nbaselines = ["mpc"]\nscenarios = ["pe1_e1_i3"]\nseeds = 3\n')
    args = argparse.Namespace(study=str(study_file), models="smollm2-135m-q4_0-mpc-discrete,gemma3-270m,qwen2.5-coder-0.5b",
                              strategies=None, modes=None, scenarios=None, baselines=None, seeds=None, profile=None)
    cells = {}
    for j in _study(args).jobs:
        cells.setdefault((j.model or j.policy, j.strategy), set()).add(j.seed)
    assert cells == {("smollm2-135m-q4_0-mpc-discrete", "tuned+discrete"): {0, 1, 2}, ("gemma3-270m", "compact+fewshot"): {0},
                     ("qwen2.5-coder-0.5b", "compact+fewshot"): {0, 1, 2}, ("mpc", "-"): {0, 1, 2}}


def test_records_name_the_commit_and_only_a_change_of_code_marks_it_dirty(tmp_path):
    """A study appends to results/ as it goes; that must not mark its later records "+dirty"."""
    from agent.environment import commit

    def git(*args: str) -> None:
        subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=tmp_path, check=True,
                       capture_output=True)

    git("init", "-q")
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "results.jsonl").write_text("{}\n")
    (tmp_path / "policy.py").write_text("GAIN = 1\n")
    git("add", ".")
    git("commit", "-q", "-m", "one")
    clean = commit(tmp_path)
    assert clean is not None and len(clean) == 12 and "+" not in clean
    (tmp_path / "results" / "results.jsonl").write_text("{}\n{}\n")  # the study's second record
    assert commit(tmp_path) == clean
    (tmp_path / "policy.py").write_text("GAIN = 2\n")  # the code that flies changed
    assert commit(tmp_path) == clean + "+dirty"
