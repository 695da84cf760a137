"""`agent compare` that cannot lie on resume and stops cleanly: a study whose settings changed
refuses to reuse its records (or, forced, flies the changed cells beside them); one study a
results folder (a lock naming its pid); Ctrl-C and SIGTERM stop it with every record whole and
the next run resumes; a load failure under a cap is out-of-memory only when it is a memory error;
a cut or failed append never leaves half a line; a study with error rows exits non-zero.
Real studies of baselines (no model: seconds), real processes, real signals."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from agent.cli import main
from comparison.reading.report import aggregate
from comparison.running.runner import run_study
from comparison.running.store import ResultStore
from comparison.running.study import StudyError, build, load

ROOT = Path(__file__).resolve().parents[1]
AGENT = str(Path(sys.executable).with_name("agent"))


def _naive(seeds: int = 2, timeout: float = 30.0, **extra: object) -> dict:
    return {"name": "guard", "scenarios": ["pe1_e1_i3"], "baselines": ["naive"], "seeds": seeds,
            "profile": "exact", "profiles": {"exact": {"latency": "none"}}, "env": {"episode_timeout": timeout},
            **extra}


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines() if path.exists() else []


def _wait(cond, what: str, timeout: float = 300) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.05)


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    with open(f"/proc/{pid}/stat") as f:  # a zombie of a process that is not ours to reap
        return f.read().split(")")[-1].split()[0] == "Z"


def test_a_changed_study_refuses_to_resume_naming_what_changed_and_force_flies_it_beside(tmp_path, capsys):
    out = tmp_path / "out"
    first = run_study(build(_naive(), "guard.toml"), out, workers=1).records()
    assert [r["result"]["mission_time"] for r in first.values()] == [30.0, 30.0]
    before = (out / "results.jsonl").read_bytes()

    longer = build(_naive(timeout=60.0), "guard.toml")  # same keys, another [env]
    with pytest.raises(StudyError, match=r"the study changed since these records were flown: \[env\] episode_timeout: "
                                         r"30\.0 -> 60\.0 \(2 episodes\); give another --out, or add --force"):
        run_study(longer, out, workers=1)
    slower = build(_naive(profiles={"exact": {"latency": 150}}), "guard.toml")  # the profile's values, same name
    with pytest.raises(StudyError, match=r"profile 'exact' latency: \"none\" -> \"150\""):
        run_study(slower, out, workers=1)
    capped = build(_naive(profiles={"exact": {"latency": "none", "memory_gib": 2.0}}), "guard.toml")
    with pytest.raises(StudyError, match=r"profile 'exact' memory_gib: 0\.0 -> 2\.0"):  # a cap it might not fit
        run_study(capped, out, workers=1)
    assert (out / "results.jsonl").read_bytes() == before  # nothing flew, nothing was written

    study_file = tmp_path / "guard.toml"
    study_file.write_text('name = "guard"\nscenarios = ["pe1_e1_i3"]\nbaselines = ["naive"]\nseeds = 2\n'
                          'profile = "exact"\n[profiles.exact]\nlatency = "none"\n[env]\nepisode_timeout = 60.0\n')
    assert main(["compare", str(study_file), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "[env] episode_timeout: 30.0 -> 60.0 (2 episodes)" in err

    forced = run_study(longer, out, workers=1, force=True).records()
    assert len(forced) == 4 and all(r["status"] == "ok" for r in forced.values())
    new = [r for r in forced.values() if r["job"]["variant"]]
    assert len(new) == 2 and {r["result"]["mission_time"] for r in new} == {60.0}
    assert all(r["key"].startswith(f"naive|-~{new[0]['job']['variant']}|exact|") for r in new)
    rows = aggregate(list(forced.values()))["pe1_e1_i3"]  # the report keeps them apart
    assert sorted((r["strategy"], r["episodes"]) for r in rows) == [("-", 2), (f"-~{new[0]['job']['variant']}", 2)]

    lines = len(_lines(out / "results.jsonl"))
    again = run_study(build(_naive(timeout=60.0), "guard.toml"), out, workers=1)  # forced once: resumes as is
    assert len(_lines(again.path)) == lines


def test_the_committed_studies_resume_against_their_committed_records():
    """The key did not change: a committed study finds its records, and nothing it finished is refused."""
    from comparison.running.runner import is_done, resume_plan

    names = sorted({p.stem for p in (ROOT / "studies").glob("*.toml")} & {p.name for p in (ROOT / "results").iterdir()})
    assert {"paper", "finetune", "baselines", "lbg1", "sb1"} <= set(names)
    for name in names:
        study = load(ROOT / f"studies/{name}.toml")
        records = ResultStore(ROOT / f"results/{name}/results.jsonl").records()
        plan = resume_plan(study, records, ROOT / f"results/{name}")  # no StudyError: nothing changed
        assert [j.key for j in plan] == [j.key for j in load(ROOT / f"studies/{name}.toml").jobs], name
        ok = sum((records.get(j.key) or {}).get("status") == "ok" for j in plan)
        assert ok > 0 and sum(is_done(records.get(j.key), j) for j in plan) >= ok, name  # every finished one reused


def test_every_committed_record_names_a_clean_commit():
    """Results are data: each record under results/ says which commit flew it, and that commit is
    the whole tree (no "+dirty": a record from uncommitted code names code nobody can check out)."""
    import json

    dirty = {}
    for path in sorted((ROOT / "results").glob("*/results.jsonl")):
        for line in path.read_text().splitlines():
            commit = json.loads(line).get("environment", {}).get("commit") or ""
            if commit.endswith("+dirty"):
                dirty[path.parent.name] = dirty.get(path.parent.name, 0) + 1
    for path in sorted((ROOT / "results").glob("*/*.json")):
        if path.parent.name != "calibration":
            data = json.loads(path.read_text())
            if isinstance(data, dict) and str(data.get("commit", "")).endswith("+dirty"):
                dirty[str(path.relative_to(ROOT / "results"))] = 1
    assert not dirty, f"records flown from uncommitted trees (fly them again from a clean commit): {dirty}"


def test_a_study_with_error_rows_exits_non_zero_and_says_how_many(tmp_path):
    study = tmp_path / "errors.toml"  # a model file this machine lacks: its episodes are error rows
    study.write_text(f'name = "errors"\nmodels = ["{tmp_path}/absent.gguf"]\nstrategies = ["compact"]\n'
                     'baselines = ["naive"]\nscenarios = ["pe1_e1_i3"]\nseeds = 2\nprofile = "exact"\n'
                     '[profiles.exact]\nlatency = "none"\n[env]\nepisode_timeout = 20.0\n')
    proc = subprocess.run([AGENT, "compare", str(study), "--out", str(tmp_path / "out")], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr
    assert "2 of 4 episodes ended in error" in proc.stderr and "a rerun retries them" in proc.stderr
    statuses = sorted(r["status"] for r in ResultStore(tmp_path / "out/results.jsonl").records().values())
    assert statuses == ["error", "error", "ok", "ok"]


def test_an_unwritable_out_is_a_one_line_error_before_anything_flies(tmp_path, capsys):
    (tmp_path / "file").write_text("not a folder")
    study = tmp_path / "s.toml"
    study.write_text('scenarios = ["pe1_e1_i3"]\nbaselines = ["naive"]\n')
    assert main(["compare", str(study), "--out", str(tmp_path / "file" / "out")]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {tmp_path / 'file' / 'out'}: cannot write the results folder (Not a directory); give --out " \
                  "a writable folder\n"


def _long_study(path: Path, seeds: int) -> Path:
    path.write_text(f'name = "long"\nscenarios = ["pe1_e1_i3"]\nbaselines = ["naive"]\nseeds = {seeds}\n'
                    'profile = "exact"\n[profiles.exact]\nlatency = "none"\n[env]\nepisode_timeout = 240.0\n')
    return path


def test_a_second_compare_on_the_same_out_refuses_and_ctrl_c_stops_the_first_cleanly(tmp_path):
    study, out = _long_study(tmp_path / "long.toml", 400), tmp_path / "out"
    cmd = [AGENT, "compare", str(study), "--out", str(out), "--workers", "1", "--batch-size", "400"]
    first = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                             start_new_session=True)
    results = out / "results.jsonl"
    _wait(lambda: len(_lines(results)) >= 2, "two episodes")
    second = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert second.returncode == 2 and second.stderr == (
        f"error: {out} is in use by another agent compare (pid {first.pid}); wait for it to end, or give another --out\n")

    os.killpg(first.pid, signal.SIGINT)  # Ctrl-C in its terminal: the driver and its worker get it
    _, err = first.communicate(timeout=60)
    assert first.returncode == 130
    raw = [json.loads(ln) for ln in _lines(results)]  # every line whole
    assert 2 <= len(raw) < 400 and {r["status"] for r in raw} == {"ok"}  # no error rows for the stop
    assert f"interrupted: {len(raw)} of 400 episodes are in {results}; run the same command again to resume" in err
    assert all(_gone(pid) for pid in {r["worker_pid"] for r in raw})  # no worker went on

    study.write_text(study.read_text().replace("seeds = 400", "seeds = 6"))  # the rest, briefly: it resumes
    more = [json.loads(ln) for ln in _lines(results)]
    assert subprocess.run(cmd, cwd=ROOT, capture_output=True, timeout=300).returncode == 0
    keys = [json.loads(ln)["key"] for ln in _lines(results)]
    assert keys[:len(more)] == [r["key"] for r in more] and len(keys) == len(set(keys)) == max(6, len(more))


def test_sigterm_to_the_driver_alone_stops_the_study_cleanly(tmp_path):
    study, out = _long_study(tmp_path / "long.toml", 400), tmp_path / "out"
    proc = subprocess.Popen([AGENT, "compare", str(study), "--out", str(out), "--workers", "1", "--batch-size", "400"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    results = out / "results.jsonl"
    _wait(lambda: len(_lines(results)) >= 1, "an episode")
    proc.send_signal(signal.SIGTERM)  # a scheduler's stop, to the driver only
    _, err = proc.communicate(timeout=60)
    raw = [json.loads(ln) for ln in _lines(results)]
    assert proc.returncode == 130 and f"interrupted: {len(raw)} of 400 episodes" in err
    assert {r["status"] for r in raw} == {"ok"} and _gone(raw[0]["worker_pid"])


def refuse(operator: object, job: dict) -> dict:
    """A batch's prepare step that fails for a reason that is not memory."""
    raise ValueError("the calibration server said no")


