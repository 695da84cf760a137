"""`agent record`: a person flies the pursuer from the terminal, recorded as a transcript as it goes.

The paper fine-tuned on human gameplay recorded every half second as discrete vessel-frame
thrusts; this is that keyboard agent. Keys toggle the RCS translation along the body axes (the
pursuer's nose keeps pointing at the evader): `w`/`s` forward/backward, `d`/`a` right/left,
`f`/`r` down/up; pressing an axis's key again turns it off, `space` coasts (all off), `q` or `Esc`
ends the flight. The world runs in real time (`speed` scales it); every `step` of mission time
the held keys are flown and written as a `decision` (source "human", action `ft`/`rt`/`dt`), flushed
at once, so Ctrl-C or a closed terminal keeps every step flown; the result record is written
however the flight ends. The start is drawn around the named scenario's orbits (as `agent demos`
draws them), so a recording is training data; `exact` flies the scenario's own orbits, an
evaluation case the dataset builder refuses.
"""
from __future__ import annotations

import os
import select
import sys
import time
from pathlib import Path
from typing import IO, Any

import numpy as np
from agent.decision import BODY, Command, OperatorDecision
from agent.games.pe1.features import observe
from agent.results import summarise
from agent.transcript import TranscriptWriter
from training.demos import draw_around
import sim

# key -> (body axis: 0 forward, 1 right, 2 down; direction)
KEYS = {"w": (0, 1.0), "s": (0, -1.0), "d": (1, 1.0), "a": (1, -1.0), "f": (2, 1.0), "r": (2, -1.0)}
QUIT = {"q", "Q", "\x1b", "\x04"}  # q, Esc, Ctrl-D
HELP = "keys: w/s forward/backward, d/a right/left, f/r down/up (again: off), space coast, q quit"
_WORDS = ({-1: "backward", 0: "none", 1: "forward"}, {-1: "left", 0: "none", 1: "right"}, {-1: "up", 0: "none", 1: "down"})


class Keys:
    """The thrust the person holds: one of -1, 0, +1 per body axis."""

    def __init__(self) -> None:
        self.body = np.zeros(3)

    def press(self, ch: str) -> bool:
        """Apply one key; False when it asks to stop."""
        if ch in QUIT:
            return False
        if ch == " ":
            self.body[:] = 0.0
        elif ch.lower() in KEYS:
            axis, sign = KEYS[ch.lower()]
            self.body[axis] = 0.0 if self.body[axis] == sign else sign
        return True

    def action(self) -> dict[str, str]:
        return {k: w[int(v)] for k, v, w in zip(("ft", "rt", "dt"), self.body, _WORDS)}

    def describe(self) -> str:
        words = [w for w in self.action().values() if w != "none"]
        return "+".join(words) if words else "coast"


def _readout(obs: np.ndarray, keys: Keys) -> str:
    f = observe(obs)
    return (f"t {f.time:6.1f} s | distance {f.relative.distance:8.1f} m | rel. speed {f.relative.speed:6.2f} m/s | "
            f"closest {float(f.closest.distance):7.1f} m in {f.t1:4.0f} s | propellant {f.propellant:6.1f} | "
            f"{keys.describe():<22}")


def record(scenario: str, out: str | Path, *, seed: int, exact: bool = False, step: float = 0.5, speed: float = 1.0,
           timeout: float | None = None, stdin: IO[str] | None = None, stdout: IO[str] | None = None) -> Any:
    """Fly one episode from the keyboard into `out` (a new transcript file); returns the result."""
    import termios
    import tty

    stdin, stdout = stdin or sys.stdin, stdout or sys.stdout
    if not stdin.isatty():
        raise ValueError("agent record reads keys from a terminal; run it in one (stdin is not a terminal)")
    if not (step > 0 and speed > 0):
        raise ValueError(f"--step {step} and --speed {speed} must be positive")
    env = sim.make(scenario, **({"episode_timeout": timeout} if timeout else {}))
    header: dict[str, Any] = {"type": "header", "scenario": sim.scenarios.lookup(scenario).name, "seed": seed,
                              "operator": {"operator": "human", "keys": HELP}, "interval": step, "burn": None,
                              "latency": "none", "on_failure": "coast", "purpose": "recording",
                              "roll_deg": getattr(env.unwrapped, "roll_deg", None)}
    if exact:
        obs, info = env.reset(seed=seed)
    else:
        start = draw_around(scenario, seed)
        p, e = start.states()
        obs, info = env.reset(seed=seed, options={"pursuer_state": p, "evader_state": e})
        header["start"] = {**start.header(), "latency_ms": 0.0}
    path = Path(out)
    writer = TranscriptWriter(path)
    writer.write(header)
    writer.write({"type": "step", "t": float(obs[0]), "obs": obs, "throttle": [0.0, 0.0, 0.0], "ref_frame": BODY})
    keys, decisions = Keys(), []
    fd = stdin.fileno()
    saved = termios.tcgetattr(fd)
    wall_start = time.perf_counter()
    done = captured = False
    try:
        tty.setcbreak(fd, termios.TCSANOW)  # keys arrive one by one, unechoed (typed-ahead kept); Ctrl-C interrupts
        stdout.write(HELP + "\n")
        stdout.flush()
        going = True
        while going and not done:
            deadline = time.perf_counter() + step / speed
            while going:
                left = deadline - time.perf_counter()
                if left <= 0:
                    break
                ready, _, _ = select.select([fd], [], [], left)
                if ready:
                    data = os.read(fd, 64).decode(errors="ignore")
                    going = bool(data) and all(keys.press(ch) for ch in data)
            if not going:
                break
            command = Command(tuple(float(x) for x in keys.body), BODY)
            decision = OperatorDecision(command=command, source="human", latency_s=0.0, action=keys.action())
            decisions.append(decision)
            writer.write({"type": "decision", "index": len(decisions), "t": float(obs[0]), "observation": obs,
                          "source": "human", "messages": [], "text": "", "action": decision.action,
                          "command": {"throttle": list(command.throttle), "ref_frame": BODY}, "error": None,
                          "latency_s": 0.0, "charged_s": 0.0, "prompt_tokens": 0, "cached_tokens": 0,
                          "completion_tokens": 0})
            obs, _, terminated, truncated, info = env.step(command.kspdg_action(step))
            writer.write({"type": "step", "t": float(obs[0]), "obs": obs, "throttle": list(command.throttle),
                          "ref_frame": BODY})
            done, captured = bool(terminated or truncated), bool(terminated)
            stdout.write("\r\x1b[2K" + _readout(obs, keys))
            stdout.flush()
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)
        result = summarise(scenario=header["scenario"], seed=seed, operator="human", info=info,
                           mission_time=float(obs[0]), captured=captured, decisions=decisions,
                           charged=[0.0] * len(decisions), wall_time=time.perf_counter() - wall_start,
                           extra={"interval": step, "complete": done, "speed": speed})
        writer.write({"type": "result", **result.to_dict()})
        writer.close()
        stdout.write("\n")
    return result
