"""The README's baseline tables ("## Measured here"), from the committed records, and the fidelity
table, from the committed KSP log.

- `baselines-pe1`: results/baselines (studies/baselines.toml): naive, predictive and Lambert-MPC on
  PE1 E1-E4 I3, closest approach best / avg as KSPDG samples it, the continuous minimum's average,
  and the published figure beside it (a fixed map below: not a record of ours).
- `baselines-lbg1`, `baselines-sb1`: results/baselines-lbg1-sb1 (studies/baselines-lbg1-sb1.toml).
  Lady-bandit-guard: KSPDG's score, averaged over seeds, with (closest approach to the Lady / to the
  Guard), metres; "L" where every episode ended with the Lady captured (`result.metrics`'
  `is_lady_captured`), "G" where every episode ended with the Bandit captured by the Guard
  (`is_bandit_captured`); in some but not all, the count ("L 3/5"). Sun-blocking: KSPDG's score
  (the reward integral) with the pursuer's fuel, both averaged over seeds.
- `fidelity`: the per-interval table `python -m sim.fidelity` prints, made by its own code from
  sim/data/ (deterministic, about 3 s).

The baselines charge no latency that moves a figure (milliseconds at most), so each table is the
same on every rerun of its study.
"""
from __future__ import annotations

import statistics
import tomllib
from collections.abc import Callable

from .records import ROOT, by_scenario, cells, records, study

PE1 = "baselines"
GAMES = "baselines-lbg1-sb1"

PE1_LABELS = {"naive": "naive", "predictive": "predictive (the few-shot rules, no model)",
              "lambert": "Lambert-MPC (lamberthub, re-planned every 5 s)"}
# The published column: SpaceGym's averages for its naive and Lambert-MPC baselines, read from the
# project's table of published figures (agent/data/published.toml, which names its sources); the
# paper has no figure for the predictive rules.
_SPACEGYM = {"naive": "Naive", "lambert": "Lambert-MPC"}


def published(baseline: str) -> str:
    """'225.0 avg (SpaceGym)' for a baseline SpaceGym published, '-' otherwise."""
    rows = tomllib.loads((ROOT / "agent" / "data" / "published.toml").read_text())["row"]
    found = [r for r in rows if r["source"] == "SpaceGym" and r["method"] == _SPACEGYM.get(baseline)]
    if not found:
        return "-"
    return f"{found[0]['avg']} avg (SpaceGym)"


LBG1_LABELS = {"mpc": "the `mpc` expert (agent.games.lbg1.expert)", "naive": "naive (full throttle at the Lady)",
               "predictive": "predictive (the lbg1 few-shot rules, no model)",
               "lambert": "Lambert-MPC at the Lady (ignores the Guard)"}
SB1_LABELS = {"mpc": "the `mpc` expert (agent.games.sb1.expert)", "naive": "naive (full throttle at the blocking point)",
              "predictive": "predictive (the sb1 few-shot rules, no model)",
              "lambert": "Lambert-MPC at the blocking point"}


def _head(columns: list[str]) -> list[str]:
    return ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]


def column(scenario: str) -> str:
    """'pe1_e1_i3' -> 'E1', 'lbg1_lg0_i1' -> 'LG0 I1', 'sb1_e1_i2' -> 'I2'."""
    game, *parts = scenario.upper().split("_")
    if game == "PE1":
        return parts[0]
    if game == "SB1":
        return parts[-1]
    return " ".join(parts)


def _subjects(spec: dict, scenarios: list[str]) -> dict[str, list[dict]]:
    """{baseline: its records on `scenarios`}, in the study's order."""
    found = cells(r for r in records(spec["name"]) if r["job"]["scenario"] in scenarios)
    return {b: found[b] for b in spec["baselines"] if b in found}


def _mean(xs: list[float]) -> float:
    return statistics.fmean(xs)


