"""The manual replies fire on the paper's triggers, point where the paper says, and are data."""
import numpy as np
import pytest

import sim
from agent.games.pe1.features import observe
from agent.fewshot import FewShotConfigError, FewShotSchedule, load_responses


def _trajectory(scenario="pe1_e1_i3", seconds=200, step=5.0):
    """Real observations of a pursuer closing in (naive burns), every `step` seconds."""
    env = sim.make(scenario)
    o, _ = env.reset(seed=0)
    out = [o]
    t = 0.0
    while t < seconds:
        throttle = [1.0, 0.0, 0.0, step] if t < 30 else [0.0, 0.0, 0.0, step]
        o, _, term, trunc, _ = env.step(throttle)
        out.append(o)
        t += step
        if term or trunc:
            break
    return out


def test_schedule_fires_each_reply_once_on_its_trigger():
    sched = FewShotSchedule()
    fired = []
    for o in _trajectory():
        f = observe(o)
        r = sched.check(f)
        if r is not None:
            fired.append((r.name, f.t1))
    names = [n for n, _ in fired]
    assert names[0] == "approach"
    assert len(names) == len(set(names))  # each at most once
    for name, t1 in fired:
        if name == "intercept":
            assert t1 < 60.0
        if name == "brake":
            assert t1 < 30.0


def test_directions_are_u_then_u1_then_the_braking_mix():
    o = _trajectory(seconds=20)[-1]
    f = observe(o)
    by_name = {r.name: r for r in load_responses()}
    assert by_name["approach"].throttle(f) == pytest.approx(f.u)
    assert by_name["intercept"].throttle(f) == pytest.approx(f.u1)
    v = f.v_rel_paper / np.linalg.norm(f.v_rel_paper)
    mix = 0.6 * f.u1 - 0.4 * v
    mix = mix / max(1.0, np.linalg.norm(mix))
    assert by_name["brake"].throttle(f) == pytest.approx(mix)
    assert np.linalg.norm(by_name["brake"].throttle(f)) <= 1.0 + 1e-12
    text = by_name["intercept"].reasoning(f.u1)
    assert "{direction}" not in text and f"{round(float(f.u1[0]), 2) + 0.0:g}" in text


def test_triggers_and_weights_come_from_the_data_file(tmp_path):
    p = tmp_path / "shots.toml"
    p.write_text('[[response]]\nname = "late"\ntrigger = { t1_below = 5000.0 }\ndirection = { u = -1.0 }\ntext = "back off {direction}"\n')
    sched = FewShotSchedule(load_responses(p))
    f = observe(_trajectory(seconds=5)[-1])
    r = sched.check(f)
    assert r.name == "late" and r.throttle(f) == pytest.approx(-f.u)
    assert sched.check(f) is None  # once only


@pytest.mark.parametrize("body,message", [
    ('[[response]]\nname="a"\ntrigger="first"\ndirection={w=1.0}\ntext="x"\n', "field 'direction' must weight some of u, u1, v_rel"),
    ('[[response]]\nname="a"\ntrigger="sometimes"\ndirection={u=1.0}\ntext="x"\n', "field 'trigger' must be"),
    ('[[response]]\nname="a"\ndirection={u=1.0}\ntext="x"\n', "missing field 'trigger'"),
    ('[[response]]\nname="a"\ntrigger="first"\ndirection={u=1.0}\ntext="x"\ncolour="red"\n', "unknown key 'colour'"),
])
def test_a_bad_fewshot_file_names_file_reply_and_field(tmp_path, body, message):
    p = tmp_path / "bad.toml"
    p.write_text(body)
    with pytest.raises(FewShotConfigError) as e:
        load_responses(p)
    assert str(p) in str(e.value) and "response 1 (a)" in str(e.value) and message in str(e.value)
