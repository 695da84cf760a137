"""Regression figures: closest approach of two scripted pursuers in every scenario (seed 0).

* naive: full throttle toward the evader, body frame ``[1, 0, 0, 1]`` every 1 s (SpaceGym's
  "naive" baseline; the paper reports 229.75 / 267.51 m best / avg for E1, 182.28 / 236.10 for E2,
  225.0 for E3 and 215.20 / 216.49 for E4 on I3, in the real game with real latencies);
* idle: zero throttle, ``[0, 0, 0, 1]`` every 1 s.

Each figure is recorded twice: as KSPDG measures it (``closest_approach``, sampled at the end of
every 1 s step) and over the continuous trajectory (``closest_approach_continuous``). The naive
pursuer only thrusts forward, so its flights do not depend on the body frame's roll, except on E2,
whose random bursts push along the evader's rolled axes.

A change in physics, integration, event location or evader policy moves these numbers; if it is
intended, re-record them (the table prints with ``python tests/test_sim_regression.py``).
"""

import pytest

import sim

# name: (naive: sampled closest approach [m], continuous [m], its time [s]; idle: the same three)
FIGURES = {
    "pe1_e1_i1": (37.8962088151914, 12.709490161208294, 61.32134017918074,
        5.000000000001459, 5.000000000001459, 121.60019049493567),
    "pe1_e1_i2": (5.000000000000532, 5.000000000000532, 72.35559172691916,
        456.7818636795895, 456.7818636795895, 0.0),
    "pe1_e1_i3": (231.39880162148265, 231.34215832437974, 192.93336094392907,
        2617.9925488466374, 2617.9925488464673, 121.24903489915998),
    "pe1_e1_i4": (466.5929750972394, 465.89162073263884, 43.32314881810265,
        999.537554444231, 999.5375394367767, 62.99559478965971),
    "pe1_e2_i1": (43.71821369118456, 35.955130964508314, 61.21928796149642,
        132.66847991457863, 132.64835640953837, 115.05135407696069),
    "pe1_e2_i2": (119.32499016919921, 119.32499016919921, 240.0,
        456.7818636795895, 456.7818636795895, 0.0),
    "pe1_e2_i3": (250.2113255753267, 248.80662855646037, 178.62936004344357,
        2617.9925488466374, 2617.9925488464673, 121.24903489915998),
    "pe1_e2_i4": (526.9595106793806, 526.6825271451145, 42.78003723093117,
        1102.0005065456041, 1101.9527786011474, 59.702916645857314),
    "pe1_e3_i1": (37.91969367726494, 12.858461139300818, 61.32101106191742,
        21.115189234343248, 16.59076069614556, 121.66108595439884),
    "pe1_e3_i2": (5.000000000000293, 5.000000000000293, 72.17987424741827,
        456.7818636795895, 456.7818636795895, 0.0),
    "pe1_e3_i3": (231.39880162148265, 231.34215832437974, 192.93336094392907,
        2617.9925488466374, 2617.9925488464673, 121.24903489915998),
    "pe1_e3_i4": (466.5929750972394, 465.89162073263884, 43.32314881810265,
        999.537554444231, 999.5375394367767, 62.99559478965971),
    "pe1_e4_i1": (82.82327700322732, 80.26029844568814, 57.82851285602261,
        269.2149882512113, 269.1356454085668, 94.10967337159762),
    "pe1_e4_i2": (69.6000714590434, 66.3687956321977, 153.42722779955648,
        456.7818636795895, 456.7818636795895, 0.0),
    "pe1_e4_i3": (214.93990666795258, 214.36791942633272, 170.23226325812567,
        2617.9925874950773, 2617.9925874950773, 0.0),
    "pe1_e4_i4": (545.1128426447503, 545.1127873854987, 44.00323696599959,
        1220.016264861034, 1219.9684181170646, 58.73348547187658),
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
    for policy, (sampled, d, t) in zip(POLICIES, (FIGURES[name][:3], FIGURES[name][3:])):
        info, _ = fly(name, POLICIES[policy])
        assert info["closest_approach"] == pytest.approx(sampled, rel=1e-6, abs=1e-6)
        assert info["closest_approach_continuous"] == pytest.approx(d, rel=1e-6, abs=1e-6)
        assert info["closest_approach_continuous_time"] == pytest.approx(t, rel=1e-6, abs=1e-6)
        assert info["closest_approach"] >= info["closest_approach_continuous"]


def test_naive_on_i3_is_in_the_published_range():
    # the simulator's naive pursuer lands where the real game's did (SpaceGym: 225 m on average)
    for e in (1, 2, 3, 4):
        assert 180.0 < FIGURES[f"pe1_e{e}_i3"][0] < 270.0
        assert 180.0 < FIGURES[f"pe1_e{e}_i3"][1] < 270.0


def test_unactuated_i1_conjunction_is_a_capture():
    # I1's orbits meet at the pursuer's apoapsis: doing nothing passes within 6 cm (sim.predict),
    # so the passive E1 is captured at 5 m while E3 evades
    info, captured = fly("pe1_e1_i1", POLICIES["idle"])
    assert captured and info["closest_approach"] == pytest.approx(5.0, abs=1e-6)
    info, captured = fly("pe1_e3_i1", POLICIES["idle"])
    assert not captured and info["evader_fuel_usage"] > 0.0


if __name__ == "__main__":  # re-record
    for name in sim.SCENARIOS:
        n, _ = fly(name, POLICIES["naive"])
        i, _ = fly(name, POLICIES["idle"])
        print(f'    "{name}": ({n["closest_approach"]!r}, {n["closest_approach_continuous"]!r}, '
              f'{n["closest_approach_continuous_time"]!r},\n        {i["closest_approach"]!r}, '
              f'{i["closest_approach_continuous"]!r}, {i["closest_approach_continuous_time"]!r}),')
