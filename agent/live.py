"""The live status line of `agent run` and the end-of-run metrics table (rich)."""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from rich.console import Console
from rich.table import Table
from rich.text import Text

from sim import observation as ob
from agent import games
import sys


def status_line(update: dict[str, Any]) -> Text:
    """Mission time, the game's distances, propellant, last throttle and last latency."""

    o = update["obs"]
    cmd = update["command"]
    frame = "body" if cmd.ref_frame == 0 else "inertial"
    throttle = "(" + ", ".join(f"{x:+.2f}" for x in cmd.throttle) + f") {frame}"
    lat = update.get("latency")
    lat_text = "-" if lat is None else f"{lat * 1000:.0f} ms"
    return Text(
        f"t {o[ob.TIME]:6.1f} s | {games.for_observation(o).status(o)} | propellant "
        f"{o[ob.PROPELLANT]:7.1f} | throttle {throttle} | latency {lat_text} | decisions "
        f"{update['decisions']} ({update['failures']} failed)")


def results_table(results: Sequence[Any], title: str = "episode metrics") -> Table:
    """One row per episode with KSPDG's metrics (the game's own) and the operator's costs. pe1's
    "KSPDG" columns are sampled at the end of every step, as KSPDG's get_info samples them;
    "continuous" is the true minimum."""

    table = Table(title=title)
    game = games.for_scenario(results[0].scenario if results else None)
    if game.table:
        for col in ("scenario", "seed", *(h for h, _ in game.table), "decisions", "failed", "p50 latency [ms]",
                    "tokens in/out"):
            table.add_column(col, justify="right")
        for r in results:
            table.add_row(r.scenario, str(r.seed), *(cell(r) for _, cell in game.table), str(r.decisions),
                          f"{r.failures} ({r.failure_rate:.0%})", f"{r.latency_p50 * 1000:.0f}",
                          f"{r.prompt_tokens}/{r.completion_tokens}")
        return table
    for col in ("scenario", "seed", "closest, KSPDG [m]", "at [s]", "speed [m/s]", "closest, continuous [m]",
                "fuel [kg]", "score", "decisions", "failed", "p50 latency [ms]", "tokens in/out"):
        table.add_column(col, justify="right")
    for r in results:
        table.add_row(
            r.scenario, str(r.seed), f"{r.closest_approach:.1f}", f"{r.closest_approach_time:.1f}",
            f"{r.closest_approach_speed:.2f}", f"{r.closest_approach_continuous:.1f}",
            f"{r.pursuer_fuel_usage:.1f}", f"{r.weighted_score:.1f}",
            str(r.decisions), f"{r.failures} ({r.failure_rate:.0%})", f"{r.latency_p50 * 1000:.0f}",
            f"{r.prompt_tokens}/{r.completion_tokens}")
    return table


def console(quiet: bool = False) -> Console:
    """Where the CLI writes. Piped output (make demo, CI logs) gets a wide table, not 80 columns."""

    return Console(stderr=False, quiet=quiet, width=None if sys.stdout.isatty() else 160)
