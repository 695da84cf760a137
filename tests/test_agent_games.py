"""The operator on lady-bandit-guard and sun-blocking: features, prompts, replies, baselines, tables."""
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import sim
from agent import games, run_episode
from agent.build import build_operator
from comparison.reading.report import write_report
from comparison.running.runner import run_study
from comparison.running.study import StudyError, build
from agent.fewshot import FewShotConfigError, load_responses
from agent.games import lbg1, sb1
from agent.strategies import StrategyError, parse
from sim.sb1.sun import sun_direction

ROOT = Path(__file__).resolve().parents[1]
AGENT = str(Path(sys.executable).with_name("agent"))


def lbg1_obs(name="lbg1_lg1_i2", steps=0, action=(1.0, 0.0, 0.0, 5.0)):
    env = sim.make(name)
    o, _ = env.reset(seed=0)
    for _ in range(steps):
        o, *_ = env.step(list(action))
    return o


def test_games_are_found_by_scenario_and_observation():
    assert games.for_scenario("lbg1_lg2_i1").name == "lbg1" and games.for_scenario("sb1_e1_i3").name == "sb1"
    assert games.for_scenario("pe1_e3_i3").name == "pe1" and games.for_scenario(None).name == "pe1"
    assert games.for_observation(np.zeros(21)).name == "lbg1" and games.for_observation(np.zeros(18)).name == "sb1"
    with pytest.raises(ValueError, match="unknown game 'go'"):
        games.get("go")
    with pytest.raises(StrategyError, match="not available for lbg1"):
        games.check_strategy(parse("cot"), "lbg1")


def test_lbg1_features_give_both_relative_states_and_closest_approaches():
    o = lbg1_obs(steps=3)
    f = lbg1.observe(o)
    assert f.distance == pytest.approx(np.linalg.norm(o[9:12] - o[3:6]))
    assert f.guard_distance == pytest.approx(np.linalg.norm(o[15:18] - o[3:6]))
    np.testing.assert_allclose(f.v_rel_paper, o[6:9] - o[12:15])
    lady = sim.predict.closest_approach(o[3:6], o[6:9], o[9:12], o[12:15])
    guard = sim.predict.closest_approach(o[3:6], o[6:9], o[15:18], o[18:21])
    assert (f.t1, float(f.closest.distance)) == pytest.approx((lady.time, lady.distance))
    assert (float(f.guard.time), float(f.guard.distance)) == pytest.approx((guard.time, guard.distance))
    closing = -np.dot(f.guard_direction, o[18:21] - o[6:9])
    assert f.guard_closing_speed == pytest.approx(closing)
    assert abs(np.dot(f.dodge, f.guard_direction)) < 1e-9 and np.linalg.norm(f.dodge) == pytest.approx(1.0)
    assert np.dot(f.dodge, f.u) > 0  # still toward the Lady


def test_lbg1_t1_trigger_waits_for_a_real_approach():
    """On I2's shared orbit the range is constant: the closest approach is 'now', no cue to brake."""
    f = lbg1.observe(lbg1_obs())
    assert f.t1 == 0.0 and f.value("t1") == math.inf
    g = lbg1.observe(lbg1_obs(steps=6))
    assert g.value("t1") == pytest.approx(g.t1) and 0 < g.t1 < 300


def test_lbg1_prompts_state_the_goal_the_score_and_the_numbers():
    f = lbg1.observe(lbg1_obs())
    system = lbg1.system_prompt(parse("compact"))
    assert "1,000,000 / (closest distance to the Guard [m] + 0.1)" in system and "apply_throttle" in system
    assert "Observation fields" in system and "Observation fields" not in lbg1.system_prompt(parse("augmented"))
    compact = lbg1.user_message(parse("compact"), f, True)
    assert compact.startswith("t 2; lady: d 2618;") and "guard: g 1963" in compact and "dodge" in compact
    verbose = lbg1.user_message(parse("augmented"), f, True)
    assert "distance to the lady: 2618.0 [m]" in verbose and "distance to the guard: 1963.5 [m]" in verbose
    assert "bandit position minus lady position" in verbose
    raw = lbg1.user_message(parse("baseline"), f, True)
    assert len(raw.splitlines()) == 9 and "guard velocity" in raw
    assert len(compact) < len(verbose) / 3


