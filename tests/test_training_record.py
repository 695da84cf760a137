"""`agent record` through a real pseudo-terminal: scripted keys fly the pursuer, every step is recorded."""
import json
import os
import pty
import select
import signal
import sys
import time
from pathlib import Path

import pytest

from agent import transcript as tr
from training.dataset import build

AGENT = str(Path(sys.executable).with_name("agent"))


def _fly(args, script, timeout=60.0):
    """Run `agent record ARGS` on a new pty; once it shows its keys, send (delay_s, bytes) pairs;
    return (exit code, everything it printed)."""
    pid, fd = pty.fork()
    if pid == 0:  # the child: the pty is its controlling terminal, as in a person's shell
        # and Ctrl-C interrupts, as there, even when the suite itself was started in the background
        # (a non-interactive shell starts background jobs with SIGINT ignored, which exec inherits)
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        os.execv(AGENT, [AGENT, "record", *args])
    out, t0, pending, ready_at = b"", time.monotonic(), list(script), None
    while True:
        if ready_at is None and b"keys:" in out:
            ready_at = time.monotonic()
        if pending and ready_at is not None and time.monotonic() - ready_at >= pending[0][0]:
            os.write(fd, pending.pop(0)[1])
        ready, _, _ = select.select([fd], [], [], 0.02)
        if ready:
            try:
                chunk = os.read(fd, 4096)
            except OSError:  # the child closed the terminal
                break
            if not chunk:
                break
            out += chunk
        if time.monotonic() - t0 > timeout:
            os.kill(pid, signal.SIGKILL)
            pytest.fail(f"agent record did not finish: {out.decode(errors='replace')[-2000:]}")
    _, status = os.waitpid(pid, 0)
    os.close(fd)
    return os.waitstatus_to_exitcode(status), out.decode(errors="replace")


def _records(folder):
    (path,) = list(Path(folder).glob("recording_*.jsonl"))
    return path, list(tr.read(path))


def test_scripted_keys_fly_and_are_recorded_as_the_paper_keyboard_agent(tmp_path):
    # 0.5 s steps at 5x: one step every 0.1 s of wall time; the episode times out at 20 s (40 steps)
    script = [(0.3, b"w"), (0.8, b"d"), (1.3, b" "), (1.6, b"r")]
    code, out = _fly(["--scenario", "pe1_e3_i3", "--out", str(tmp_path), "--seed", "1000123", "--speed", "5",
                      "--timeout", "20"], script)
    assert code == 0, out
    assert "distance" in out and "closest" in out and "propellant" in out and "forward+right" in out
    path, records = _records(tmp_path)
    header, result = records[0], records[-1]
    assert header["start"]["randomised"] and header["seed"] == 1000123 and header["purpose"] == "recording"
    assert result["type"] == "result" and result["mission_time"] == pytest.approx(20.0)
    decisions = [r for r in records if r["type"] == "decision"]
    assert len(decisions) == 40 and all(r["source"] == "human" for r in decisions)
    seen = [tuple(r["action"].values()) for r in decisions]
    order = []
    for a in seen:
        if not order or order[-1] != a:
            order.append(a)
    assert order == [("none", "none", "none"), ("forward", "none", "none"), ("forward", "right", "none"),
                     ("none", "none", "none"), ("none", "none", "up")]
    assert decisions[-1]["command"] == {"throttle": [0.0, 0.0, -1.0], "ref_frame": 0}
    assert records[-2]["obs"][2] < 1200.0  # propellant was burnt
    # a recording is training data: the dataset builder takes it, in either reply format
    m = build([path], tmp_path / "data", format_name="perform_action", validation=0.0)
    rows = [json.loads(x) for x in (tmp_path / "data" / "train.jsonl").read_text().splitlines()]
    assert m["examples"]["train"] == len(rows) and rows[-1]["messages"][2]["content"] == \
        '{"ft": "none", "rt": "none", "dt": "up"}'


def test_ctrl_c_keeps_every_step_flown_and_the_result(tmp_path):
    code, out = _fly(["--scenario", "pe1_e1_i3", "--out", str(tmp_path), "--seed", "1000124", "--speed", "10"],
                     [(0.5, b"w"), (2.5, b"\x03")])  # late enough for a loaded machine to be in raw mode
    assert code == 130, out
    path, records = _records(tmp_path)
    assert records[-1]["type"] == "result" and records[-1]["info"]["complete"] is False
    decisions = [r for r in records if r["type"] == "decision"]
    steps = [r for r in records if r["type"] == "step"]
    assert 5 <= len(decisions) == len(steps) - 1 and records[-1]["decisions"] == len(decisions)
    assert decisions[-1]["action"]["ft"] == "forward"