def baselines_pe1() -> str:
    spec = study(PE1)
    scenarios = spec["scenarios"]
    lines = _head(["baseline", *map(column, scenarios), "continuous avg " + " / ".join(map(column, scenarios)),
                   "published"])
    for name, rs in _subjects(spec, scenarios).items():
        ca = by_scenario(rs, "closest_approach", scenarios)
        cont = by_scenario(rs, "closest_approach_continuous", scenarios)
        per = [f"{min(ca[s]):.1f} / {_mean(ca[s]):.1f}" for s in scenarios]
        lines.append(f"| {PE1_LABELS.get(name, name)} | {' | '.join(per)} | "
                     f"{' / '.join(f'{_mean(cont[s]):.1f}' for s in scenarios)} | {published(name)} |")
    return "\n".join(lines)


def captures(flags: list[float], letter: str) -> str:
    """' L' when every episode ended so, ' L 3/5' when some did, '' when none."""
    n = sum(bool(f) for f in flags)
    return "" if n == 0 else f" {letter}" if n == len(flags) else f" {letter} {n}/{len(flags)}"


def _game(prefix: str, name: str = GAMES) -> tuple[dict, list[str]]:
    spec = study(name)
    return spec, [s for s in spec["scenarios"] if s.startswith(prefix)]


def baselines_lbg1(name: str = GAMES, first: str = "baseline") -> str:
    """Lady-bandit-guard's table of study `name` (default: the baselines study)."""
    spec, scenarios = _game("lbg1_", name)
    lines = _head([first, *map(column, scenarios)])
    for name, rs in _subjects(spec, scenarios).items():
        score = by_scenario(rs, "weighted_score", scenarios)
        lady = by_scenario(rs, "closest_lady_bandit_approach", scenarios)
        guard = by_scenario(rs, "closest_bandit_guard_approach", scenarios)
        lady_caught = by_scenario(rs, "is_lady_captured", scenarios)
        bandit_caught = by_scenario(rs, "is_bandit_captured", scenarios)
        per = [f"{_mean(score[s]):,.0f} ({_mean(lady[s]):.0f} / {_mean(guard[s]):.0f})"
               f"{captures(lady_caught[s], 'L')}{captures(bandit_caught[s], 'G')}" for s in scenarios]
        lines.append(f"| {LBG1_LABELS.get(name, name)} | {' | '.join(per)} |")
    return "\n".join(lines)


def baselines_sb1(name: str = GAMES, first: str = "baseline") -> str:
    """Sun-blocking's table of study `name` (default: the baselines study)."""
    spec, scenarios = _game("sb1_", name)
    lines = _head([first, *map(column, scenarios)])
    for name, rs in _subjects(spec, scenarios).items():
        score = by_scenario(rs, "weighted_score", scenarios)
        fuel = by_scenario(rs, "pursuer_fuel_usage", scenarios)
        per = [f"{_mean(score[s]):.1f} ({_mean(fuel[s]):.0f} kg)" for s in scenarios]
        lines.append(f"| {SB1_LABELS.get(name, name)} | {' | '.join(per)} |")
    return "\n".join(lines)


def fidelity() -> str:
    """`python -m sim.fidelity`'s per-interval table: the committed log at the measured roll."""
    from sim import fidelity as f

    return f.format_table(f.interval_residuals(f.load_telemetry(f.TELEMETRY)))


EXPERTS = "experts-lbg1-sb1"  # the experts beside the rules, every operator charged 1 s a decision

TABLES: dict[str, Callable[[], str]] = {
    "baselines-pe1": baselines_pe1,
    "baselines-lbg1": baselines_lbg1,
    "baselines-sb1": baselines_sb1,
    "experts-lbg1": lambda: baselines_lbg1(EXPERTS, "operator (charged 1 s a decision)"),
    "experts-sb1": lambda: baselines_sb1(EXPERTS, "operator (charged 1 s a decision)"),
    "fidelity": fidelity,
}


if __name__ == "__main__":
    for make in TABLES.values():
        print(make() + "\n")