def test_sb1_features_put_the_blocking_point_100_m_sunward_of_the_evader():
    env = sim.make("sb1_e1_i5")
    o, _ = env.reset(seed=0)
    f = sb1.observe(o)
    np.testing.assert_allclose(f.blocking_point - o[9:12], 100.0 * sun_direction(o[0]), atol=1e-6)
    assert f.distance == pytest.approx(0.4, abs=0.05)  # I5 starts on the blocking point
    assert f.reward == pytest.approx(env.reward, abs=1e-6) and f.sun_angle < 0.2
    assert np.linalg.norm(f.hold) < 0.05  # nothing to correct: a gentle throttle
    far = sim.make("sb1_e1_i1").reset(seed=0)[0]
    g = sb1.observe(far)
    assert g.distance > 4000 and np.linalg.norm(g.hold) == pytest.approx(1.0)
    text = sb1.user_message(parse("compact"), f, True)
    assert text.startswith("t 1; r 1.00; sun 0; b 0;") and "hold (" in text
    assert "+1 at the blocking point" in sb1.system_prompt(parse("compact"))
    assert "blocking point (100 m from the evader towards the Sun)" in sb1.user_message(parse("augmented"), f, True)


def test_lbg1_replies_approach_then_sidestep_the_guard():
    """On LG0 I2 the Guard sits between the Bandit and the Lady: the path passes it."""
    sched = lbg1.fewshot()
    fired = []
    env = sim.make("lbg1_lg0_i2")
    o, _ = env.reset(seed=0)
    for _ in range(40):
        f = lbg1.observe(o)
        r = sched.check(f)
        if r is not None:
            fired.append((r.name, f.guard_distance, f.value("t1")))
            if r.name == "sidestep":
                t = r.throttle(f)
                assert t == pytest.approx((0.5 * f.dodge + 0.5 * f.u1) / max(1, np.linalg.norm(0.5 * f.dodge + 0.5 * f.u1)))
        action = {"burn_vec": [*(r.throttle(f) if r else sched.latest.throttle(f)), 5.0], "ref_frame": 1}
        o, _, term, trunc, _ = env.step(action)
        if term or trunc:
            break
    names = [n for n, *_ in fired]
    assert names[0] == "approach" and "sidestep" in names and len(names) == len(set(names))
    assert all(g < 400 for n, g, _ in fired if n == "sidestep")
    assert all(t1 < 60 for n, _, t1 in fired if n == "intercept")


def test_sb1_replies_are_stages_so_holding_never_goes_back_to_approaching():
    sched = sb1.fewshot()
    o = sim.make("sb1_e1_i5").reset(seed=0)[0]
    assert sched.check(sb1.observe(o)).name == "hold"  # due with "approach": the later stage wins
    assert sched.fired == {"approach", "intercept", "brake", "hold"}


def test_a_game_file_names_its_own_vocabulary_in_errors(tmp_path):
    p = tmp_path / "r.toml"
    p.write_text('[[response]]\nname="a"\ntrigger={guard_distance_below=3}\ndirection={hold=1.0}\ntext="x"\n')
    with pytest.raises(FewShotConfigError, match="must weight some of u, u1, v_rel, g, dodge"):
        load_responses(p, basis=lbg1.BASIS, quantities=lbg1.QUANTITIES)
    with pytest.raises(FewShotConfigError, match=r"distance_below = VALUE \} or \{ t1_below"):
        load_responses(p, basis=sb1.BASIS, quantities=sb1.QUANTITIES)


def _fly(policy, scenario):
    return run_episode(sim.make(scenario), build_operator(policy=policy, scenario=scenario), seed=0, latency="none",
                       scenario=scenario)


def test_lbg1_baselines_show_what_each_guard_and_lady_cost():
    pred = _fly("predictive", "lbg1_lg1_i2")
    assert pred.metrics["is_lady_captured"] and pred.metrics["closest_bandit_guard_approach"] > 1000
    assert pred.metrics["weighted_score"] == pytest.approx(5.0**2 + 1e6 / (pred.metrics["closest_bandit_guard_approach"] + 0.1), rel=1e-3)
    for scenario in ("lbg1_lg0_i2", "lbg1_lg1_i2"):  # Lambert meets a passive Lady
        assert _fly("lambert", scenario).metrics["is_lady_captured"]
    lg2 = _fly("lambert", "lbg1_lg2_i2")  # the Lady's burn sends Lambert wide, and the Guard catches it
    assert lg2.metrics["is_bandit_captured"] and lg2.metrics["closest_lady_bandit_approach"] > 100
    naive = _fly("naive", "lbg1_lg1_i2")
    assert naive.metrics["bandit_fuel_usage"] == pytest.approx((240 - 1.54) * 8000 / (9.80665 * 240), rel=1e-6)
    assert not naive.captured  # full throttle at the Lady the whole time, and past her
    assert math.isnan(naive.closest_approach)  # pe1's fields do not apply


