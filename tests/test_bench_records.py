"""The benchmarks' records (benchmarks.record): each bench writes the rows its `format_table`
formats, with when and where they were measured, and the README's table is `format_table` of the
record's rows (scripts/tables/bench.py). No language model here: the rows are made up, or the
expert bench flies one cheap baseline episode."""
from __future__ import annotations

import json
import sys
from datetime import datetime, timedelta
from pathlib import Path

import pytest

from benchmarks import agent_bench, decision_bench, expert_bench, record

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
from tables import bench as bench_tables  # noqa: E402  (scripts/tables: the README's tables)


def _decision_rows() -> list[dict]:
    """Rows as decision_bench.fly_group makes them, with the figures of the README's table."""
    figures = [(158, 195, 1.8, None), (161, 199, 4.1, 48), (121, 143, 1.7, 42), (507, 573, 2.0, None),
               (420, 480, 2.0, 40), (901, 1059, 5.4, None), (429, 550, 5.2, 0)]
    specs = [r for group in decision_bench.GROUPS for r in group]
    rows, today = [], None
    for (label, model, strategy, impl, goal), (p50, p95, outside, same) in zip(specs, figures):
        r = {"label": label, "model": model, "strategy": strategy or "tuned", "impl": impl, "goal": goal,
             "skipped": False, "p50_ms": p50 + 0.2, "p95_ms": p95 - 0.1, "outside_ms": outside, "texts": ["a"] * 48,
             "failed": 0, "n": 48}
        if same is None:
            today = r
        else:
            r.update(speedup=today["p50_ms"] / r["p50_ms"], same=same)
        rows.append(r)
    return rows


DECISION_TABLE = """\
| row | decision p50 | p95 | outside the model | x today | same greedy replies as today | failed | goal |
|---|---|---|---|---|---|---|---|
| tuned SmolLM2, adapter (today's path) | 158 ms | 195 ms | 1.8 ms | 1 | - | 0 | <= 150 ms: not met |
| the same with llguidance | 161 ms | 199 ms | 4.1 ms | 0.98x | 48/48 | 0 | - |
| **tuned SmolLM2, merged (the default)** | **121 ms** | 143 ms | 1.7 ms | **1.31x** | 42/48 | 0 | <= 150 ms: **met** |
| tuned Qwen2.5-Coder-0.5B, adapter (today's path) | 507 ms | 573 ms | 2.0 ms | 1 | - | 0 | <= 400 ms: not met |
| **tuned Qwen, merged** | **420 ms** | 480 ms | 2.0 ms | **1.21x** | 40/48 | 0 | <= 400 ms: **not met, by 20 ms (5%)** |
| SmolLM2 untuned, compact prompt, Q4_1 (today's file) | 901 ms | 1,059 ms | 5.4 ms | 1 | - | 0 | - |
| **the same on its Q4_0 file** | **429 ms** | 550 ms | 5.2 ms | **2.10x** | 0/48 | 0 | >= 1.5x: **met** |"""


def _agent_rows() -> list[dict]:
    def row(model, strategy, p50, tokens, tuned=False, goal=None):
        return {"model": model, "strategy": strategy, "threads": 1 if tuned else 2, "n": 12, "first_ms": 2 * p50,
                "p50_ms": p50, "p95_ms": 1.2 * p50, "new_prompt_tokens": tokens, "prompt_tokens": tokens + 30,
                "completion_tokens": 9, "valid": "13/13", "goal_ms": agent_bench.GOALS_MS.get(model, goal),
                "tuned": tuned}
    return [row("smollm2-135m", "augmented", 2380.4, 450), row("smollm2-135m", "compact", 559.6, 80),
            row("qwen2.5-coder-0.5b", "augmented", 4705.0, 426.5), row("qwen2.5-coder-0.5b", "compact", 1140.2, 79),
            row("smollm2-135m-q4_0-mpc-dagger", "tuned+discrete", 308.0, 69, tuned=True, goal=400.0)]


AGENT_TABLE = """\
| prompt style | new prompt tokens | SmolLM2-135M | Qwen2.5-0.5B |
|---|---|---|---|
| `augmented` (the paper's Fig. 2 wording) | 450 / 426 | 2380 ms | 4705 ms |
| `compact` (same facts) | 80 / 79 | **560 ms** (goal 840) | **1140 ms** (goal 2000) |"""