def slow_prepare(operator: object, job: dict) -> dict:
    """A prepare step long enough to be interrupted during the load: says its pid, then waits."""
    Path(os.environ["GUARD_PID_FILE"]).write_text(str(os.getpid()))
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline:
        time.sleep(0.05)
    return {}


def _capped(seeds: int = 2) -> object:
    return build(_naive(seeds, profiles={"capped": {"threads": 1, "memory_gib": 2.0, "latency": "none"}},
                        profile="capped"), "capped.toml")


def test_a_load_failure_under_a_cap_that_is_not_a_memory_error_is_an_error_not_out_of_memory(tmp_path):
    records = run_study(_capped(), tmp_path, workers=1, prepare=f"{__name__}:refuse").records()
    assert [r["status"] for r in records.values()] == ["error", "error"]
    assert all(r["error"] == "ValueError: the calibration server said no" for r in records.values())
    again = run_study(_capped(), tmp_path, workers=1).records()  # errors are retried: the episodes fly now
    assert [r["status"] for r in again.values()] == ["ok", "ok"]


def test_ctrl_c_to_a_worker_during_its_capped_load_is_no_out_of_memory(tmp_path, monkeypatch):
    pid_file = tmp_path / "worker.pid"
    monkeypatch.setenv("GUARD_PID_FILE", str(pid_file))
    done: dict = {}
    thread = threading.Thread(target=lambda: done.update(
        run_study(_capped(), tmp_path / "out", workers=1, prepare=f"{__name__}:slow_prepare").records()))
    thread.start()
    _wait(pid_file.exists, "the worker's load")
    os.kill(int(pid_file.read_text()), signal.SIGINT)
    thread.join(timeout=120)
    assert [r["status"] for r in done.values()] == ["error", "error"]  # retried on the next run, not skipped
    assert all(r["error"] == "worker stopped by Ctrl-C or SIGTERM before finishing this episode" for r in done.values())


