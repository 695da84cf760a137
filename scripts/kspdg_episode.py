"""One full KSPDG episode, headless: KSPDG's own environment class and `AgentEnvRunner`, unchanged,
on `agent serve`, with our `LLMOperatorAgent` (the default model) as the challenge agent; beside it
the same case flown by `agent run` on the simulator (measured latency, as the game charges it).

    .venv/bin/python scripts/kspdg_episode.py [--scenario pe1_e3_i3] [--threads 1] [--out results/kspdg-headless]
    .venv/bin/python scripts/kspdg_episode.py --table      # the README's table, from the committed records

Writes `<out>/<scenario>.json` (KSPDG's own `get_info` at the end, our decisions and failures, the
`agent run` figures, the commit and simulator revision) and `<out>/<scenario>_decisions.jsonl`.
It takes the episode's 240 s of wall time plus set-up; KSPDG connects to kRPC's default ports, so
nothing else may hold 50000/50001. The server runs as its own process (`agent serve`), as the game
does: in the agent's process its threads would take the agent's interpreter lock whenever KSPDG's
polling threads call. Run it from a clean tree: the record names the commit.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _floats(d: dict) -> dict:
    return {k: (float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v) for k, v in d.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--table", action="store_true", help="print the README's table from the records in --out")
    ap.add_argument("--scenario", default="pe1_e3_i3")
    ap.add_argument("--threads", type=int, default=1, help="CPU threads of the model (default 1, on-board)")
    ap.add_argument("--out", default=str(ROOT / "results" / "kspdg-headless"))
    args = ap.parse_args(argv)
    if args.table:
        from tables.headless import table  # scripts/ is on the path of a script run from it

        print(table(Path(args.out)))
        return 0

    import kspdg
    import krpc
    from kspdg.agent_api.runner import AgentEnvRunner

    import sim
    from agent.build import build_operator, default_model
    from agent.environment import commit
    from agent.kspdg import LLMOperatorAgent
    from agent.loop import run_episode

    model = default_model(sim.game_of(args.scenario))
    env_cls = getattr(kspdg, sim.games.normalise(args.scenario).upper() + "_V1")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    agent = LLMOperatorAgent(model=model, scenario=args.scenario, threads=args.threads)
    warm, _ = sim.make(args.scenario).reset(seed=0)
    agent.operator.decide(warm)  # loading the model is not part of the flight
    agent.operator.reset()
    load_before = os.getloadavg()[0]
    server = subprocess.Popen([str(Path(sys.executable).with_name("agent")), "serve"], stdout=subprocess.PIPE, text=True)
    try:
        ready = server.stdout.readline()
        if "ready" not in ready:
            raise SystemExit(f"agent serve did not start: {ready!r}")
        start = time.monotonic()
        result = AgentEnvRunner(agent=agent, env_cls=env_cls, env_kwargs=None, runner_timeout=None).run()
        wall = time.monotonic() - start
        with krpc.connect(name="kspdg_episode") as conn:
            rpcs = conn.krpc.get_status().rpcs_executed
    finally:
        server.terminate()
        server.wait(30)
    load_after = os.getloadavg()[0]
    info = _floats(dict(result["agent_env_results"]))
    decisions = agent.decisions
    with (out / f"{args.scenario}_decisions.jsonl").open("w") as f:
        for d in decisions:
            f.write(json.dumps({"source": d.source, "latency_s": round(d.latency_s, 4), "text": d.text,
                                "command": None if d.command is None else list(d.command.throttle),
                                "error": d.error}) + "\n")
    lat = [d.latency_s for d in decisions]

    op = build_operator(model=model, scenario=args.scenario, threads=args.threads)
    sim_result = run_episode(sim.make(args.scenario), op, seed=0, latency="measured")
    record = {
        "what": "KSPDG's own env class and AgentEnvRunner on agent serve, LLMOperatorAgent; beside it agent run on sim",
        "scenario": args.scenario, "kspdg_class": env_cls.__name__, "model": model, "threads": args.threads,
        "commit": commit(ROOT), "simulator_revision": sim.SIMULATOR_REVISION,
        "kspdg_version": kspdg.__version__, "krpc_version": krpc.__version__, "python": platform.python_version(),
        "kspdg": {"info": info, "wall_s": round(wall, 2), "rpcs": rpcs, "decisions": len(decisions),
                  "load_average": [round(load_before, 2), round(load_after, 2)],
                  "failures": sum(d.command is None for d in decisions),
                  "latency_p50_s": round(statistics.median(lat), 4) if lat else None,
                  "latency_max_s": round(max(lat), 4) if lat else None},
        "agent_run": {"seed": 0, "latency": "measured", "load_average": round(os.getloadavg()[0], 2),
                      **{k: v for k, v in dataclasses.asdict(sim_result).items()
                         if isinstance(v, (int, float, str, bool)) or k in ("info", "metrics")}},
    }
    text = json.dumps(record, indent=2, default=lambda o: o.item() if hasattr(o, "item") else str(o))
    (out / f"{args.scenario}.json").write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
