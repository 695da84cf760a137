"""Names for the 15-float observation of KSPDG's ``PursuitEvadeGroup1Env.get_observation``.

``obs[TIME]`` is mission elapsed time [s], ``obs[MASS]`` the pursuer's total mass [kg],
``obs[PROPELLANT]`` its monopropellant in KSP units (1,200 at start, 4 kg each; KSPDG's docs call it
kg, KSP reports units), then positions [m] and velocities [m/s] in the right-handed Kerbin-centred
inertial frame (rhcbci).
"""

from __future__ import annotations

__all__ = [
    "LEN",
    "TIME",
    "MASS",
    "PROPELLANT",
    "PURSUER_POS",
    "PURSUER_VEL",
    "EVADER_POS",
    "EVADER_VEL",
    "NAMES",
]

LEN: int = 15
TIME: int = 0
MASS: int = 1
PROPELLANT: int = 2
PURSUER_POS: slice = slice(3, 6)
PURSUER_VEL: slice = slice(6, 9)
EVADER_POS: slice = slice(9, 12)
EVADER_VEL: slice = slice(12, 15)

#: KSPDG's own key for each index (``observation_list_to_dict``).
NAMES: tuple[str, ...] = (
    "mission_elapsed_time",
    "pursuer_mass",
    "pursuer_propellant_mass",
    "posx_p_cb__rhcbci",
    "posy_p_cb__rhcbci",
    "posz_p_cb__rhcbci",
    "velx_p_cb__rhcbci",
    "vely_p_cb__rhcbci",
    "velz_p_cb__rhcbci",
    "posx_e_cb__rhcbci",
    "posy_e_cb__rhcbci",
    "posz_e_cb__rhcbci",
    "velx_e_cb__rhcbci",
    "vely_e_cb__rhcbci",
    "velz_e_cb__rhcbci",
)
