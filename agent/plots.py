"""The two figures of a run, from its transcript's step records (paper Fig. 3 style).

`distance.png`: distance and relative speed over mission time. `trajectory.png`: both vessels'
paths in the inertial frame, and the pursuer's path as seen from the evader, where the approach
is visible at all (in the inertial frame the two 500 km arcs lie on top of each other).
"""
from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from agent.games.base import evader
from sim import observation as ob


def steps_array(records: Iterable[dict[str, Any]]) -> np.ndarray:
    """The (n, 15) observations of a transcript's `step` records, in time order."""
    rows = [r["obs"] for r in records if r.get("type") == "step"]
    if not rows:
        raise ValueError("the transcript has no step records to plot")
    return np.asarray(rows, dtype=float)


def _flat_z(ax, xyz: np.ndarray) -> None:
    """Keep a near-planar path looking planar: z spans at least a tenth of the x-y extent."""
    span = max(float(np.ptp(xyz[:, 0])), float(np.ptp(xyz[:, 1])), 1e-9)
    mid = float(np.mean([xyz[:, 2].min(), xyz[:, 2].max()]))
    half = max(float(np.ptp(xyz[:, 2])) / 2, span / 20)
    ax.set_zlim(mid - half, mid + half)


def plot_run(obs: np.ndarray, out_dir: str | Path, title: str = "",
             target: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None) -> list[Path]:
    """Write distance.png and trajectory.png for one episode; returns their paths. `target`: the
    game's (`Game.target`: the position and velocity distances are to), pe1's evader by default."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = obs[:, ob.TIME]
    target_pos, target_vel = (target or evader)(obs)
    rel = target_pos - obs[:, ob.PURSUER_POS]
    vrel = target_vel - obs[:, ob.PURSUER_VEL]
    dist = np.linalg.norm(rel, axis=1)
    speed = np.linalg.norm(vrel, axis=1)

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    a1.plot(t, dist, color="tab:blue")
    for i, label in enumerate("xyz"):
        a1.plot(t, -rel[:, i], lw=0.8, alpha=0.7, label=f"relative {label} (pursuer - evader)")
    a1.set_ylabel("distance / relative position [m]")
    a1.legend(fontsize=7)
    a1.grid(alpha=0.3)
    a2.plot(t, speed, color="tab:red")
    a2.set_ylabel("relative speed [m/s]")
    a2.set_xlabel("mission time [s]")
    a2.grid(alpha=0.3)
    fig.suptitle(title or "distance and relative speed")
    fig.tight_layout()
    p1 = out / "distance.png"
    fig.savefig(p1, dpi=110)
    plt.close(fig)

    fig = plt.figure(figsize=(11, 5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    for path, name in ((obs[:, ob.PURSUER_POS], "pursuer"), (target_pos, "evader")):
        p = path / 1000.0
        ax.plot(p[:, 0], p[:, 1], p[:, 2], label=name)
    _flat_z(ax, np.vstack([obs[:, ob.PURSUER_POS], target_pos]) / 1000.0)
    ax.set_xlabel("x [km]")
    ax.set_ylabel("y [km]")
    ax.set_zlabel("z [km]")
    ax.set_title("inertial frame")
    ax.legend()
    ax2 = fig.add_subplot(1, 2, 2, projection="3d")
    ax2.plot(-rel[:, 0], -rel[:, 1], -rel[:, 2], color="tab:blue", label="pursuer")
    ax2.scatter([0], [0], [0], color="tab:orange", label="evader")
    _flat_z(ax2, np.vstack([-rel, np.zeros((1, 3))]))
    ax2.set_xlabel("x [m]")
    ax2.set_ylabel("y [m]")
    ax2.set_zlabel("z [m]")
    ax2.set_title("relative to the evader")
    ax2.legend()
    fig.suptitle(title or "trajectories")
    fig.tight_layout()
    p2 = out / "trajectory.png"
    fig.savefig(p2, dpi=110)
    plt.close(fig)
    return [p1, p2]
