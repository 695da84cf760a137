"""The batched env: same trajectories as the single env, autoreset, validation, Gymnasium API."""

import gymnasium
import numpy as np
import pytest

import sim

N = 4


def pd_action(o):
    """The closing controller of test_sim_env (inertial thrust in newtons)."""
    rel = o[9:12] - o[3:6]
    relv = o[12:15] - o[6:9]
    d = np.linalg.norm(rel)
    force = 0.5 * (relv + rel / d * min(25.0, 0.05 * d + 1.0)) * o[1]
    return {"burn_vec": [*force, 1.0], "ref_frame": 1, "vec_type": 1}


def naive(o):
    return [1.0, 0.0, 0.0, 1.0]


def _batch(policy, obs):
    acts = [policy(o) for o in obs]
    if isinstance(acts[0], dict):
        return {
            "burn_vec": np.array([a["burn_vec"] for a in acts]),
            "ref_frame": np.array([a["ref_frame"] for a in acts]),
            "vec_type": np.array([a["vec_type"] for a in acts]),
        }
    return np.array(acts)


@pytest.mark.parametrize(
    "name,policy",
    [("pe1_e2_i3", naive), ("pe1_e2_i2", pd_action), ("pe1_e3_i3", pd_action), ("pe1_e4_i1", naive), ("pe1_e1_i4", pd_action)],
)
def test_vector_env_equals_single_envs_for_the_same_seeds(name, policy):
    venv = sim.make_vec(name, num_envs=N, autoreset_mode="disabled")
    vobs, vinfo = venv.reset(seed=100)
    singles = [sim.make(name) for _ in range(N)]
    sobs = [e.reset(seed=100 + i)[0] for i, e in enumerate(singles)]
    np.testing.assert_array_equal(vobs, np.array(sobs))
    done = np.zeros(N, dtype=bool)
    steps = 0
    while not done.all():
        vobs, vrew, vterm, vtrunc, vinfo = venv.step(_batch(policy, vobs))
        steps += 1
        for i, e in enumerate(singles):
            if done[i]:
                continue
            o, r, term, trunc, info = e.step(policy(sobs[i]))
            sobs[i] = o
            scale = np.maximum(np.abs(o), 1.0)
            assert np.all(np.abs(vobs[i] - o) <= 1e-9 * scale)
            assert vrew[i] == pytest.approx(r, rel=1e-9, abs=1e-12)
            assert (vterm[i], vtrunc[i]) == (term, trunc)
            for k, v in info.items():
                assert vinfo[k][i] == pytest.approx(v, rel=1e-9, abs=1e-12)
            done[i] = term or trunc
    assert steps > 100


def test_e2_rows_differ_between_seeds():
    venv = sim.make_vec("pe1_e2_i2", num_envs=3)
    venv.reset(seed=0)
    for _ in range(30):
        obs, *_ = venv.step(np.zeros((3, 4)) + [0.0, 0.0, 0.0, 1.0])
    ev = obs[:, 9:15]
    assert np.abs(ev[0] - ev[1]).max() > 0.1 and np.abs(ev[1] - ev[2]).max() > 0.1


def test_next_step_autoreset():
    venv = sim.make_vec("pe1_e1_i3", num_envs=2, episode_timeout=3.0)
    venv.reset(seed=0)
    acts = np.array([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 3.0]])
    obs, rew, term, trunc, info = venv.step(acts)
    assert list(trunc) == [False, True] and rew[0] == 0.0 and rew[1] == -info["weighted_score"][1]
    obs, rew, term, trunc, info = venv.step(acts)  # row 1 restarts, its action ignored
    assert obs[1, 0] == 0.0 and rew[1] == 0.0 and not trunc[1]
    assert obs[0, 0] == 2.0
    obs, rew, term, trunc, info = venv.step(acts)
    assert list(trunc) == [True, True] and obs[0, 0] == 3.0 and obs[1, 0] == 3.0
    assert info["_closest_approach"].all()


