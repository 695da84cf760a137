"""Regression figures: closest approach of two scripted pursuers in every scenario (seed 0).

* naive: full throttle toward the evader, body frame ``[1, 0, 0, 1]`` every 1 s (SpaceGym's
  "naive" baseline; the paper reports 229.75 / 267.51 m best / avg for E1, 182.28 / 236.10 for E2,
  225.0 for E3 and 215.20 / 216.49 for E4 on I3, in the real game with real latencies);
* idle: zero throttle, ``[0, 0, 0, 1]`` every 1 s.

A change in physics, integration, event location or evader policy moves these numbers; if it is
intended, re-record them (the table prints with ``python tests/test_sim_regression.py``).
"""

import pytest

import sim

# name: (naive closest approach [m], its time [s], idle closest approach [m], its time [s])
FIGURES = {
    "pe1_e1_i1": (12.70949016190607, 61.32134017917801, 5.000000000001459, 121.60019049493567),
    "pe1_e1_i2": (5.000000000000532, 72.35559172691916, 456.7818636795895, 0.0),
    "pe1_e1_i3": (231.34215832317022, 192.93336094397472, 2617.9925488464673, 121.24903489915998),
    "pe1_e1_i4": (465.8916207329094, 43.32314881810486, 999.5375394367767, 62.99559478965971),
    "pe1_e2_i1": (50.44899361922988, 61.077177987055556, 97.59982504476181, 114.54326545314844),
    "pe1_e2_i2": (164.77334619897897, 152.67446864297986, 456.7818636795895, 0.0),
    "pe1_e2_i3": (216.2800630850379, 179.20919625602946, 2617.9925488464673, 121.24903489915998),
    "pe1_e2_i4": (431.68156501119137, 43.45556682229384, 1002.4483341384476, 64.30332877143582),
    "pe1_e3_i1": (12.858461140331645, 61.32101106190409, 16.59076069614556, 121.66108595439884),
    "pe1_e3_i2": (5.000000000000293, 72.17987424741827, 456.7818636795895, 0.0),
    "pe1_e3_i3": (231.34215832317022, 192.93336094397472, 2617.9925488464673, 121.24903489915998),
    "pe1_e3_i4": (465.8916207329094, 43.32314881810486, 999.5375394367767, 62.99559478965971),
    "pe1_e4_i1": (80.2602984452248, 57.82851285603225, 269.1356454085668, 94.10967337159762),
    "pe1_e4_i2": (66.3687956321501, 153.42722779956208, 456.7818636795895, 0.0),
    "pe1_e4_i3": (214.36791942750298, 170.23226325814124, 2617.9925874950773, 0.0),
    "pe1_e4_i4": (545.1127873852722, 44.003236965998155, 1219.9684181170646, 58.73348547187658),
}

POLICIES = {"naive": [1.0, 0.0, 0.0, 1.0], "idle": [0.0, 0.0, 0.0, 1.0]}


def fly(name, action):
    env = sim.make(name)
    env.reset(seed=0)
    while True:
        _, _, term, trunc, info = env.step(action)
        if term or trunc:
            return info, term


@pytest.mark.parametrize("name", list(FIGURES))
def test_regression_figures(name):
    naive_d, naive_t, idle_d, idle_t = FIGURES[name]
    info, _ = fly(name, POLICIES["naive"])
    assert info["closest_approach"] == pytest.approx(naive_d, rel=1e-6, abs=1e-6)
    assert info["closest_approach_time"] == pytest.approx(naive_t, rel=1e-6, abs=1e-6)
    info, _ = fly(name, POLICIES["idle"])
    assert info["closest_approach"] == pytest.approx(idle_d, rel=1e-6, abs=1e-6)
    assert info["closest_approach_time"] == pytest.approx(idle_t, rel=1e-6, abs=1e-6)


def test_naive_on_i3_is_in_the_published_range():
    # the simulator's naive pursuer lands where the real game's did (SpaceGym: 225 m on average)
    for e in (1, 2, 3, 4):
        assert 180.0 < FIGURES[f"pe1_e{e}_i3"][0] < 270.0


def test_unactuated_i1_conjunction_is_a_capture():
    # I1's orbits meet at the pursuer's apoapsis: doing nothing passes within 6 cm (sim.predict),
    # so the passive E1 is captured at 5 m while E3 evades
    info, captured = fly("pe1_e1_i1", POLICIES["idle"])
    assert captured and info["closest_approach"] == pytest.approx(5.0, abs=1e-6)
    info, captured = fly("pe1_e3_i1", POLICIES["idle"])
    assert not captured and info["evader_fuel_usage"] > 0.0


if __name__ == "__main__":  # re-record
    for name in FIGURES:
        n, _ = fly(name, POLICIES["naive"])
        i, _ = fly(name, POLICIES["idle"])
        print(f'    "{name}": ({n["closest_approach"]!r}, {n["closest_approach_time"]!r}, '
              f'{i["closest_approach"]!r}, {i["closest_approach_time"]!r}),')