def test_a_results_file_cut_mid_line_is_repaired_on_resume_and_that_episode_flies_again(tmp_path):
    out = tmp_path / "out"
    run_study(build(_naive(3), "guard.toml"), out, workers=1)
    results = out / "results.jsonl"
    lines = results.read_bytes().splitlines(keepends=True)
    cut_key = json.loads(lines[-1])["key"]
    results.write_bytes(b"".join(lines[:-1]) + lines[-1][: len(lines[-1]) // 2])  # a kill mid-write
    assert ResultStore(results).records().keys() == {json.loads(ln)["key"] for ln in lines[:-1]}
    run_study(build(_naive(3), "guard.toml"), out, workers=1)
    after = results.read_bytes().splitlines(keepends=True)
    assert after[:2] == lines[:2] and len(after) == 3  # kept as written; the cut line gone, flown again
    assert json.loads(after[2])["key"] == cut_key and json.loads(after[2])["status"] == "ok"


APPEND_UNDER_A_SIZE_LIMIT = """
import json, resource, signal, sys
from comparison.running.store import ResultStore
store = ResultStore(sys.argv[1])
store.append({"key": "a", "status": "ok"})
size = len(open(sys.argv[1], "rb").read())
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a full disk, as a file-size limit: the write stops part way
resource.setrlimit(resource.RLIMIT_FSIZE, (size + 40, resource.RLIM_INFINITY))
try:
    store.append({"key": "b", "status": "ok", "pad": "x" * 1000})
except OSError as exc:
    print(type(exc).__name__, exc)
"""


def test_an_append_that_fails_part_way_leaves_the_file_as_it_was(tmp_path):
    path = tmp_path / "results.jsonl"
    proc = subprocess.run([sys.executable, "-c", APPEND_UNDER_A_SIZE_LIMIT, str(path)], capture_output=True, text=True,
                          timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert "File too large" in proc.stdout and "the line was not written" in proc.stdout
    assert path.read_text() == '{"key": "a", "status": "ok"}\n'  # no half line for the next append to glue onto


def test_agent_run_repairs_a_results_line_cut_by_a_kill(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "results.jsonl").write_text('{"scenario": "pe1_e1_i3", "seed": 0, "closest_appr')  # killed mid-write
    assert main(["run", "--policy", "naive", "--scenario", "pe1_e1_i3", "--timeout", "10", "--latency", "none",
                 "--quiet", "--out", str(out)]) == 0
    lines = _lines(out / "results.jsonl")
    assert len(lines) == 1 and json.loads(lines[0])["seed"] == 0 and json.loads(lines[0])["mission_time"] == 10.0


RUN_THE_COPY = "import sys; sys.path.insert(0, '.'); from agent.cli import main; sys.exit(main(sys.argv[1:]))"


def test_a_results_folder_in_the_repository_is_written_only_from_a_clean_tree(tmp_path):
    """On a copy of this code in a git repository of its own (this checkout stays as it is)."""
    import shutil

    from agent.environment import dirty_tree_error

    repo = tmp_path / "repo"
    for folder in ("agent", "sim", "backends", "grammars", "comparison", "training", "kspserver"):
        if (ROOT / folder).is_dir():
            shutil.copytree(ROOT / folder, repo / folder)  # with __pycache__: numba's compiled kernels too
    shutil.copy(ROOT / "models.toml", repo / "models.toml")
    (repo / ".gitignore").write_text("runs/\n__pycache__/\n")

    def git(*args: str) -> str:
        return subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=repo, check=True,
                              capture_output=True, text=True).stdout.strip()

    def compare(out: str, *flags: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-c", RUN_THE_COPY, "compare", "--scenarios", "pe1_e1_i3", "--baselines",
                               "naive", "--seeds", "1", "--out", out, *flags], cwd=repo, capture_output=True,
                              text=True, timeout=300)

    git("init", "-q")
    git("add", ".")
    git("commit", "-q", "-m", "code")
    head = git("rev-parse", "--short=12", "HEAD")
    assert compare("results/naive").returncode == 0  # a clean tree
    (rec,) = ResultStore(repo / "results/naive/results.jsonl").records().values()
    assert rec["environment"]["commit"] == head  # the copy's code flew it, at its commit
    git("add", "results")
    git("commit", "-q", "-m", "records")
    head = git("rev-parse", "--short=12", "HEAD")
    with open(repo / "results/naive/results.jsonl", "a") as f:  # more records: no change of code
        f.write("{}\n")
    assert dirty_tree_error(repo / "results/naive", repo) is None

    with open(repo / "comparison/reading/report.py", "a") as f:
        f.write("# an uncommitted change\n")
    refused = compare("results/dirty")
    assert refused.returncode == 2 and refused.stderr.count("\n") == 1 and refused.stderr.startswith(
        "error: results/dirty is inside the repository and its code has uncommitted changes (comparison/reading/report.py)")
    assert "--allow-dirty" in refused.stderr and not (repo / "results/dirty/results.jsonl").exists()
    assert compare("results/dirty", "--allow-dirty").returncode == 0  # scratch work, said so in its records
    (rec,) = ResultStore(repo / "results/dirty/results.jsonl").records().values()
    assert rec["environment"]["commit"] == head + "+dirty"
    assert dirty_tree_error(repo / "runs" / "x", repo) is None  # ignored by git: never committed, scratch
    assert dirty_tree_error(tmp_path / "elsewhere", repo) is None  # outside the repository