def test_sb1_baselines_hold_the_blocking_point():
    lam = _fly("lambert", "sb1_e1_i5")
    assert lam.metrics["weighted_score"] > 239.0 and lam.metrics["pursuer_fuel_usage"] < 10.0
    pred = _fly("predictive", "sb1_e1_i5")
    assert pred.metrics["weighted_score"] > 239.0 and pred.metrics["min_reward"] > 0.99
    assert _fly("naive", "sb1_e1_i5").metrics["weighted_score"] < 200.0  # full throttle overshoots
    assert _fly("lambert", "sb1_e1_i2").metrics["max_reward"] > 0.99  # reaches the point from 462 m


def test_agent_run_flies_an_lbg1_baseline_and_refuses_a_pe1_only_strategy(tmp_path):
    out = subprocess.run([AGENT, "run", "--policy", "predictive", "--scenario", "lbg1_lg1_i2", "--latency", "none",
                          "--quiet", "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "lady CA" in out.stdout and "lady captured" in out.stdout
    result = json.loads((tmp_path / "lbg1_lg1_i2_seed0" / "result.json").read_text())
    assert result["metrics"]["is_lady_captured"] == 1.0 and result["scenario"] == "lbg1_lg1_i2"
    assert (tmp_path / "lbg1_lg1_i2_seed0" / "distance.png").stat().st_size > 5000
    bad = subprocess.run([AGENT, "run", "--strategy", "cot", "--scenario", "sb1_e1_i5"], capture_output=True,
                         text=True, timeout=300)
    assert bad.returncode == 2 and "not available for sb1" in bad.stderr


def test_a_baseline_study_on_both_games_reports_each_games_columns(tmp_path):
    study = build({"name": "games", "baselines": ["naive", "predictive"], "scenarios": ["lbg1_lg1_i2", "sb1_e1_i5"],
                   "seeds": 1, "profiles": {"exact": {"latency": "none"}}, "profile": "exact",
                   "env": {"episode_timeout": 100.0}}, "games.toml")
    assert len({j.group for j in study.jobs}) == 4  # one operator per game
    store = run_study(study, tmp_path)
    assert all(r["status"] == "ok" for r in store.records().values())
    report = write_report(tmp_path).read_text()
    lbg = report.split("## LBG1_LG1_I2")[1].split("\n## ")[0]
    assert "lady CA best [m]" in lbg and "guard CA avg [m]" in lbg and "Lady captured" in lbg and "avg [m]" not in lbg.replace("CA avg [m]", "")
    row = next(ln for ln in lbg.splitlines() if ln.startswith("| predictive"))
    assert "| 1/1 |" in row and "nan" not in row
    sbl = report.split("## SB1_E1_I5")[1].split("\n## ")[0]
    assert "reward integral best" in sbl and "nan" not in sbl
    with pytest.raises(StudyError, match="not available for lbg1"):
        build({"models": ["smollm2-135m"], "strategies": ["cot"], "scenarios": ["lbg1_lg1_i2"]}, "x.toml")


@pytest.fixture(scope="module")
def smollm2():
    import backends

    return backends.load("smollm2-135m", threads=2)


@pytest.mark.slow
@pytest.mark.parametrize("scenario, first", [("lbg1_lg1_i2", "The Lady is far away"), ("sb1_e1_i5", "We are at the blocking point")])
def test_a_real_model_flies_the_new_games_with_their_prompts(smollm2, tmp_path, scenario, first):
    from agent import LLMOperator

    operator = LLMOperator(smollm2, "compact+fewshot", game=sim.game_of(scenario))
    result = run_episode(sim.make(scenario, episode_timeout=22.0), operator, seed=0, latency="none",
                         transcript=tmp_path / "t.jsonl", scenario=scenario)
    decisions = [json.loads(ln) for ln in (tmp_path / "t.jsonl").read_text().splitlines()]
    decisions = [d for d in decisions if d["type"] == "decision"]
    assert result.failures == 0 and result.decisions >= 4 and operator.describe()["game"] == sim.game_of(scenario)
    assert decisions[0]["source"] == "fewshot" and decisions[0]["text"].startswith(first)
    assert decisions[1]["messages"][0]["content"].startswith("t ")
    assert ("guard: g" in decisions[1]["messages"][0]["content"]) == scenario.startswith("lbg1")
    assert all(-1 <= x <= 1 for d in decisions for x in d["action"]["throttle"])
