"""From a study's results file to `report.md`, `results.csv` and the four comparison plots.

Pure functions of the stored records, so `agent compare --report DIR` regenerates everything
without flying an episode. Published figures appear in their own tables, marked as published
(measured in KSP, a different simulator), never averaged with ours.
"""
from __future__ import annotations

import csv
import json
import tomllib
from collections import defaultdict
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from comparison.reading import findings
from comparison.reading.cells import fmt as _fmt, job_mode, label as _label, name as _name, several_modes, several_profiles
from comparison.running.store import ResultStore
from backends.secrets import redact, secrets
from comparison.running.study import StudyError
from agent import games
from agent import transcript as tr
from comparison.reading.stats import mean_interval, wilson_interval
from agent.plots import steps_array

COLUMNS = [
    ("subject", "model / baseline"), ("strategy", "strategy"), ("mode", "mode"), ("episodes", "n"),
    ("best", "best [m]"), ("avg", "avg [m]"), ("ci", "avg 95% CI [m]"), ("std", "std [m]"),
    ("avg_continuous", "avg CA, continuous [m]"), ("captured", "captured (95% CI)"), ("speed", "speed at CA [m/s]"),
    ("fuel", "fuel [kg]"), ("score", "KSPDG score"), ("failure_rate", "failure rate"),
    ("decisions", "decisions/ep"), ("p50", "measured p50 [ms]"), ("p95", "measured p95 [ms]"),
    ("charged", "charged mean [ms]"), ("charged_p50", "charged p50 [ms]"),
    ("prompt_tokens", "prompt tok/dec"), ("completion_tokens", "completion tok/dec"),
    ("tokens_per_s", "tok/s"), ("peak_mb", "peak mem [MB]"), ("size_mb", "file [MB]"), ("params", "params"),
]


METRIC = "closest_approach"
METRICS = ("closest_approach", "closest_approach_continuous")


def metric_value(result: dict[str, Any], metric: str = METRIC) -> float:
    """The result's closest approach under `metric`. Records made before the simulator reported
    KSPDG's sampled figure have only `closest_approach`, which was the continuous minimum."""
    if metric not in METRICS:
        raise ValueError(f"unknown metric {metric!r}; choose from {', '.join(METRICS)}")
    if metric == "closest_approach_continuous" and metric not in result:
        return float(result["closest_approach"])
    return float(result[metric])


def metric_label(records: list[dict[str, Any]], metric: str = METRIC) -> str:
    """What the CA column means for these records, in words for the report."""
    sampled = any("closest_approach_continuous" in (r.get("result") or {}) for r in records)
    if metric == "closest_approach_continuous" or not sampled:
        return "the minimum over the continuous trajectory (`closest_approach_continuous`)"
    return "KSPDG's sampled figure (`closest_approach`: distances at the end of each step, as KSPDG's get_info takes them)"


def parameter_count(text: Any) -> float | None:
    """"135M" -> 1.35e8, "1.5B" -> 1.5e9; numbers pass through; unknown -> None."""
    if isinstance(text, (int, float)):
        return float(text)
    if not isinstance(text, str) or not text.strip():
        return None
    t = text.strip().upper()
    scale = {"K": 1e3, "M": 1e6, "B": 1e9, "T": 1e12}.get(t[-1])
    try:
        return float(t[:-1]) * scale if scale else float(t)
    except ValueError:
        return None


def _meta(rec: dict[str, Any]) -> dict[str, Any]:
    """Model file size and parameter count, from the model's models.toml entry."""
    name = rec["job"].get("model")
    if not name:
        return {"size_mb": None, "params": None}
    try:
        import backends

        entry = backends.get_entry(name)
    except Exception:  # a model outside models.toml (a bare path): sizes unknown
        return {"size_mb": None, "params": None}
    return {"size_mb": entry.size / 1e6 if entry.size else None, "params": parameter_count(entry.parameters)}


def _game_columns(scenario: str) -> list[tuple[str, str]]:
    """The report's columns for a scenario: pe1's, or the game's own in place of pe1's metrics."""

    game = games.for_scenario(scenario)
    if not game.report_columns:
        return COLUMNS
    pe1_metrics = {"best", "avg", "ci", "std", "avg_continuous", "captured", "speed", "fuel", "score"}
    return COLUMNS[:4] + list(game.report_columns) + [c for c in COLUMNS[4:] if c[0] not in pe1_metrics]


