"""The 16 KSPDG ``pe1`` scenarios: evader policy E1..E4 crossed with initial orbits I1..I4.

The elements are the ones in KSPDG's mission saves (``pe1_i{1..4}_init``), at the epoch where each
episode's mission clock starts; ``ROLL_DEG`` is each case's body-frame roll (``sim.frames``). Sources:
docs/kspdg.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

__all__ = ["Elements", "Scenario", "INITIAL_ORBITS", "ROLL_DEG", "ROLL_UNCERTAINTY", "EVADER_POLICIES", "SCENARIOS",
           "gym_id", "lookup"]


class Elements(NamedTuple):
    """Keplerian elements as KSP saves them (SMA m, ECC, INC/LPE/LAN degrees, MNA radians)."""

    sma: float
    ecc: float
    inc_deg: float
    lpe_deg: float
    lan_deg: float
    mna: float


#: (pursuer, evader, description) per initial-orbit case.
INITIAL_ORBITS: dict[int, tuple[Elements, Elements, str]] = {
    1: (
        Elements(724999.9, 0.034483000636100769, 0.0001, 180.0, 0.0, 2.7743753789701864),
        Elements(750000.0, 0.0, 0.0001, 180.0, 0.0, 2.7925268031909272),
        "elliptical pursuer below a circular evader, tangential conjunction at the pursuer's apoapsis",
    ),
    2: (
        Elements(750000.0, 0.0, 1.0, 0.0, 0.0, 0.034906585039886591),
        Elements(750000.0, 0.0, 0.0001, 0.0, 0.0, 0.034906585039886591),
        "relatively inclined orbits (1 degree) with an unactuated conjunction",
    ),
    3: (
        Elements(750000.0, 0.0, 0.0, 0.0, 0.0, 5.9306287982767323),
        Elements(750000.0, 0.0, 0.0001, 0.0, 0.0, 5.9341194567807207),
        "same circular orbit, about 2.6 km apart (0.2 degree of mean anomaly)",
    ),
    4: (
        Elements(754500.1875, 0.0072900000959634781, 1.0, 355.0, 350.0, 6.1959188445798699),
        Elements(750000.0, 0.0, 0.0001, 0.0, 0.0, 5.9341194567807207),
        "inclined, out of phase, unsynchronised periods",
    ),
}

#: Body-frame roll g [deg] per initial-orbit case, against the (R, N) reference of ``sim.frames``.
#: I3 is measured in real KSP; I1, I2, I4 come from the model in ``sim.attitude`` (the saved
#: starting attitude slewed to the target, calibrated on I3), which nothing has checked.
ROLL_DEG: dict[int, float] = {1: 57.5, 2: 55.1, 3: 37.0, 4: 32.8}

#: How far each value may be from the real one, in words (docs/kspdg.md has the reasoning).
ROLL_UNCERTAINTY: dict[int, str] = {
    1: "modelled, not measured: about +-35 deg (23.3 deg if SAS's extra roll turns with the slew's direction)",
    2: "modelled, not measured: unknown (the nose turns 179.5 deg, north to almost south, and the axis SAS "
       "turns about decides the roll)",
    3: "measured in real KSP: 37.0 deg, +-0.1 over 35 burn intervals",
    4: "modelled, not measured: about +-15 deg (21.6 deg if SAS's extra roll scales with its 31 deg slew)",
}

EVADER_POLICIES: dict[int, str] = {
    1: "passive: never manoeuvres",
    2: "random evasion inside the control range (SAS prograde, random throttle bursts)",
    3: "heuristic evasion: full throttle along its orbit normal whenever the pursuer is within evade_dist",
    4: "low-thrust orbit raise from the start: forward prograde at throttle 0.2",
}


@dataclass(frozen=True)
class Scenario:
    """One pe1 environment: which evader policy flies which initial orbits."""

    name: str
    evader_policy: int
    initial_orbits: int
    pursuer: Elements
    evader: Elements
    description: str

    @property
    def gym_id(self) -> str:
        """The Gymnasium id this scenario is registered under."""
        return gym_id(self.name)

    @property
    def roll_deg(self) -> float:
        """The body-frame roll of this scenario's vessels [deg] (``ROLL_DEG``; see ``sim.frames``)."""
        return ROLL_DEG[self.initial_orbits]

    @property
    def kspdg_class(self) -> str:
        """KSPDG's class name for the same scenario (e.g. ``PE1_E3_I3_Env``)."""
        return f"PE1_E{self.evader_policy}_I{self.initial_orbits}_Env"


def gym_id(name: str) -> str:
    """``pe1_e3_i3`` -> ``kspdg-sim/PE1_E3_I3-v0``."""
    return f"kspdg-sim/{name.upper()}-v0"


SCENARIOS: dict[str, Scenario] = {}
for _e in range(1, 5):
    for _i in range(1, 5):
        _p, _ev, _desc = INITIAL_ORBITS[_i]
        _name = f"pe1_e{_e}_i{_i}"
        SCENARIOS[_name] = Scenario(_name, _e, _i, _p, _ev, f"E{_e} ({EVADER_POLICIES[_e]}); I{_i}: {_desc}")


def lookup(name: str) -> Scenario:
    """Find a scenario by ``pe1_e3_i3``, ``PE1_E3_I3``, ``PE1_E3_I3_Env`` or its Gymnasium id."""
    if not isinstance(name, str):
        raise ValueError(f"scenario name must be a string, one of {', '.join(SCENARIOS)}; got {name!r}")
    key = name.strip()
    if key.startswith("kspdg-sim/"):
        key = key[len("kspdg-sim/"):]
    key = key.lower()
    for suffix in ("-v0", "_env"):
        if key.endswith(suffix):
            key = key[: -len(suffix)]
    if key not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; valid names: {', '.join(SCENARIOS)}")
    return SCENARIOS[key]


def normalise(name: str) -> str:
    """``kspdg-sim/LBG1_LG1_I2-v0``, ``LBG1_LG1_I2_V1``, ``LBG1_LG1_I2_Env`` -> ``lbg1_lg1_i2``."""
    key = name.strip()
    if key.startswith("kspdg-sim/"):
        key = key[len("kspdg-sim/"):]
    key = key.lower()
    for suffix in ("-v0", "_env", "_v1"):
        if key.endswith(suffix):
            key = key[: -len(suffix)]
    return key
