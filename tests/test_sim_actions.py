"""Malformed actions raise ValueError naming the field and allowed values, and change nothing."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sim

NAN, INF = math.nan, math.inf


def snapshot(env):
    return env.state, env.np_random.bit_generator.state, env.unwrapped._buf.copy()


def assert_unchanged(env, before):
    state, rng, buf = before
    np.testing.assert_array_equal(env.state, state)
    assert env.np_random.bit_generator.state == rng
    np.testing.assert_array_equal(env.unwrapped._buf, buf)


@pytest.fixture()
def env():
    e = sim.make("pe1_e2_i2")  # E2 so that the random stream is part of the state checked
    e.reset(seed=5)
    e.step([1.0, 0.0, 0.0, 1.3])  # mid-episode, mid-burst
    return e


MALFORMED = [
    # (action, words the message must contain)
    ([NAN, 0.0, 0.0, 1.0], ["action[0]", "finite"]),
    ([0.0, INF, 0.0, 1.0], ["action[1]", "finite"]),
    ([0.0, 0.0, -INF, 1.0], ["action[2]", "finite"]),
    ([0.0, 0.0, 0.0, NAN], ["action[3]", "finite"]),
    (np.array([0.0, NAN, 0.0, 1.0]), ["action[1]", "finite"]),
    ({"burn_vec": [0.0, 0.0, NAN, 1.0], "ref_frame": 0, "vec_type": 0}, ["burn_vec[2]", "finite"]),
    ({"burn_vec": [0.0, 0.0, 0.0, INF], "ref_frame": 1, "vec_type": 1}, ["burn_vec[3]", "finite"]),
    ([1.0, 0.0, 0.0], ["action", "4 numbers"]),
    ([1.0, 0.0, 0.0, 1.0, 1.0], ["action", "4 numbers"]),
    ([], ["action", "4 numbers"]),
    (np.zeros((2, 4)), ["action", "4 numbers"]),
    ({"burn_vec": [1.0, 0.0, 1.0], "ref_frame": 0}, ["burn_vec", "4 numbers"]),
    ({"burn_vec": [1.0, 0.0, 0.0, 1.0], "ref_frame": 3}, ["ref_frame", "0 (vessel body", "1 (rhcbci", "2 (NTW"]),
    ({"burn_vec": [1.0, 0.0, 0.0, 1.0], "ref_frame": -1}, ["ref_frame", "0 (vessel body"]),
    ({"burn_vec": [1.0, 0.0, 0.0, 1.0], "ref_frame": 1.5}, ["ref_frame", "one of"]),
    ({"burn_vec": [1.0, 0.0, 0.0, 1.0], "ref_frame": "1"}, ["ref_frame", "one of"]),
    ({"burn_vec": [1.0, 0.0, 0.0, 1.0], "ref_frame": None}, ["ref_frame", "one of"]),
    ({"burn_vec": [1.0, 0.0, 0.0, 1.0], "ref_frame": NAN}, ["ref_frame", "one of"]),
    ({"burn_vec": [1.0, 0.0, 0.0, 1.0], "ref_frame": 0, "vec_type": 2}, ["vec_type", "0 (throttle", "1 (thrust"]),
    ({"burn_vec": [1.0, 0.0, 0.0, 1.0], "ref_frame": 0, "vec_type": True}, ["vec_type", "one of"]),
    ([1.0, 0.0, 0.0, -0.1], ["duration_s", "[0, 10]"]),
    ([1.0, 0.0, 0.0, 10.0001], ["duration_s", "[0, 10]"]),
    ({"burn_vec": [1.0, 0.0, 0.0, -5.0], "ref_frame": 2, "vec_type": 0}, ["burn_vec[3]", "duration_s", "[0, 10]"]),
    ([1.0, "x", 0.0, 1.0], ["action[1]", "real number"]),
    (["1", "0", "0", "1"], ["action[0]", "real number"]),
    ([None, 0.0, 0.0, 1.0], ["action[0]", "real number"]),
    ([1j, 0.0, 0.0, 1.0], ["action[0]", "real number"]),
    ([True, 0.0, 0.0, 1.0], ["action[0]", "real number"]),
    (np.array(["a", "b", "c", "d"]), ["action[0]", "real number"]),
    ({"burn_vec": "abcd", "ref_frame": 0}, ["burn_vec", "list of 4 numbers"]),
    ({"burn_vec": None, "ref_frame": 0}, ["burn_vec", "list of 4 numbers"]),
    ("1, 0, 0, 1", ["action must be", "burn_vec"]),
    (None, ["action must be", "burn_vec"]),
    (5.0, ["action must be", "burn_vec"]),
    ({"ref_frame": 0, "vec_type": 0}, ["burn_vec", "missing"]),
    ({"burn_vec": [1.0, 0.0, 0.0, 1.0]}, ["ref_frame", "missing", "0 (vessel body"]),
    ({"burn_vec": [1.0, 0.0, 0.0, 1.0], "ref_frame": 0, "frame": 1}, ["unknown key", "burn_vec, ref_frame, vec_type"]),
]


@pytest.mark.parametrize("action,words", MALFORMED)
def test_malformed_action_raises_and_leaves_state(env, action, words):
    before = snapshot(env)
    with pytest.raises(ValueError) as exc:
        env.step(action)
    for w in words:
        assert w in str(exc.value), (w, str(exc.value))
    assert_unchanged(env, before)
    # and the episode carries on exactly as if the bad call never happened
    twin = sim.make("pe1_e2_i2")
    twin.reset(seed=5)
    twin.step([1.0, 0.0, 0.0, 1.3])
    np.testing.assert_array_equal(env.step([0.5, 0.0, 0.0, 2.0])[0], twin.step([0.5, 0.0, 0.0, 2.0])[0])


def test_step_after_the_episode_ended(env):
    e = sim.make("pe1_e1_i3", episode_timeout=3.0)
    e.reset()
    _, _, _, trunc, _ = e.step([0.0, 0.0, 0.0, 5.0])
    assert trunc
    before = e.state
    with pytest.raises(ValueError, match=r"episode has ended \(timed out.*reset\(\)"):
        e.step([0.0, 0.0, 0.0, 1.0])
    np.testing.assert_array_equal(e.state, before)


def test_step_before_reset():
    with pytest.raises(ValueError, match="reset"):
        sim.make("pe1_e1_i1").step([0.0, 0.0, 0.0, 1.0])


def test_bad_reset_options_leave_the_episode():
    e = sim.make("pe1_e1_i3")
    e.reset()
    e.step([1.0, 0.0, 0.0, 2.0])
    before = e.state
    for opts in ({"pursuer_state": [1.0, 2.0]}, {"evader_state": [NAN] * 6}, {"epoch_offset": "x"}, {"warp": 2}):
        with pytest.raises(ValueError):
            e.reset(options=opts)
        np.testing.assert_array_equal(e.state, before)


@pytest.mark.parametrize(
    "options,word",
    [({"capture_dist": -1.0}, "capture_dist"), ({"episode_timeout": 0.0}, "episode_timeout"),
     ({"evader_throttle": 1.5}, "evader_throttle"), ({"control_range": NAN}, "control_range"),
     ({"pursuer_propellant": -3.0}, "pursuer_propellant")],
)
def test_bad_env_options(options, word):
    with pytest.raises(ValueError, match=word):
        sim.make("pe1_e3_i3", **options)


# ---- hypothesis: more malformed actions ---------------------------------------------------------

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
nonfinite = st.sampled_from([NAN, INF, -INF])
bad_duration = st.one_of(st.floats(max_value=-1e-9, allow_nan=False), st.floats(min_value=10.000001, allow_nan=False))
junk = st.one_of(st.text(max_size=3), st.none(), st.lists(finite, max_size=2), st.complex_numbers(), st.booleans())


@st.composite
def malformed_actions(draw):
    vec = [draw(finite) for _ in range(3)] + [draw(st.floats(0.0, 10.0))]
    kind = draw(st.sampled_from(["nonfinite", "duration", "junk", "length", "ref", "vtype"]))
    if kind == "nonfinite":
        vec[draw(st.integers(0, 3))] = draw(nonfinite)
    elif kind == "duration":
        vec[3] = draw(bad_duration)
    elif kind == "junk":
        vec[draw(st.integers(0, 3))] = draw(junk)
    elif kind == "length":
        n = draw(st.integers(0, 8).filter(lambda k: k != 4))
        vec = [draw(finite) for _ in range(n)]
    ref = draw(st.integers(0, 2))
    vtype = draw(st.integers(0, 1))
    if kind == "ref":
        ref = draw(st.one_of(st.integers().filter(lambda k: k not in (0, 1, 2)), st.floats().filter(lambda x: x not in (0, 1, 2)), junk))
    if kind == "vtype":
        vtype = draw(st.one_of(st.integers().filter(lambda k: k not in (0, 1)), junk))
    if kind in ("ref", "vtype") or draw(st.booleans()):
        return {"burn_vec": vec, "ref_frame": ref, "vec_type": vtype}
    return draw(st.sampled_from([vec, tuple(vec)]))


@settings(max_examples=300, deadline=None)
@given(action=malformed_actions())
def test_hypothesis_malformed_actions(action):
    e = _hyp_env()
    before = snapshot(e)
    with pytest.raises(ValueError):
        e.step(action)
    assert_unchanged(e, before)


_ENV = {}


def _hyp_env():
    if "e" not in _ENV:
        e = sim.make("pe1_e2_i2")
        e.reset(seed=11)
        e.step([0.2, 0.1, 0.0, 0.7])
        _ENV["e"] = e
    return _ENV["e"]


@settings(max_examples=200, deadline=None)
@given(
    vec=st.lists(st.floats(-50.0, 50.0, allow_nan=False), min_size=3, max_size=3),
    duration=st.floats(0.0, 10.0),
    ref=st.integers(0, 2),
    vtype=st.integers(0, 1),
)
def test_hypothesis_valid_actions_never_raise_and_keep_physics_sane(vec, duration, ref, vtype):
    e = _valid_env()
    if e.done:
        e.reset(seed=1)
    o0 = e.unwrapped._obs.copy()
    o, r, term, trunc, info = e.step({"burn_vec": [*vec, duration], "ref_frame": ref, "vec_type": vtype})
    assert np.all(np.isfinite(o))
    assert 0.0 <= o[2] <= o0[2]
    assert o[0] == pytest.approx(min(o0[0] + duration, 240.0), abs=1e-9) or term
    # never more than the full-thrust flow on all three axes: (8000 + 4000 + 4000) N / 2353.6 m/s
    assert (o0[2] - o[2]) * 4.0 <= 16000.0 / (9.80665 * 240.0) * duration * (1 + 1e-12) + 1e-12
    assert info["closest_approach"] <= np.linalg.norm(o[9:12] - o[3:6]) + 1e-9


def _valid_env():
    if "v" not in _ENV:
        e = sim.make("pe1_e3_i3", pursuer_propellant=30.0)
        e.reset(seed=1)
        _ENV["v"] = e
    return _ENV["v"]
