"""A game added through the public registries alone (`tests/toy_game_sim.py`, `tests/toy_game_agent.py`,
nothing edited elsewhere): the simulator builds it, `agent run` flies a baseline on it and
`agent compare` runs a two-cell study of it in worker processes."""
from __future__ import annotations

import json

import gymnasium
import numpy as np
import pytest

import sim
from agent import games
from agent.cli import main


@pytest.fixture
def toy():
    sim.games.register("toy1", "toy_game_sim")
    games.register("toy1", "toy_game_agent")
    yield
    sim.games.GAMES.pop("toy1", None)
    games.REGISTRY.pop("toy1", None)


def test_the_toy_game_resets_and_steps_single_and_batched(toy):
    env = sim.make("toy1_b1")
    obs, info = env.reset(seed=0)
    assert obs.shape == (9,) and info["closest_approach"] > 30.0
    obs, _, terminated, truncated, info = env.step({"burn_vec": [-1.0, 0.0, 0.0, 2.0], "ref_frame": 1, "vec_type": 0})
    assert obs[0] == 2.0 and obs[6] == -2.0 and not (terminated or truncated)
    vec = sim.make_vec("toy1_b2", 3)
    batch, _ = vec.reset(seed=0)
    assert batch.shape == (3, 9)
    assert gymnasium.spec("kspdg-sim/TOY1_B1-v0").entry_point == "toy_game_sim:BeaconEnv"
    assert sim.game_of("toy1_b2") == "toy1" and sim.roll_of("toy1_b2") == 0.0 and sim.games.obs_length("toy1") == 9
    assert games.for_scenario("toy1_b1").name == "toy1" and games.for_observation(obs).name == "toy1"


def test_agent_run_flies_the_toy_games_baseline(toy, tmp_path):
    out = tmp_path / "run"
    assert main(["run", "--policy", "naive", "--scenario", "toy1_b1", "--episodes", "1", "--seed", "3",
                 "--out", str(out), "--quiet"]) == 0
    [record] = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert record["scenario"] == "toy1_b1" and record["captured"] is True
    assert record["metrics"]["closest_approach"] < 5.0 and record["info"]["roll_deg"] == 0.0
    assert np.isnan(record["closest_approach_continuous"])  # pe1's named fields: not this game's


def test_agent_compare_runs_a_two_cell_study_of_the_toy_game(toy, tmp_path):
    study = tmp_path / "toy.toml"
    study.write_text('name = "toy"\nbaselines = ["naive"]\nscenarios = ["toy1_b1", "toy1_b2"]\nseeds = 1\n'
                     'profile = "exact"\n\n[profiles.exact]\nlatency = "none"\n')
    out = tmp_path / "study"
    assert main(["compare", str(study), "--out", str(out), "--workers", "1"]) == 0
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert sorted((r["job"]["scenario"], r["status"]) for r in records) == [("toy1_b1", "ok"), ("toy1_b2", "ok")]
    assert all(r["result"]["captured"] for r in records)
    report = (out / "report.md").read_text()
    assert "closest approach to the beacon [m]" in report