def test_disabled_autoreset_freezes_finished_rows_until_reset_mask():
    venv = sim.make_vec("pe1_e1_i3", num_envs=2, episode_timeout=3.0, autoreset_mode="disabled")
    venv.reset(seed=0)
    acts = np.array([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 3.0]])
    venv.step(acts)
    obs, rew, term, trunc, _ = venv.step(acts)
    assert obs[1, 0] == 3.0 and rew[1] == 0.0 and trunc[1]
    obs, _ = venv.reset(options={"reset_mask": np.array([False, True])})
    assert obs[0, 0] == 2.0 and obs[1, 0] == 0.0


def test_action_forms():
    venv = sim.make_vec("pe1_e1_i3", num_envs=3)
    o0, _ = venv.reset()
    single = sim.make("pe1_e1_i3")
    single.reset()
    mixed = [[1.0, 0.0, 0.0, 2.0], {"burn_vec": [0.0, 1000.0, 0.0, 2.0], "ref_frame": 2, "vec_type": 1}, (0.0, 0.0, 0.0, 2.0)]
    obs, *_ = venv.step(mixed)
    for i, a in enumerate(mixed):
        single.reset()
        np.testing.assert_array_equal(obs[i], single.step(a)[0])
    venv.reset()
    obs2, *_ = venv.step({"burn_vec": np.tile([0.0, 1000.0, 0.0, 2.0], (3, 1)), "ref_frame": np.full(3, 2), "vec_type": np.ones(3, int)})
    np.testing.assert_array_equal(obs2[0], obs[1])


@pytest.mark.parametrize(
    "actions,words",
    [
        (np.array([[0.0, 0.0, 0.0, 1.0]] * 2 + [[np.nan, 0.0, 0.0, 1.0]]), ["actions[2, 0]", "finite"]),
        (np.array([[0.0, 0.0, 0.0, 1.0]] * 2 + [[0.0, 0.0, 0.0, 11.0]]), ["actions[2, 3]", "duration_s", "[0, 10]"]),
        (np.zeros((3, 3)), ["actions", "shape (3, 4)"]),
        (np.zeros((2, 4)), ["actions", "shape (3, 4)"]),
        ([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 1.0]], ["actions[2]", "4 numbers"]),
        ({"burn_vec": np.zeros((3, 4)), "ref_frame": np.array([0, 1, 3])}, ["ref_frame[2]", "0 (vessel body"]),
        ({"burn_vec": np.zeros((3, 4)), "ref_frame": np.zeros(3, int), "vec_type": np.array([0, 5, 0])}, ["vec_type[1]", "1 (thrust"]),
        ({"burn_vec": np.zeros((3, 4))}, ["ref_frame"]),
        (np.array([["a"] * 4] * 3), ["actions[0]", "real number"]),
        ("go", ["actions must be"]),
    ],
)
def test_vector_bad_input_raises_and_changes_nothing(actions, words):
    venv = sim.make_vec("pe1_e2_i2", num_envs=3)
    venv.reset(seed=3)
    venv.step(np.tile([1.0, 0.0, 0.0, 1.5], (3, 1)))
    before = venv.states
    with pytest.raises(ValueError) as exc:
        venv.step(actions)
    for w in words:
        assert w in str(exc.value), (w, str(exc.value))
    np.testing.assert_array_equal(venv.states, before)


def test_gymnasium_make_vec_and_spaces():
    venv = gymnasium.make_vec("kspdg-sim/PE1_E3_I3-v0", num_envs=5, vectorization_mode="vector_entry_point")
    obs, info = venv.reset(seed=0)
    assert obs.shape == (5, 15) and venv.observation_space.shape == (5, 15)
    assert venv.single_action_space["burn_vec"].shape == (4,)
    assert venv.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.NEXT_STEP
    obs, rew, term, trunc, info = venv.step(venv.action_space.sample())
    assert obs.shape == (5, 15) and rew.shape == (5,) and set(info["closest_approach"].shape) == {5}
    with pytest.raises(ValueError, match="num_envs"):
        sim.make_vec("pe1_e3_i3", num_envs=0)