def _expert_rows() -> list[dict]:
    def row(policy, scenario, avg, worst, captures=0, speed=0.0, fuel=0.0, score=0.0, cpu=(0.1, 1.0)):
        return {"policy": policy, "scenario": scenario, "n": 20, "avg": avg, "worst": worst, "avg_sampled": avg,
                "worst_sampled": worst, "captures": captures, "speed": speed, "fuel": fuel, "score": score,
                "p50_ms": 2 * cpu[0], "max_ms": 2 * cpu[1], "cpu_p50_ms": cpu[0], "cpu_max_ms": cpu[1],
                "decisions": 960}
    return [row("mpc", "pe1_e1_i3", 5.0, 5.0, 20, 2.0, 157.2, 34.2, (13.7, 34.2)),
            row("predictive", "pe1_e1_i3", 6.9, 12.5, 6), row("lambert", "pe1_e1_i3", 5.0, 5.0, 20, score=25.4),
            row("mpc", "pe1_e2_i3", 5.1, 5.8, 18, 1.9, 400.0, 103.5, (11.9, 23.1)),
            row("predictive", "pe1_e2_i3", 6.2, 14.1, 9), row("lambert", "pe1_e2_i3", 14.2, 33.3, 4),
            row("mpc", "pe1_e3_i3", 5.0, 5.0, 20, 13.3, 138.0, 45.5, (15.4, 37.0)),
            row("predictive", "pe1_e3_i3", 30.3, 32.9), row("lambert", "pe1_e3_i3", 95.4, 125.0),
            row("mpc", "pe1_e4_i3", 5.0, 5.0, 20, 1.8, 187.0, 41.7, (20.6, 34.0)),
            row("predictive", "pe1_e4_i3", 46.0, 95.1), row("lambert", "pe1_e4_i3", 16.1, 16.8)]


EXPERT_TABLE = """\
| scenario | mpc | captures | speed at capture | fuel | score | predictive | Lambert-MPC | mpc decision p50 / max |
|---|---|---|---|---|---|---|---|---|
| E1 | **5.0 / 5.0** | 20/20 | 2.0 m/s | 157 kg | 34.2 | 6.9 / 12.5 | 5.0 / 5.0 (score 25.4) | 13.7 / 34 ms |
| E2 | **5.1 / 5.8** | 18/20 | 1.9 m/s | 400 kg | 103.5 | 6.2 / 14.1 | 14.2 / 33.3 | 11.9 / 23 ms |
| E3 | **5.0 / 5.0** | 20/20 | 13.3 m/s | 138 kg | 45.5 | 30.3 / 32.9 | 95.4 / 125.0 | 15.4 / 37 ms |
| E4 | **5.0 / 5.0** | 20/20 | 1.8 m/s | 187 kg | 41.7 | 46.0 / 95.1 | 16.1 / 16.8 | 20.6 / 34 ms |"""


def test_each_format_table_prints_the_readmes_layout_from_its_rows():
    assert decision_bench.format_table(_decision_rows()) == DECISION_TABLE
    agent = agent_bench.format_table(_agent_rows())
    assert agent.startswith(AGENT_TABLE + "\n")  # the tuned rows follow as lines, not table rows
    assert [ln for ln in agent.splitlines() if not ln.startswith("|")] == [
        "tuned smollm2-135m-q4_0-mpc-dagger, its own prompt `tuned+discrete`, 1 thread: p50 308 ms, "
        "69 new prompt tokens (goal 400 ms)  <- goal met"]
    assert agent_bench.format_table([r for r in _agent_rows() if not r["tuned"]]) == AGENT_TABLE
    assert expert_bench.format_table(_expert_rows()) == EXPERT_TABLE


def test_bold_follows_the_stated_rules():
    rows = _decision_rows()
    rows[2].update(p50_ms=151.4, speedup=rows[0]["p50_ms"] / 151.4)  # merged: 1.04x, over its 150 ms goal
    line = decision_bench.format_table(rows).splitlines()[4]
    assert line == "| tuned SmolLM2, merged (the default) | 151 ms | 143 ms | 1.7 ms | 1.04x | 42/48 | 0 | " \
                   "<= 150 ms: **not met, by 1 ms (1%)** |"
    rows[2].update(p50_ms=150.4, speedup=rows[0]["p50_ms"] / 150.4)  # 150 ms as printed: the goal is met
    assert decision_bench.format_table(rows).splitlines()[4].endswith("| <= 150 ms: **met** |")
    slow = [{**r, "p50_ms": 2500.0} if r["strategy"] == "compact" and not r["tuned"] else r for r in _agent_rows()]
    assert "| `compact` (same facts) | 80 / 79 | 2500 ms | 2500 ms |" in agent_bench.format_table(slow).splitlines()
    expert = _expert_rows()
    expert[0]["cpu_p50_ms"] = 60.0  # over the 50 ms target: the expert's E1 is not bold
    assert expert_bench.format_table(expert).splitlines()[2].startswith("| E1 | 5.0 / 5.0 | 20/20 |")