def aggregate(records: list[dict[str, Any]], metric: str = METRIC) -> dict[str, list[dict[str, Any]]]:
    """Rows per scenario: one per (model or baseline, strategy, mode, profile), over its episodes."""

    groups: dict[tuple[str, str, str, str, str], list[dict[str, Any]]] = defaultdict(list)
    for rec in records:
        job = rec["job"]
        strategy = job["strategy"] + (f"~{job['variant']}" if job.get("variant") else "")  # a --force cell: apart
        groups[(job["scenario"], job["subject"], strategy, job_mode(job), job["profile"]["name"])].append(rec)
    out: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for (scenario, subject, strategy, mode, profile), recs in sorted(groups.items()):
        ok = [r for r in recs if r["status"] == "ok"]
        row: dict[str, Any] = {"scenario": scenario, "subject": subject, "strategy": strategy, "mode": mode,
                               "profile": profile,
                               "episodes": len(ok), "status": "ok" if ok else recs[-1]["status"],
                               "error": None if ok else recs[-1].get("error")}
        row.update(_meta(ok[0] if ok else recs[-1]))
        row["remote"] = any(r.get("remote") for r in recs)
        if ok:
            ok = sorted(ok, key=lambda r: r["job"]["seed"])
            res = [r["result"] for r in ok]
            ca = np.array([metric_value(r, metric) for r in res])
            cont = np.array([metric_value(r, "closest_approach_continuous") for r in res])
            captures = sum(bool(r["captured"]) for r in res)
            _, ci_low, ci_high = mean_interval(ca)
            decisions = sum(r["decisions"] for r in res)
            asked = sum(r["decisions"] - r["fewshot_decisions"] for r in res)
            latency_total = sum(r["latency_mean"] * (r["decisions"] - r["fewshot_decisions"]) for r in res)
            new_tokens = sum(r["prompt_tokens"] - r["cached_tokens"] + r["completion_tokens"] for r in res)
            row.update(
                best=float(ca.min()), avg=float(ca.mean()), std=float(ca.std(ddof=1)) if len(ca) > 1 else 0.0,
                ci=(ci_low, ci_high), captured=(captures, len(res), *wilson_interval(captures, len(res))[1:]),
                values=[float(x) for x in ca], seeds=[r["job"]["seed"] for r in ok],
                charged=sum(r["charged_latency_total"] for r in res) / max(asked, 1) * 1000,
                charged_p50=(float(np.median([r["charged_latency_p50"] for r in res])) * 1000
                             if all(r.get("charged_latency_p50") is not None for r in res) else None),
                avg_continuous=float(cont.mean()),
                speed=float(np.mean([r["closest_approach_speed"] for r in res])),
                fuel=float(np.mean([r["pursuer_fuel_usage"] for r in res])),
                score=float(np.mean([r["weighted_score"] for r in res])),
                failure_rate=sum(r["failures"] for r in res) / asked if asked else 0.0,
                decisions=decisions / len(res),
                p50=float(np.median([r["latency_p50"] for r in res])) * 1000,
                p95=float(np.max([r["latency_p95"] for r in res])) * 1000,
                prompt_tokens=sum(r["prompt_tokens"] for r in res) / max(asked, 1),
                new_prompt_tokens=sum(r["prompt_tokens"] - r["cached_tokens"] for r in res) / max(asked, 1),
                asked=asked, failed=sum(r["failures"] for r in res),
                completion_tokens=sum(r["completion_tokens"] for r in res) / max(asked, 1),
                tokens_per_s=new_tokens / latency_total if latency_total > 0 and new_tokens else None,
                peak_mb=max(float(r.get("peak_memory_mb") or 0) for r in ok),
                latencies=[r["latency_p50"] for r in res],
            )
            game = games.for_scenario(scenario)
            if game.summarise is not None:  # the game's own metrics (KSPDG's keys) replace pe1's
                row.update(game.summarise(res))
            if row["remote"]:  # the server's memory is not this process's
                row["peak_mb"] = None
            if recs[0]["job"].get("policy"):  # no model: replies, tokens and rates do not apply
                for k in ("failure_rate", "prompt_tokens", "new_prompt_tokens", "completion_tokens", "tokens_per_s"):
                    row[k] = None
        out[scenario].append(row)
    return dict(out)


def published_rows() -> list[dict[str, Any]]:
    """The paper's and SpaceGym's published figures (see agent/data/published.toml)."""
    data = tomllib.loads(resources.files("agent").joinpath("data/published.toml").read_text())
    return data["row"]


