"""What never enters training data: the evaluation seeds and the exact pe1 initial orbits.

Studies evaluate on the exact KSPDG cases I1-I4 with small seeds (0, 1, 2, ...). Demonstrations,
recordings and DAgger episodes therefore start from randomised orbits (see `training.demos`) and
use seeds from `TRAINING_SEED_BASE` up; the dataset builder refuses any transcript that does not.
"""
from __future__ import annotations

from typing import Any
from sim.scenarios import INITIAL_ORBITS

TRAINING_SEED_BASE = 1_000_000  # seeds below this are evaluation seeds, never training data


def exact_cases() -> dict[str, Any]:
    """The held-out initial orbits (KSPDG's I1-I4 elements), as the manifest records them."""

    return {f"I{i}": {"pursuer": list(p), "evader": list(e)} for i, (p, e, _) in INITIAL_ORBITS.items()}


def held_out() -> dict[str, Any]:
    """The manifest's record of what the data excludes."""
    return {"initial_orbits": exact_cases(), "seeds": f"below {TRAINING_SEED_BASE}",
            "rule": "every episode starts from a randomised orbit (header 'start') and uses a seed >= "
                    f"{TRAINING_SEED_BASE}"}


# How far a start must be from an exact case, element by element, to count as a different one
# (sma relative; ecc; inc, lpe, lan degrees; mna radians); a common rotation about Kerbin's axis
# (`rotation_deg`, a symmetry of the problem) does not make a case different.
_TOLERANCE = (1e-4, 1e-4, 1e-3, 1e-3, 1e-3, 1e-5)


def is_exact_case(pursuer: list[float], evader: list[float], rotation_deg: float = 0.0) -> str | None:
    """The name of the exact case (``I3``) these elements reproduce (before `rotation_deg`), or None."""

    for i, (p, e, _) in INITIAL_ORBITS.items():
        same = True
        for mine, ref in ((pursuer, p), (evader, e)):
            unrotated = list(mine)
            unrotated[4] = (unrotated[4] - rotation_deg) % 360.0
            for k, (a, b, tol) in enumerate(zip(unrotated, ref, _TOLERANCE)):
                diff = abs(a - b) / (b if k == 0 else 1.0)
                if k in (3, 4):
                    diff = min(diff, 360.0 - diff)
                same = same and diff <= tol
        if same:
            return f"I{i}"
    return None


def training_problem(header: dict[str, Any]) -> str | None:
    """Why a transcript may not be training data (None when it may), from its header."""
    start = header.get("start")
    if not isinstance(start, dict) or not start.get("randomised"):
        return (f"it starts from the exact {header.get('scenario', '?')} orbits, an evaluation case; fly training "
                "episodes with `agent demos` or `agent record` (randomised starts)")
    seed = header.get("seed")
    if not isinstance(seed, int) or seed < TRAINING_SEED_BASE:
        return f"its seed {seed!r} is an evaluation seed (training seeds are >= {TRAINING_SEED_BASE})"
    try:
        exact = is_exact_case(start["pursuer_elements"], start["evader_elements"], float(start.get("rotation_deg", 0.0)))
    except (KeyError, TypeError, ValueError, IndexError):
        return "its header does not say which orbits it started from ('start' needs pursuer_elements, evader_elements)"
    if exact:
        return f"its start reproduces the exact {exact} orbits, an evaluation case"
    return None
