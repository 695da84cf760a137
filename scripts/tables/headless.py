"""The README's "Your KSPDG agent, headless" table: each committed episode of results/kspdg-headless
(scripts/kspdg_episode.py: KSPDG's own environment class and runner on `agent serve`) beside the
same case flown by `agent run` on the simulator."""
from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from .records import RESULTS

#: per game: the score KSPDG's get_info reports, its label, and what better means
SCORE = {"pe1": ("closest_approach", "closest approach [m]", "lower"),
         "lbg1": ("weighted_score", "score d_LB^2 + 1e6/(d_BG + 0.1)", "lower"),
         "sb1": ("weighted_score", "reward integral", "higher")}


def table(folder: Path = RESULTS / "kspdg-headless") -> str:
    """The committed episodes: KSPDG's runner on agent serve beside agent run."""
    rows = ["| case | score (better) | KSPDG's runner on `agent serve` | `agent run` on `sim` | decisions / failures (runner, run) "
            "| latency p50 [s] (runner, run) | load (runner) | commit |",
            "|---|---|---|---|---|---|---|---|"]
    for path in sorted(folder.glob("*.json")):
        r = json.loads(path.read_text())
        game = r["scenario"].split("_")[0]
        key, label, better = SCORE[game]
        k, a = r["kspdg"], r["agent_run"]
        run_score = a[key] if key in a else a["info"][key]
        rows.append(f"| {r['kspdg_class']} | {label} ({better}) | {k['info'][key]:,.1f} | {run_score:,.1f} | "
                    f"{k['decisions']} / {k['failures']}, {a['decisions']} / {a['failures']} | "
                    f"{k['latency_p50_s']:.2f}, {a['latency_p50']:.2f} | {k['load_average'][0]:.1f}-{k['load_average'][1]:.1f} "
                    f"| {r['commit']} |")
    return "\n".join(rows)


TABLES: dict[str, Callable[[], str]] = {"kspdg-headless": table}