def _table(rows: list[dict[str, Any]], columns: list[tuple[str, str]] = COLUMNS, show_profile: bool = False) -> list[str]:
    lines = ["| " + " | ".join(h for _, h in columns) + " |", "|" + "---|" * len(columns)]
    for row in rows:
        name = (redact(_name(row["subject"])) + (f" [{row['profile']}]" if show_profile else "")
                + (" (remote)" if row.get("remote") else ""))
        if row["status"] != "ok":
            why = (row.get("error") or "").split(" (it loads")[0] if row["status"] == "out_of_memory" else (row.get("error") or "")[:80]
            cells = [name, row["strategy"], row["mode"], "0", f"**{row['status'].replace('_', ' ')}**: {why}"]
            cells += ["-"] * (len(columns) - len(cells) - 2) + [_fmt(row.get("size_mb"), "size_mb"), _fmt(row.get("params"), "params")]
        else:
            cells = [name] + [_fmt(row.get(k), k) for k, _ in columns[1:]]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _published_table(scenario: str | None) -> list[str]:
    lines = []
    for row in published_rows():
        if scenario is not None:
            pair = row.get("scenarios", {}).get(scenario)
            if not pair:
                continue
            best, avg = pair
        else:
            if "scenarios" in row:
                continue
            best, avg = row.get("best"), row.get("avg")
        fr = row.get("failure_rate")
        lat = row.get("latency_ms")
        lines.append(f"| {row['method']} | {row['source']} | {_fmt(best, 'best')} | {_fmt(avg, 'avg')} | "
                     f"{_fmt(fr, 'failure_rate') if fr is not None else '-'} | {_fmt(lat, 'p50') if lat else '-'} |")
    if not lines:
        return []
    return (["", "Published, not ours (measured in KSP with GPT-3.5 or by SpaceGym, KSPDG's sampled closest "
             "approach; a different simulator):", "",
             "| method | source | best [m] | avg [m] | failure rate | mean latency [ms] |", "|---|---|---|---|---|---|"]
            + lines)


def write_report(out_dir: str | Path, title: str | None = None, metric: str = METRIC) -> Path:
    """Write report.md, results.csv and plots/ from the results file in `out_dir`."""
    out = Path(out_dir)
    if not (out / "results.jsonl").is_file():
        raise StudyError(f"{out}: no results.jsonl here; give the folder a study wrote (`agent compare STUDY --out {out}`)")
    records = list(ResultStore(out / "results.jsonl").records().values())
    if not records:
        raise StudyError(f"{out}/results.jsonl holds no episodes; run `agent compare STUDY --out {out}` first")
    _write_csv(records, out / "results.csv")
    tables = aggregate(records, metric)
    plots = write_plots(records, tables, out / "plots", ylabel=_primary_label(tables))
    env = records[-1].get("environment", {})
    study = title or records[-1].get("study", out.name)
    profiles = {r["job"]["profile"]["name"]: r["job"]["profile"] for r in records}

    def describe(p: dict[str, Any]) -> str:
        return (f"profile `{p['name']}` ({p['threads'] or 'all'} thread(s) per model, memory cap "
                f"{str(p['memory_gib']) + ' GiB' if p['memory_gib'] else 'none'}, context {p['n_ctx']}, "
                f"latency {p['latency']})")

    lines = [f"# Study: {study}", "",
             f"{len(records)} episodes; " + "; ".join(describe(p) for p in profiles.values()) + ". "
             f"Measured on {env.get('cpu', '?')}, {env.get('cores', '?')} cores, {env.get('date', '?')}.", "",
             f"Closest approach (CA) in metres: {metric_label(records, metric)}, at the end of every step the "
             f"loop flew ({_durations(records)}); \"continuous\" is the minimum over the whole trajectory, "
             "between steps too. avg with its bootstrap 95% interval over seeds; captured = episodes ending "
             "within 5 m, with the Wilson 95% interval; measured p50/p95 = wall time per model decision "
             "(median of the episodes' medians, worst p95); charged = mission time charged per model decision "
             "(mean, and median of the episodes' medians); failure rate = replies without a valid "
             "action over model decisions; tok/s = new prompt plus completion tokens per second of model time.", ""]
    lines += machine_lines(records)
    if any(not s.startswith("pe1") for s in tables):  # the other games' columns are KSPDG's own figures
        lines += ["lbg1 and sb1 columns are KSPDG's metrics as its get_info samples them (at reset and at "
                  "every step's end): closest approaches, captures and score; sb1's score is the reward "
                  "integral, higher is better.", ""]
    # the summary, intervals and tests are over pe1's closest approach; the other games' tables
    # carry their own KSPDG metrics (agent.games), averaged per cell
    pe1 = {s: rows for s, rows in tables.items() if s.startswith("pe1")}
    lines += findings.summary_section(pe1)
    for scenario, rows in tables.items():
        lines += ([f"## {scenario.upper()}", ""] + _table(rows, _game_columns(scenario), several_profiles(tables))
                  + _published_table(scenario) + [""])
    lines += findings.paper_section(pe1) + findings.grammar_section(pe1)
    lines += findings.comparison_section(pe1) + findings.power_section(pe1) + findings.cost_model_section(records, out)
    lines += ["## Published results quoted for PE1 I3 (evader not stated)"] + _published_table(None)[1:] + [""]
    lines += ["## Plots", ""] + [f"![{p.stem}](plots/{p.name})" for p in plots] + [""]
    pk = env.get("packages", {})
    lines += ["## Environment", "", ", ".join(f"{k} {v}" for k, v in pk.items() if v), "",
              f"Simulator revision {env.get('simulator_revision', '1 (before the measured roll and the sampled metric)')}, "
              f"commit {env.get('commit') or 'not recorded'}.", ""]
    path = out / "report.md"
    path.write_text(redact("\n".join(lines)))
    return path


