"""The simulator against real KSP: a logged PE1_E1_I3 run (sim/data, MIT licence), interval by
interval and replayed open loop. The measured roll reproduces KSP; the old frame does not."""

import numpy as np
import pytest

from sim import fidelity as F

TEL = F.load_telemetry()


def test_the_telemetry_carries_its_licence_and_source():
    readme = (F.TELEMETRY.parent / "README.md").read_text()
    assert "MIT License" in readme and "Copyright (c) 2022 Massachusetts Institute of Technology" in readme
    assert "ARCLab-MIT/kspdg" in readme and "e08a70a" in readme
    assert TEL.obs.shape == (46, 15) and TEL.time[0] == pytest.approx(7.94)


def test_every_held_throttle_changes_the_velocity_as_in_ksp():
    """Tolerance 15 mm/s an interval (a 0.5 s burn gives 300 mm/s). The log's readings can be one
    0.02 s physics tick off; the method takes each interval's elapsed time from the pursuer's
    positions (a tick is 43 m) and corrects a velocity read one tick off by one tick of gravity
    (126 mm/s), choosing the correction by the impulse's size only, so it cannot favour a roll.
    What is left is the burns' quantisation to whole ticks: one tick of thrust is 12 mm/s."""
    rows = F.interval_residuals(TEL, 37.0)
    used = [r for r in rows if r.used]
    assert len(used) >= 35
    assert max(r.residual for r in used) <= F.RESIDUAL_TOLERANCE
    assert np.median([r.residual for r in used]) < 0.002
    # the roll KSP's own impulses imply, interval by interval
    rolls = np.array([r.roll_ksp for r in used])
    assert np.median(rolls) == pytest.approx(37.0, abs=0.05) and np.ptp(rolls) < 0.2
    # nothing was dropped because of the roll: the exclusions come from the log alone
    assert [r.used for r in F.interval_residuals(TEL, -90.0)] == [r.used for r in rows]


def test_the_old_frame_misses_ksp():
    # down = minus the orbit normal (g = -90): 127 degrees off, so every lateral burn pushes wrong
    used = [r for r in F.interval_residuals(TEL, -90.0) if r.used]
    assert min(r.residual for r in used) > 0.3


def test_open_loop_replay_of_the_whole_run_stays_within_3_m():
    """45 burns flown open loop from the first row (burn times from the propellant record and the
    runner's one-step pipeline) for 38.7 s; each logged vessel read at the tick it matches."""
    rep = F.replay(TEL, 37.0)
    assert rep.burns == 45
    assert rep.error.max() < 3.0 and rep.final == rep.error[-1]
    assert F.replay(TEL, -90.0).final > 100.0  # the old frame ends hundreds of metres away


def test_a_frame_kept_by_the_smallest_rotation_agrees_with_the_constant_angle_on_this_run():
    kept = F.transported_roll(TEL, 37.0)
    assert np.abs(kept - 37.0).max() < 0.15


def test_the_command_prints_the_table(capsys):
    assert F.main([]) == 0
    out = capsys.readouterr().out
    assert "| # | t [s] |" in out and "median" in out and "Open-loop replay" in out
    assert F.main(["--csv", "/nonexistent.csv"]) == 2
