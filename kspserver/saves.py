"""KSPDG's mission saves as `space_center.load(name)` starts them: which vessels, where, with what.

Every public save KSPDG's environments load (`pe1_i{1..4}_init`, `lbg1_i{1,2}_init`,
`sb1_i{1..5}_init`) starts from the simulator's own numbers for the same case (its reset
observation: the saves' orbits at the save's universal time, full tanks), so a flight through the
server and one through `sim.make` begin from the same state. The vessel order is the save's, as
KSPDG unpacks `space_center.vessels`: evader then pursuer in pe1 and sb1; Lady, Bandit, Guard in
lbg1.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import sim
from kspserver.world import Vessel
from sim import constants as C
from sim.lbg1 import env as LBG

__all__ = ["SAVES", "Save", "build"]


@dataclass(frozen=True)
class Save:
    """One save: the simulator scenario holding its orbits, and its vessels' names in order."""

    name: str
    scenario: str  # a sim scenario with the same initial orbits (its bots are not used)
    vessel_names: tuple[str, ...]
    agent_index: int  # which vessel the agent flies (the save's active vessel)


SAVES: dict[str, Save] = {}
for _i in range(1, 5):
    SAVES[f"pe1_i{_i}_init"] = Save(f"pe1_i{_i}_init", f"pe1_e1_i{_i}", ("Evader", "Pursuer"), 1)
for _i in range(1, 3):
    SAVES[f"lbg1_i{_i}_init"] = Save(f"lbg1_i{_i}_init", f"lbg1_lg0_i{_i}", ("Lady", "Bandit", "Bodyguard"), 1)
for _i in range(1, 6):
    SAVES[f"sb1_i{_i}_init"] = Save(f"sb1_i{_i}_init", f"sb1_e1_i{_i}", ("Evader", "Pursuer"), 1)


def _rcs_vessel(name: str, obs: np.ndarray, at: int, roll: float, mono_kg: float) -> Vessel:
    return Vessel(name=name, r=np.array(obs[at:at + 3], dtype=float), v=np.array(obs[at + 3:at + 6], dtype=float),
                  dry_mass=C.DRY_MASS, mono=mono_kg, roll_deg=roll)


def build(save_name: str) -> tuple[list[Vessel], float, int]:
    """The vessels of save `save_name` in the save's order, its universal time, and the index of
    the agent's vessel. ValueError naming the saves this server has for an unknown one."""
    if save_name not in SAVES:
        raise ValueError(f"no save named {save_name!r} in this server; it has {', '.join(SAVES)} "
                         "(KSPDG's public environments; LG3-LG6 and the 2022-05-16 case are not emulated)")
    save = SAVES[save_name]
    env = sim.make(save.scenario)
    obs, _ = env.reset(seed=0)
    env.close()
    roll = sim.roll_of(save.scenario)
    ut0 = float(obs[0])
    full = C.PROPELLANT_UNITS * C.KG_PER_UNIT
    agent_mono = float(obs[2]) * C.KG_PER_UNIT
    if sim.game_of(save.scenario) == "lbg1":
        lady = Vessel(name="Lady", r=np.array(obs[9:12]), v=np.array(obs[12:15]), dry_mass=LBG.LADY_DRY_MASS,
                      mono=0.0, roll_deg=roll, rcs=False, liquid=LBG.LADY_PROPELLANT,
                      engine_thrust=LBG.CHEETAH_THRUST, engine_isp=LBG.CHEETAH_ISP)
        bandit = _rcs_vessel("Bandit", obs, 3, roll, agent_mono)
        guard = _rcs_vessel("Bodyguard", obs, 15, roll, full)
        vessels = [lady, bandit, guard]
        chased = lady
    else:
        evader = _rcs_vessel("Evader", obs, 9, roll, full)
        pursuer = _rcs_vessel("Pursuer", obs, 3, roll, agent_mono)
        vessels = [evader, pursuer]
        chased = evader
    agent = vessels[save.agent_index]
    for ves in vessels:  # noses: the agent's at what it chases (SAS target, as KSPDG sets), others prograde
        d = chased.r - ves.r if ves is agent else ves.v
        ves.nose = d / np.linalg.norm(d)
    return vessels, ut0, save.agent_index
