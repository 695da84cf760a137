"""Demonstrations and datasets: randomised starts only, held-out cases refused, split by episode,
coasts collapsed, and every example exactly what the tuned operator sends and would fly."""
import json

import numpy as np
import pytest

import sim
from agent import LLMOperator, run_episode
from agent import transcript as tr
from agent.build import build_operator
from agent.cli import main
from backends import Decision
from training.dataset import DatasetError, build
from training.demos import draw_start
from training.holdout import TRAINING_SEED_BASE, is_exact_case


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """Four expert episodes (E1-E4 on base case I1), from the command a user runs."""
    out = tmp_path_factory.mktemp("demos")
    assert main(["demos", "--episodes", "4", "--out", str(out), "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def discrete_demos(tmp_path_factory):
    """The same four starts flown by the expert choosing the paper's vessel-frame keys."""
    out = tmp_path_factory.mktemp("discrete_demos")
    assert main(["demos", "--episodes", "4", "--out", str(out), "--action-format", "perform_action", "--quiet"]) == 0
    return out


def test_starts_are_drawn_around_every_case_and_never_reproduce_an_evaluation_case():
    starts = [draw_start(i, TRAINING_SEED_BASE + i) for i in range(64)]
    assert {s.scenario for s in starts[:16]} == set(sim.SCENARIOS)  # every rule meets every base case
    for s in starts:
        assert 300.0 <= s.distance() <= 6000.0 and 500 <= s.latency_ms <= 1500
        assert is_exact_case(list(s.pursuer_elements), list(s.evader_elements), s.rotation_deg) is None
    assert len({round(s.distance(), 3) for s in starts}) == 64
    with pytest.raises(ValueError, match="evaluation seed"):
        draw_start(0, 19)
    exact = sim.scenarios.INITIAL_ORBITS[3]
    assert is_exact_case(list(exact[0]), list(exact[1])) == "I3"
    turned = list(exact[0]), list(exact[1])
    turned[0][4] += 90.0
    turned[1][4] += 90.0
    assert is_exact_case(*turned, rotation_deg=90.0) == "I3"  # a rotated exact case is still that case


def test_demos_write_one_transcript_per_episode_with_its_start_and_resume(demos, capsys):
    rows = [json.loads(x) for x in (demos / "demos.jsonl").read_text().splitlines()]
    assert [r["scenario"] for r in rows] == ["pe1_e1_i1", "pe1_e2_i1", "pe1_e3_i1", "pe1_e4_i1"]
    for r in rows:
        records = list(tr.read(demos / r["transcript"]))
        header = records[0]
        assert header["seed"] == r["seed"] >= TRAINING_SEED_BASE and header["purpose"] == "demo"
        assert header["start"]["randomised"] and header["latency"] == header["start"]["latency_ms"]
        obs0 = next(x for x in records if x["type"] == "decision")["observation"]
        assert np.linalg.norm(np.subtract(obs0[9:12], obs0[3:6])) == pytest.approx(header["start"]["distance_m"], abs=0.01)
        assert records[-1]["type"] == "result" and records[-1]["closest_approach"] < 25.0
    assert main(["demos", "--episodes", "4", "--out", str(demos), "--quiet"]) == 0
    assert json.loads(capsys.readouterr().err.splitlines()[-1])["kept"] == 4  # nothing flown twice


class DatasetReplies:
    """Stands in for a perfectly tuned model (the only fake here): answers each observation with
    the dataset's reply for it (a coast where a run of coasts was collapsed), parsed by the real
    strict parser."""

    name = "dataset"
    mode = "constrained"
    context_length = 2048

    def __init__(self, rows):
        self.replies = {r["messages"][1]["content"]: r["messages"][2]["content"] for r in rows}
        self.seen = []

    def count_tokens(self, text):
        return len(text.split())

    def decide(self, messages, action_format, *, max_tokens=None, temperature=0.0, seed=None):
        self.seen.append(messages)
        coast = '{"throttle": [0, 0, 0]}' if action_format.name == "apply_throttle" else \
            '{"ft": "none", "rt": "none", "dt": "none"}'
        text = self.replies.get(messages[-1]["content"], coast)
        return Decision(text=text, action=action_format.parse(text), error=None, latency_s=0.0,
                        prompt_tokens=0, cached_tokens=0, completion_tokens=0)


@pytest.mark.parametrize("format_name,strategy", [("apply_throttle", "tuned"), ("perform_action", "tuned+discrete")])
def test_dataset_round_trip_is_what_the_tuned_operator_sends_and_flies(demos, discrete_demos, tmp_path,
                                                                       format_name, strategy):
    demos = demos if format_name == "apply_throttle" else discrete_demos  # each format from its own expert
    out = tmp_path / "data"
    assert main(["dataset", "build", str(demos), "--out", str(out), "--format", format_name,
                 "--validation", "0.25"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["strategy"] == strategy and manifest["episodes"] == {"train": 3, "validation": 1}
    assert {s["split"] for s in manifest["sources"]} == {"train", "validation"}
    assert manifest["held_out"]["initial_orbits"]["I3"]["pursuer"][5] == pytest.approx(5.9306287982767323)
    rows = [json.loads(x) for name in ("train", "validation") for x in (out / f"{name}.jsonl").read_text().splitlines()]
    assert len(rows) == sum(manifest["examples"].values()) > 20
    backend = DatasetReplies(rows)
    op = LLMOperator(backend, strategy)
    for path in sorted((demos / "episodes").glob("*.jsonl")):
        records = list(tr.read(path))
        decisions = [r for r in records if r["type"] == "decision"]
        op.reset()
        op.roll_deg = records[0]["roll_deg"]  # as the control loop sets it from the env (vessel-frame prompts)
        for r in decisions:
            mine = op.decide(np.array(r["observation"]))
            # a perfect student flies the expert's command exactly, in the expert's frame
            assert r["command"]["ref_frame"] == mine.command.ref_frame == (1 if format_name == "apply_throttle" else 0)
            assert list(mine.command.throttle) == r["command"]["throttle"]
    sent = {m[1]["content"]: m for m in backend.seen}
    for row in rows:  # every example is the prompt the operator renders for that observation
        assert sent[row["messages"][1]["content"]] == row["messages"][:2]


def test_dataset_speaks_the_recordings_format_unless_told(demos, discrete_demos, tmp_path):
    for source, expected in ((demos, "apply_throttle"), (discrete_demos, "perform_action")):
        out = tmp_path / expected
        assert main(["dataset", "build", str(source), "--out", str(out)]) == 0
        assert json.loads((out / "manifest.json").read_text())["action_format"] == expected
        reply = json.loads((out / "train.jsonl").read_text().splitlines()[0])["messages"][2]["content"]
        assert ('"ft": ' in reply) == (expected == "perform_action")
    both = tmp_path / "both"  # keys convert to throttles exactly, throttles to keys only by a threshold
    assert main(["dataset", "build", str(demos), str(discrete_demos), "--out", str(both)]) == 0
    assert json.loads((both / "manifest.json").read_text())["action_format"] == "apply_throttle"


def _write(path, header, actions):
    """A transcript with the given header and one decision per action (for the builder's rules)."""
    obs, _ = sim.make("pe1_e1_i3").reset(seed=0)
    with tr.TranscriptWriter(path) as w:
        w.write({"type": "header", **header})
        for i, a in enumerate(actions):
            o = obs.copy()
            o[0] = 5.0 * i
            w.write({"type": "decision", "index": i + 1, "t": o[0], "observation": o, "source": "policy", "action": a})
    return path


def test_runs_of_coasts_collapse_to_one(tmp_path):
    start = draw_start(0, TRAINING_SEED_BASE)
    coast, burn = {"throttle": [0.0, 0.0, 0.0]}, {"throttle": [0.5, 0.0, 0.0]}
    path = _write(tmp_path / "t.jsonl", {"scenario": "pe1_e1_i1", "seed": TRAINING_SEED_BASE, "start": start.header()},
                  [coast, coast, coast, burn, burn, coast, coast])
    build([path], tmp_path / "d", validation=0.0)
    replies = [json.loads(x)["messages"][2]["content"] for x in (tmp_path / "d" / "train.jsonl").read_text().splitlines()]
    assert replies == ['{"throttle": [0, 0, 0]}', '{"throttle": [0.5, 0, 0]}', '{"throttle": [0.5, 0, 0]}',
                       '{"throttle": [0, 0, 0]}']


def test_evaluation_episodes_are_refused_with_the_reason(tmp_path):
    run = tmp_path / "run.jsonl"
    run_episode(sim.make("pe1_e1_i3"), build_operator(policy="predictive"), seed=0, latency="none", transcript=run)
    with pytest.raises(DatasetError, match="exact pe1_e1_i3 orbits, an evaluation case"):
        build([run], tmp_path / "a")
    start = draw_start(0, TRAINING_SEED_BASE).header()
    low_seed = _write(tmp_path / "s.jsonl", {"scenario": "pe1_e1_i1", "seed": 7, "start": start}, [{"throttle": [1, 0, 0]}])
    with pytest.raises(DatasetError, match="seed 7 is an evaluation seed"):
        build([low_seed], tmp_path / "b")
    i3 = sim.scenarios.INITIAL_ORBITS[3]
    fake = {**start, "pursuer_elements": list(i3[0]), "evader_elements": list(i3[1]), "rotation_deg": 0.0}
    disguised = _write(tmp_path / "f.jsonl", {"scenario": "pe1_e3_i3", "seed": TRAINING_SEED_BASE, "start": fake},
                       [{"throttle": [1, 0, 0]}])
    with pytest.raises(DatasetError, match="reproduces the exact I3 orbits"):
        build([disguised], tmp_path / "c")
    assert not (tmp_path / "a" / "train.jsonl").exists()


def test_datasets_loads_the_files(demos, tmp_path):
    datasets = pytest.importorskip("datasets")
    build([demos], tmp_path / "d", validation=0.25)
    d = datasets.load_dataset("json", data_files={s: str(tmp_path / "d" / f"{s}.jsonl") for s in ("train", "validation")})
    assert d["train"].num_rows > 10 and [m["role"] for m in d["validation"][0]["messages"]] == ["system", "user", "assistant"]


@pytest.mark.slow
def test_dagger_flies_the_student_and_trains_on_the_experts_labels(tmp_path):
    out = tmp_path / "dagger"
    assert main(["demos", "--student", "smollm2-135m", "--threads", "1", "--episodes", "1", "--timeout", "15",
                 "--out", str(out), "--quiet"]) == 0
    (path,) = list((out / "episodes").glob("*.jsonl"))
    records = list(tr.read(path))
    assert records[0]["purpose"] == "dagger" and records[0]["operator"]["labelled_by"]["policy"] == "mpc"
    decisions = [r for r in records if r["type"] == "decision"]
    assert decisions and all(r["source"] == "model" and "throttle" in r["label"] for r in decisions)
    build([out], tmp_path / "d", validation=0.0)
    replies = [json.loads(x)["messages"][2]["content"] for x in (tmp_path / "d" / "train.jsonl").read_text().splitlines()]
    from grammars import ThrottleAction, action_format

    fmt = action_format("apply_throttle")
    assert replies == [fmt.serialise(ThrottleAction(tuple(r["label"]["throttle"]))) for r in decisions]


@pytest.mark.slow
def test_dagger_with_a_key_student_is_labelled_with_keys_and_builds_key_examples(tmp_path):
    """The shipped key-answering model flies its own strategy; the expert labels its states with keys."""
    out = tmp_path / "dagger"
    assert main(["demos", "--student", "smollm2-135m-mpc-discrete", "--threads", "1", "--episodes", "1",
                 "--timeout", "15", "--out", str(out), "--quiet"]) == 0
    (path,) = list((out / "episodes").glob("*.jsonl"))
    records = list(tr.read(path))
    assert records[0]["operator"]["strategy"] == "tuned+discrete"
    assert records[0]["operator"]["labelled_by"]["discrete"] is True
    decisions = [r for r in records if r["type"] == "decision"]
    assert decisions and all(r["source"] == "model" and set(r["label"]) >= {"ft", "rt", "dt"} for r in decisions)
    manifest = build([out], tmp_path / "d", validation=0.0)
    assert manifest["action_format"] == "perform_action"
