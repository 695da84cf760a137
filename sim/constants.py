"""Physical constants of KSPDG's ``pe1`` group (Kerbin, the RCS vessel, the scoring weights).

Every figure comes from KSPDG's source and mission saves; docs/kspdg.md says which file gives each
and how real KSP telemetry checks them. Keeping them in one place lets the tests check them.
"""

from __future__ import annotations

# Central body: Kerbin.
MU_KERBIN: float = 3.5316e12  # gravitational parameter [m^3/s^2]
R_KERBIN: float = 600_000.0  # equatorial radius [m]
G0: float = 9.80665  # standard gravity, only used with the specific impulse [m/s^2]

# Vehicles (pursuer and evader are identical).
DRY_MASS: float = 1_885.0  # [kg]
PROPELLANT_UNITS: float = 1_200.0  # monopropellant at start [units, as KSP reports them]
KG_PER_UNIT: float = 4.0  # monopropellant density [kg per unit]
WET_MASS: float = DRY_MASS + PROPELLANT_UNITS * KG_PER_UNIT  # 6,685 kg

# RCS: RV-105 nozzles in vacuum.
ISP: float = 240.0  # vacuum specific impulse [s]
THRUST_PER_NOZZLE: float = 1_000.0  # [N]
THRUST_FORWARD: float = 8 * THRUST_PER_NOZZLE
THRUST_REVERSE: float = 8 * THRUST_PER_NOZZLE
THRUST_RIGHT: float = 4 * THRUST_PER_NOZZLE
THRUST_LEFT: float = 4 * THRUST_PER_NOZZLE
THRUST_DOWN: float = 4 * THRUST_PER_NOZZLE
THRUST_UP: float = 4 * THRUST_PER_NOZZLE
EXHAUST_VELOCITY: float = G0 * ISP  # effective exhaust velocity [m/s]; mass flow = thrust / this

# Episode defaults (KSPDG's).
CAPTURE_DIST: float = 5.0  # [m]
EPISODE_TIMEOUT: float = 240.0  # [s]
EVADE_DIST: float = 200.0  # E3 evades when the pursuer is closer than this [m]
CONTROL_RANGE: float = 2_200.0  # E2/E3 only manoeuvre within this range of the pursuer [m]
E3_THROTTLE: float = 1.0
E4_THROTTLE: float = 0.2
MAX_STEP_DURATION: float = 10.0  # longest burn a single action may hold [s]
PHYSICS_TICK: float = 0.02  # KSP's physics step: E3 switches at most once per tick [s]

# weighted_score = (0.1 d)^2 + (0.5 v)^1.5 + (0.1 f)^1.25 + (0.01 t)^1  (KSPDG's pe1_base).
SCORE_DIST_SCALE, SCORE_DIST_WEIGHT = 0.1, 2.0
SCORE_SPEED_SCALE, SCORE_SPEED_WEIGHT = 0.5, 1.5
SCORE_FUEL_SCALE, SCORE_FUEL_WEIGHT = 0.1, 1.25
SCORE_TIME_SCALE, SCORE_TIME_WEIGHT = 0.01, 1.0


def weighted_score(distance: float, speed: float, fuel_kg: float, time_s: float) -> float:
    """KSPDG's pe1 score (lower is better) from the closest-approach distance, speed, fuel and time."""
    return (
        (SCORE_DIST_SCALE * distance) ** SCORE_DIST_WEIGHT
        + (SCORE_SPEED_SCALE * speed) ** SCORE_SPEED_WEIGHT
        + (SCORE_FUEL_SCALE * fuel_kg) ** SCORE_FUEL_WEIGHT
        + (SCORE_TIME_SCALE * time_s) ** SCORE_TIME_WEIGHT
    )