def test_a_record_holds_the_rows_and_where_and_when_they_were_measured(tmp_path):
    rows = _decision_rows()
    rec = record.Recorder("decision", {"n": 12, "threads": 1}, argv=["--n", "12"])
    messages: list[str] = []
    path = rec.save(tmp_path / "bench" / "decision.json", rows, say=messages.append, note="extra field")
    assert path == tmp_path / "bench" / "decision.json" and messages == [f"record: {path}"]
    assert [p.name for p in path.parent.iterdir()] == ["decision.json"]  # no temporary file left beside it
    text = path.read_text()
    assert text.startswith('{\n  "suite": "decision",\n')  # indented, so a diff shows what moved
    got = json.loads(text)
    assert got["rows"] == rows
    assert got["suite"] == "decision" and got["args"] == {"n": 12, "threads": 1} and got["note"] == "extra field"
    assert got["command"] == "python -m benchmarks.decision_bench --n 12"
    date = datetime.fromisoformat(got["date"])
    assert date.utcoffset() == timedelta(0) and datetime.fromisoformat(got["finished"]) >= date
    assert len(got["load_average"]["before"]) == len(got["load_average"]["after"]) == 3
    env = got["environment"]
    assert env["cpu"] and env["cores"] >= 1 and env["host"] and "simulator_revision" in env
    assert got["commit"] == env["commit"]
    assert got["commit"] is None or got["commit"].split("+")[0].isalnum()
    assert decision_bench.format_table(got["rows"]) == decision_bench.format_table(rows) == DECISION_TABLE
    assert rec.save("", rows) is None  # --record '': none written


def test_a_failed_write_leaves_the_old_record_whole(tmp_path):
    path = record.write(tmp_path / "x.json", {"rows": [1]})
    with pytest.raises(TypeError):
        record.write(path, {"rows": [object()]})
    assert json.loads(path.read_text()) == {"rows": [1]} and [p.name for p in tmp_path.iterdir()] == ["x.json"]


@pytest.mark.parametrize("bench, suite, rows", [(decision_bench, "decision", _decision_rows),
                                                 (agent_bench, "agent", _agent_rows)])
def test_the_model_benches_write_their_record_from_the_command_line(bench, suite, rows, tmp_path, monkeypatch, capsys):
    made = rows()
    monkeypatch.setattr(bench, "run", lambda *a, **k: made)  # no model: run()'s rows made up
    out = tmp_path / f"{suite}.json"
    bench.main(["--n", "3", "--record", str(out)])
    got = record.read(out)
    assert got["suite"] == suite and got["args"]["n"] == 3 and got["rows"] == made
    assert bench.format_table(got["rows"]) in capsys.readouterr().out


def test_the_expert_bench_writes_its_record(tmp_path, capsys):
    out = tmp_path / "expert.json"
    expert_bench.main(["--seeds", "1", "--scenarios", "pe1_e1_i3", "--policies", "predictive", "--record", str(out)])
    got = record.read(out)
    assert [(r["policy"], r["scenario"], r["n"]) for r in got["rows"]] == [("predictive", "pe1_e1_i3", 1)]
    assert got["args"]["seeds"] == 1 and got["args"]["policies"] == ["predictive"] and "one_core" in got
    printed = capsys.readouterr().out
    assert printed.startswith(expert_bench.format_table(got["rows"]) + "\n")  # the same table from the record
    assert printed.rstrip().endswith(f"record: {out}")


def test_the_readme_tables_are_format_table_of_the_records(tmp_path, monkeypatch):
    monkeypatch.setattr(bench_tables, "BENCH", tmp_path)
    for suite, name in (("decision", "bench-decision"), ("agent", "bench-agent"), ("expert", "bench-expert")):
        with pytest.raises(FileNotFoundError, match=f"python -m benchmarks {suite}"):
            bench_tables.TABLES[name]()
    for suite, rows in (("decision", _decision_rows()), ("agent", _agent_rows()), ("expert", _expert_rows())):
        record.Recorder(suite, {}).save(tmp_path / f"{suite}.json", rows, say=lambda _: None)
    assert bench_tables.TABLES["bench-decision"]() == DECISION_TABLE
    assert bench_tables.TABLES["bench-agent"]() == AGENT_TABLE  # the table alone, without the tuned rows' lines
    assert bench_tables.TABLES["bench-expert"]() == EXPERT_TABLE