def _durations(records: list[dict[str, Any]]) -> str:
    """The action durations the study's episodes were flown with, in words."""
    found = sorted({(r.get("result") or {}).get("info", {}).get("action_duration") for r in records} - {None})
    if not found:
        return "records from before the sampled metric: KSPDG columns unknown"
    return " / ".join(f"{d:g} s" for d in found) + " steps"
def machine_lines(records: list[dict[str, Any]]) -> list[str]:
    """Where the episodes ran and how loaded the machines were: latencies are measured wall time."""
    lines = []
    hosts: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in records:
        if r.get("load_average") is not None:
            hosts[(r.get("environment") or {}).get("host") or "this machine"].append(r)
    for host, recs in sorted(hosts.items()):
        load = np.array([r["load_average"] for r in recs])
        cores = (recs[-1].get("environment") or {}).get("cores", "?")
        lines.append(f"Machine load on {host} ({cores} cores) during the study, 1-minute load average as each of "
                     f"its {len(recs)} episodes ended: median {np.median(load):.2f}, range {load.min():.2f}-{load.max():.2f}.")
    shared = sum(r.get("dedicated_cores") is False for r in records)
    if shared:
        lines.append(f"{shared} episode(s) ran on cores another worker also held (no free core was left): "
                     "their latencies were measured on shared cores.")
    if any(r.get("remote") for r in records):
        lines.append("Models marked (remote) are served by another process (an OpenAI-compatible server): their "
                     "latency is charged as measured, the profile's threads and memory cap do not apply to them.")
    return lines + [""] if lines else []


def _flat(rec: dict[str, Any]) -> dict[str, Any]:
    job, res = rec["job"], rec.get("result") or {}
    row = {"key": rec["key"], "status": rec["status"], "error": rec.get("error"), "scenario": job["scenario"],
           "seed": job["seed"], "subject": job["subject"], "model": job.get("model"), "backend": job.get("backend"),
           "policy": job.get("policy"), "strategy": job["strategy"], "profile": job["profile"]["name"],
           "threads": job["profile"]["threads"], "memory_gib": job["profile"]["memory_gib"],
           "peak_memory_mb": rec.get("peak_memory_mb"), "sha256": (rec.get("operator") or {}).get("sha256"),
           "remote": bool(rec.get("remote")), "host": (rec.get("environment") or {}).get("host"),
           "load_average": rec.get("load_average"),
           "finished_at": rec.get("finished_at")}
    for k, v in res.items():
        if not isinstance(v, (dict, list)):
            row[k] = v
    row["failure_reasons"] = json.dumps(res.get("failure_reasons", {}))
    return row


def _write_csv(records: list[dict[str, Any]], path: Path) -> None:
    keys = secrets()
    rows = [{k: redact(v, keys) if isinstance(v, str) else v for k, v in _flat(r).items()} for r in records]
    fields: list[str] = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)


def pareto(points: list[tuple[float, float]]) -> list[int]:
    """Indices of points no other point beats on both axes (lower is better on both)."""
    keep = []
    for i, (x, y) in enumerate(points):
        if not any((x2 <= x and y2 <= y) and (x2 < x or y2 < y) for j, (x2, y2) in enumerate(points) if j != i):
            keep.append(i)
    return sorted(keep, key=lambda i: points[i][0])


def _save(fig: Any, ax: Any, path: Path, plt: Any) -> Path:
    """Legend (when something is labelled), layout, PNG, close."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _primary_label(tables: dict[str, list[dict[str, Any]]]) -> str:
    """The plots' y axis: what each row's `avg` is (pe1: closest approach; other games say)."""

    labels = {games.for_scenario(s).primary[1] for s in tables}
    return labels.pop() if len(labels) == 1 else "average of each game's primary metric (lower is better)"


def write_plots(records: list[dict[str, Any]], tables: dict[str, list[dict[str, Any]]], folder: Path,
                ylabel: str = "average closest approach [m]") -> list[Path]:
    """The four comparison figures (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    by_subject: dict[str, list[dict[str, Any]]] = defaultdict(list)
    show, modes = several_profiles(tables), several_modes(tables)
    for rows in tables.values():
        for row in rows:
            if row["status"] == "ok":
                key = (row["subject"], row["strategy"], row["mode"], row["profile"])
                by_subject[_label(key, show, modes)].append(row)
    names = sorted(by_subject)
    avg_ca = [float(np.mean([r["avg"] for r in by_subject[n]])) for n in names]
    p50 = [max(float(np.median([r["p50"] for r in by_subject[n]])), 0.01) for n in names]
    paths = []

    fig, ax = plt.subplots(figsize=(7, 5))
    ax.scatter(p50, avg_ca)
    for n, x, y in zip(names, p50, avg_ca):
        ax.annotate(n, (x, y), fontsize=7)
    front = pareto(list(zip(p50, avg_ca)))
    ax.plot([p50[i] for i in front], [avg_ca[i] for i in front], "--", color="tab:red", label="Pareto front")
    ax.set_xscale("log")
    ax.set_xlabel("decision latency p50 [ms]")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    paths.append(_save(fig, ax, folder / "closest_vs_latency.png", plt))

    fig, ax = plt.subplots(figsize=(7, 5))
    for n in names:
        row = by_subject[n][0]
        if row.get("params"):
            ax.scatter([row["params"] / 1e6], [np.mean([r["avg"] for r in by_subject[n]])], label=n)
    ax.set_xscale("log")
    ax.set_xlabel("model parameters [millions]")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    paths.append(_save(fig, ax, folder / "closest_vs_size.png", plt))

    paths.append(_distance_plot(records, folder, plt))

    fig, ax = plt.subplots(figsize=(7, 5))
    for n in names:
        lat = [x * 1000 for r in by_subject[n] for x in r.get("latencies", [])]
        if lat and max(lat) > 1:
            ax.hist(lat, bins=20, alpha=0.5, label=n)
    ax.set_xlabel("episode p50 decision latency [ms]")
    ax.set_ylabel("episodes")
    paths.append(_save(fig, ax, folder / "latency_hist.png", plt))
    return paths


def _series(rec: dict[str, Any], root: Path) -> tuple[Any, Any] | None:
    """(time, distance) of an episode: from its record, else from its transcript if still there."""
    if rec.get("series"):
        return rec["series"]["t"], rec["series"]["distance"]
    path = root / rec.get("transcript", "")
    if not rec.get("transcript") or not path.exists():
        return None

    obs = steps_array(tr.read(path))
    target = games.for_scenario(rec.get("job", {}).get("scenario")).target(obs)[0]
    return obs[:, 0], np.linalg.norm(target - obs[:, 3:6], axis=1)


def _distance_plot(records: list[dict[str, Any]], folder: Path, plt: Any) -> Path:
    """Distance over time, one line per model or baseline, for the first scenario and seed run."""
    ok = [r for r in records if r["status"] == "ok"]
    several_profiles = len({r["job"]["profile"]["name"] for r in ok}) > 1
    several_modes = len({job_mode(r["job"]) for r in ok} - {"-"}) > 1
    fig, ax = plt.subplots(figsize=(8, 5))
    if ok:
        scenario, seed = ok[0]["job"]["scenario"], min(r["job"]["seed"] for r in ok)
        for r in ok:
            if r["job"]["scenario"] != scenario or r["job"]["seed"] != seed:
                continue
            series = _series(r, folder.parent)
            if series is not None:
                job = r["job"]
                ax.plot(*series, label=_label((job["subject"], job["strategy"], job_mode(job), job["profile"]["name"]),
                                              several_profiles, several_modes))
        ax.set_title(f"{scenario}, seed {seed}")
    ax.set_yscale("log")
    ax.set_xlabel("mission time [s]")
    ax.set_ylabel("distance [m]")
    ax.grid(alpha=0.3)
    return _save(fig, ax, folder / "distance_over_time.png", plt)
