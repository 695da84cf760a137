"""From a study's results file to `report.md`, `results.csv` and the four comparison plots.

Pure functions of the stored records, so `agent compare --report DIR` regenerates everything
without flying an episode. Published figures appear in their own tables, marked as published
(measured in KSP, a different simulator), never averaged with ours.
"""
from __future__ import annotations

import csv
import json
import math
import tomllib
from collections import defaultdict
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from agent.compare.store import ResultStore

COLUMNS = [
    ("subject", "model / baseline"), ("strategy", "strategy"), ("mode", "mode"), ("episodes", "n"),
    ("best", "best [m]"), ("avg", "avg [m]"), ("ci", "avg 95% CI [m]"), ("std", "std [m]"),
    ("captured", "captured (95% CI)"), ("speed", "speed at CA [m/s]"),
    ("fuel", "fuel [kg]"), ("score", "KSPDG score"), ("failure_rate", "failure rate"),
    ("decisions", "decisions/ep"), ("p50", "latency p50 [ms]"), ("p95", "latency p95 [ms]"),
    ("charged", "charged/dec [ms]"),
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


def _fmt(v: Any, key: str) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if key == "ci":
        return f"{v[0]:.1f}-{v[1]:.1f}"
    if key == "captured":
        k, n, lo, hi = v
        return f"{k}/{n} ({lo:.0%}-{hi:.0%})"
    if key == "failure_rate":
        return f"{v:.1%}"
    if key == "params":
        return f"{v / 1e6:.0f}M" if isinstance(v, (int, float)) and v else "-"
    if isinstance(v, float):
        return f"{v:.1f}" if abs(v) >= 10 or key in ("p50", "p95", "charged", "peak_mb", "size_mb") else f"{v:.2f}"
    return str(v)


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


def job_mode(job: dict[str, Any]) -> str:
    """A model's reply mode (records made before modes were an axis have it in `run`); baselines: -."""
    if job.get("policy"):
        return "-"
    return job.get("mode") or (job.get("run") or {}).get("mode", "constrained")


def aggregate(records: list[dict[str, Any]], metric: str = METRIC) -> dict[str, list[dict[str, Any]]]:
    """Rows per scenario: one per (model or baseline, strategy), over its episodes."""
    from agent.compare.stats import mean_interval, wilson_interval

    groups: dict[tuple[str, str, str, str, str], list[dict[str, Any]]] = defaultdict(list)
    for rec in records:
        job = rec["job"]
        groups[(job["scenario"], job["subject"], job["strategy"], job_mode(job), job["profile"]["name"])].append(rec)
    out: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for (scenario, subject, strategy, mode, profile), recs in sorted(groups.items()):
        ok = [r for r in recs if r["status"] == "ok"]
        row: dict[str, Any] = {"scenario": scenario, "subject": subject, "strategy": strategy, "mode": mode,
                               "profile": profile,
                               "episodes": len(ok), "status": "ok" if ok else recs[-1]["status"],
                               "error": None if ok else recs[-1].get("error")}
        row.update(_meta(ok[0] if ok else recs[-1]))
        if ok:
            ok = sorted(ok, key=lambda r: r["job"]["seed"])
            res = [r["result"] for r in ok]
            ca = np.array([metric_value(r, metric) for r in res])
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
                speed=float(np.mean([r["closest_approach_speed"] for r in res])),
                fuel=float(np.mean([r["pursuer_fuel_usage"] for r in res])),
                score=float(np.mean([r["weighted_score"] for r in res])),
                failure_rate=sum(r["failures"] for r in res) / asked if asked else 0.0,
                decisions=decisions / len(res),
                p50=float(np.median([r["latency_p50"] for r in res])) * 1000,
                p95=float(np.max([r["latency_p95"] for r in res])) * 1000,
                prompt_tokens=sum(r["prompt_tokens"] for r in res) / max(asked, 1),
                new_prompt_tokens=sum(r["prompt_tokens"] - r["cached_tokens"] for r in res) / max(asked, 1),
                completion_tokens=sum(r["completion_tokens"] for r in res) / max(asked, 1),
                tokens_per_s=new_tokens / latency_total if latency_total > 0 and new_tokens else None,
                peak_mb=max(float(r.get("peak_memory_mb") or 0) for r in ok),
                latencies=[r["latency_p50"] for r in res],
            )
            if recs[0]["job"].get("policy"):  # no model: replies, tokens and rates do not apply
                for k in ("failure_rate", "prompt_tokens", "new_prompt_tokens", "completion_tokens", "tokens_per_s"):
                    row[k] = None
        out[scenario].append(row)
    return dict(out)


def published_rows() -> list[dict[str, Any]]:
    """The paper's and SpaceGym's published figures (see agent/data/published.toml)."""
    data = tomllib.loads(resources.files("agent").joinpath("data/published.toml").read_text())
    return data["row"]


def _name(subject: str) -> str:
    """`smollm2-135m@default` -> `smollm2-135m` (the backend is named only when it was chosen)."""
    return subject.removesuffix("@default")


def _table(rows: list[dict[str, Any]], show_profile: bool = False) -> list[str]:
    lines = ["| " + " | ".join(h for _, h in COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for row in rows:
        name = _name(row["subject"]) + (f" [{row['profile']}]" if show_profile else "")
        if row["status"] != "ok":
            why = (row.get("error") or "").split(" (it loads")[0] if row["status"] == "out_of_memory" else (row.get("error") or "")[:80]
            cells = [name, row["strategy"], row["mode"], "0", f"**{row['status'].replace('_', ' ')}**: {why}"]
            cells += ["-"] * (len(COLUMNS) - len(cells) - 2) + [_fmt(row.get("size_mb"), "size_mb"), _fmt(row.get("params"), "params")]
        else:
            cells = [name] + [_fmt(row.get(k), k) for k, _ in COLUMNS[1:]]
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
    return (["", "Published, not ours (measured in KSP with GPT-3.5 or by SpaceGym; a different simulator):", "",
             "| method | source | best [m] | avg [m] | failure rate | mean latency [ms] |", "|---|---|---|---|---|---|"]
            + lines)


Cell = tuple[str, str, str, str]  # (subject, strategy, mode, profile)


def _cells(tables: dict[str, list[dict[str, Any]]]) -> dict[Cell, dict[str, dict[str, Any]]]:
    """(subject, strategy, mode, profile) -> {scenario: row}, for the rows that flew."""
    cells: dict[Cell, dict[str, dict[str, Any]]] = defaultdict(dict)
    for scenario, rows in tables.items():
        for row in rows:
            if row["status"] == "ok":
                cells[(row["subject"], row["strategy"], row["mode"], row["profile"])][scenario] = row
    return dict(cells)


def _several_profiles(tables: dict[str, list[dict[str, Any]]]) -> bool:
    return len({row["profile"] for rows in tables.values() for row in rows}) > 1


def _several_modes(tables: dict[str, list[dict[str, Any]]]) -> bool:
    return len({row["mode"] for rows in tables.values() for row in rows if row["mode"] != "-"}) > 1


def _overall(cell: dict[str, dict[str, Any]]) -> float:
    return float(np.mean([row["avg"] for row in cell.values()]))


def _label(key: Cell, show_profile: bool = False, show_mode: bool = False) -> str:
    subject, strategy, mode, profile = key
    text = _name(subject) if strategy == "-" else f"{_name(subject)} {strategy}"
    return text + (f" {mode}" if show_mode and mode != "-" else "") + (f" [{profile}]" if show_profile else "")


def ranked_cells(tables: dict[str, list[dict[str, Any]]]) -> dict[tuple[str, str], list[Cell]]:
    """Each model's (and profile's) cells, best first: lowest average over the scenarios, cells that
    flew every scenario of the study before the others."""
    cells = _cells(tables)
    n = len(tables)
    out: dict[tuple[str, str], list[Cell]] = defaultdict(list)
    for key in cells:
        if key[1] != "-":
            out[(key[0], key[3])].append(key)
    return {m: sorted(keys, key=lambda k: (len(cells[k]) < n, _overall(cells[k]), k)) for m, keys in out.items()}


def best_cells(tables: dict[str, list[dict[str, Any]]]) -> dict[tuple[str, str], Cell]:
    """Each model's (and profile's) best cell: the strategy and mode with the lowest average over
    the scenarios, among its cells that flew every scenario the study has (where there are any)."""
    return {m: keys[0] for m, keys in ranked_cells(tables).items()}


def headline_pairs(tables: dict[str, list[dict[str, Any]]]) -> list[tuple[Cell, Cell, str]]:
    """The table's headline comparisons: each model (its best cell, when it flew several strategies
    or modes) against the best baseline (lowest average over the scenarios) and against the
    next-larger model's best cell."""
    cells = _cells(tables)
    baselines = [k for k in cells if k[1] == "-"]
    best = min(baselines, key=lambda k: _overall(cells[k])) if baselines else None

    def params(k: Cell) -> float:
        return next(iter(cells[k].values())).get("params") or 0.0

    models = sorted(best_cells(tables).values(), key=lambda k: (params(k), k))
    pairs = []
    for m in models:
        if best:
            pairs.append((m, best, "best baseline"))
        larger = [o for o in models if params(o) > params(m)]
        if larger:
            pairs.append((m, min(larger, key=lambda o: (params(o), o)), "next-larger model"))
    return pairs


def _comparison_section(tables: dict[str, list[dict[str, Any]]]) -> list[str]:
    from agent.compare.stats import compare

    pairs = headline_pairs(tables)
    if not pairs:
        return []
    cells = _cells(tables)
    scenarios = list(tables)
    show, modes = _several_profiles(tables), _several_modes(tables)
    head = ["comparison (a vs b)", "avg over scenarios: a - b [m] (95% CI), p"] + [s.upper() for s in scenarios]
    lines = ["## Is the difference significant?", "",
             "a minus b in average closest approach (positive: a ends farther away), with a bootstrap 95% "
             "interval (seeds resampled within each scenario) and a two-sided permutation test (labels "
             "shuffled within each scenario); **bold**: significant at the 5% level.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for a, b, why in pairs:
        def cell(which: list[str]) -> str:
            xa = {sc: cells[a][sc]["values"] for sc in which if sc in cells[a] and sc in cells[b]}
            xb = {sc: cells[b][sc]["values"] for sc in which if sc in cells[a] and sc in cells[b]}
            if not xa:
                return "-"
            return _diff(compare(xa, xb))

        lines.append("| " + " | ".join([f"{_label(a, show, modes)} vs {_label(b, show, modes)} ({why})", cell(scenarios)]
                                        + [cell([sc]) for sc in scenarios]) + " |")
    return lines + [""]


def _diff(c: Any) -> str:
    """A comparison as the tables print it: difference (95% CI), p; bold when significant."""
    p = "p<0.001" if c.p_value < 0.001 else f"p={c.p_value:.3f}"
    text = f"{c.difference:+.1f} ({c.low:+.1f} to {c.high:+.1f}), {p}"
    return f"**{text}**" if c.significant else text


def _cell_summary(cell: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """One cell over its scenarios: the paper's best / avg (mean of the scenarios' means, with the
    stratified bootstrap interval), captures, failures, charged latency and tokens per decision."""
    from agent.compare.stats import mean_interval

    rows = list(cell.values())
    avg, lo, hi = mean_interval({sc: row["values"] for sc, row in cell.items()})
    return {"best": min(row["best"] for row in rows), "avg": avg, "ci": (lo, hi),
            "captured": sum(row["captured"][0] for row in rows), "episodes": sum(row["episodes"] for row in rows),
            "failure_rate": _mean_or_none([row.get("failure_rate") for row in rows]),
            "charged": _mean_or_none([row.get("charged") for row in rows]),
            "prompt_new": _mean_or_none([row.get("new_prompt_tokens") for row in rows]),
            "completion": _mean_or_none([row.get("completion_tokens") for row in rows]),
            "scenarios": len(rows)}


def _mean_or_none(values: list[Any]) -> float | None:
    vals = [float(v) for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


def _paper_section(tables: dict[str, list[dict[str, Any]]]) -> list[str]:
    """Per model, every strategy and reply mode it flew, in the paper's layout (best / avg over the
    scenarios), the best one marked and tested against the runner-up."""
    from agent.compare.stats import compare

    cells = _cells(tables)
    models = ranked_cells(tables)
    if not any(len(v) > 1 for v in models.values()):
        return []
    show = _several_profiles(tables)
    n_sc = len(tables)
    lines = ["## Strategies and reply modes, per model (the paper's layout)", "",
             f"Closest approach over the {n_sc} scenarios: best episode, and the average of the scenarios' means "
             "with its bootstrap 95% interval (seeds resampled within each scenario); failure rate = model "
             "replies without a valid action; latency = mission time charged per model decision; tokens per "
             "model decision (new prompt tokens, completion tokens). **Bold**: the model's best cell; the "
             "line under each table tests it against the runner-up.", ""]
    for model, ranked in sorted(models.items()):
        keys = ranked
        summary = {k: _cell_summary(cells[k]) for k in keys}
        title = _name(model[0]) + (f" [{model[1]}]" if show else "")
        lines += [f"### {title}", "", "| strategy | mode | best [m] | avg [m] (95% CI) | captured | failure rate | "
                  "latency [ms] | new prompt tok/dec | completion tok/dec |", "|---|---|---|---|---|---|---|---|---|"]
        for k in sorted(keys, key=lambda k: (k[1], ("free", "text", "constrained").index(k[2]) if k[2] in ("free", "text", "constrained") else 9)):
            m = summary[k]
            avg = f"{m['avg']:.1f} ({m['ci'][0]:.1f}-{m['ci'][1]:.1f})"
            if k == ranked[0]:
                avg = f"**{avg}**"
            part = "" if m["scenarios"] == n_sc else f" ({m['scenarios']} of {n_sc} scenarios)"
            lines.append(f"| {k[1]}{part} | {k[2]} | {m['best']:.1f} | {avg} | {m['captured']}/{m['episodes']} | "
                         f"{_fmt(m['failure_rate'], 'failure_rate')} | {m['charged']:.0f} | "
                         f"{m['prompt_new']:.0f} | {m['completion']:.1f} |")
        if len(ranked) > 1:
            a, b = ranked[0], ranked[1]
            c = compare({sc: cells[a][sc]["values"] for sc in cells[a]}, {sc: cells[b][sc]["values"] for sc in cells[b]})
            verdict = "significant" if c.significant else "not significant at the 5% level"
            lines += ["", f"Best: {a[1]} {a[2]}; minus the runner-up ({b[1]} {b[2]}) [m]: "
                          f"{_diff(c).strip('*')}, {verdict}."]
        lines.append("")
    return lines


def _grammar_section(tables: dict[str, list[dict[str, Any]]]) -> list[str]:
    """What the grammar changes, per model and strategy: free text against text-then-call against the
    call alone, in failures, control (average CA) and latency."""
    from agent.compare.stats import compare

    cells = _cells(tables)
    by: dict[tuple[str, str, str], dict[str, Cell]] = defaultdict(dict)
    for key in cells:
        if key[1] != "-":
            by[(key[0], key[3], key[1])][key[2]] = key
    pairs = [("free", "text"), ("text", "constrained"), ("free", "constrained")]
    rows = []
    show = _several_profiles(tables)
    for (subject, profile, strategy), modes in sorted(by.items()):
        if len(modes) < 2:
            continue
        summary = {m: _cell_summary(cells[k]) for m, k in modes.items()}
        cols = []
        for mode in ("free", "text", "constrained"):
            m = summary.get(mode)
            cols.append("-" if m is None else f"{m['avg']:.1f} / {_fmt(m['failure_rate'], 'failure_rate')} / "
                                               f"{m['charged']:.0f}")
        for a, b in pairs:
            if a in modes and b in modes:
                ka, kb = modes[a], modes[b]
                shared = [sc for sc in cells[ka] if sc in cells[kb]]
                cols.append(_diff(compare({sc: cells[ka][sc]["values"] for sc in shared},
                                          {sc: cells[kb][sc]["values"] for sc in shared})))
            else:
                cols.append("-")
        name = _name(subject) + (f" [{profile}]" if show else "")
        rows.append(f"| {name} | {strategy} | " + " | ".join(cols) + " |")
    if not rows:
        return []
    return ["## What the grammar changes", "",
            "Per model and strategy, each reply mode's average closest approach [m] / failure rate / charged "
            "latency per model decision [ms]; then the differences of average closest approach between modes "
            "(positive: the first mode ends farther away), with bootstrap 95% intervals and permutation p-values "
            "(**bold**: significant at the 5% level). free: no grammar, the tolerant parser; text: a line of "
            "free text, then the call the grammar keeps valid; constrained: the call alone.", "",
            "| model | strategy | free | text | constrained | free - text | text - constrained | free - constrained |",
            "|---|---|---|---|---|---|---|---|"] + rows + [""]


def _power_section(tables: dict[str, list[dict[str, Any]]]) -> list[str]:
    from agent.compare.stats import detectable_difference, seeds_needed

    cells = _cells(tables)
    show, modes = _several_profiles(tables), _several_modes(tables)
    sizes = (10.0, 25.0, 50.0)
    head = ["cell", "seeds", "spread within a scenario (sd) [m]", "difference found now (80% power) [m]"] + \
           [f"seeds for {d:g} m" for d in sizes]
    lines = ["## How many seeds a difference needs", "",
             "From each cell's spread over seeds (pooled over scenarios): the smallest difference of one "
             "scenario's means that the seeds flown find 80% of the time at the 5% level (two-sample t "
             "approximation), and the seeds per cell a difference of a given size needs. A cell with no "
             "spread (the same episode on every seed) needs no more seeds. Averages over S scenarios "
             "need about 1/S as many.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key in sorted(cells, key=lambda k: (k[1] == "-", _label(k))):
        rows = cells[key].values()
        n = min(row["episodes"] for row in rows)
        var = [row["std"] ** 2 for row in rows if row["episodes"] > 1]
        sd = float(np.sqrt(np.mean(var))) if var else 0.0
        found = detectable_difference(sd, n) if sd > 0 else 0.0
        need = [str(seeds_needed(d, sd)) if sd > 0 else "-" for d in sizes]
        lines.append("| " + " | ".join([_label(key, show, modes), str(n), f"{sd:.1f}", f"{found:.1f}"] + need) + " |")
    return lines + [""]


def _cost_model_section(records: list[dict[str, Any]], out: Path) -> list[str]:
    """Each cost model's coefficients and fit: in its calibration, and over this study's episodes."""
    from agent.latency import load

    by_file: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for rec in records:
        if rec.get("cost_model") and rec.get("status") == "ok":
            by_file[rec["cost_model"]["file"]].append(rec)
    if not by_file:
        return []

    def pct(e: dict[str, Any] | None) -> str:
        if not e or not e.get("n"):
            return "-"
        return f"{e['median_rel_error']:.0%} / {e['worst_rel_error']:.0%} ({e['median_abs_error_ms']:.0f} / {e['worst_abs_error_ms']:.0f} ms)"

    def over(recs: list[dict[str, Any]], clock: str) -> str:
        fits = [(r["result"].get("latency_fit") or {}).get(clock) for r in recs]
        fits = [f for f in fits if f and f.get("n")]
        if not fits:
            return "-"
        med = float(np.median([f["median_rel_error"] for f in fits]))
        worst = max(f["worst_rel_error"] for f in fits)
        return f"{med:.0%} / {worst:.0%}"

    lines = ["## Latency cost models", "",
             "Latency `calibrated`: each model decision is charged `predicted x exp(r)`, predicted from its token "
             "counts by the model's cost model, `r` drawn with the episode's seed from the calibration's residuals. "
             "Errors are median / worst, relative (absolute): in the calibration (all its decisions; and its whole "
             "episode of compact+fewshot, predicted by a fit without it), and over this study's episodes "
             "(median of the episodes' median errors / worst decision) against the measured wall time (what a "
             "loaded machine adds) and the deciding thread's CPU time.", "",
             "| model | cost model [ms] | measured on | calibration fit | held-out episode | "
             "study: vs wall | study: vs thread CPU |", "|---|---|---|---|---|---|---|"]
    for name, recs in sorted(by_file.items()):
        rel = recs[-1]["cost_model"].get("dir") or "calibration"
        try:
            cm = load(out / rel / name)
        except ValueError:
            lines.append(f"| {name} | (file not found in {rel}/) | | | | {over(recs, 'wall')} | {over(recs, 'thread_cpu')} |")
            continue
        c = cm.coefficients_ms
        coeffs = (f"{c['call']:.0f} + {c['new_prompt_tokens']:.2f}/new prompt tok + {c['sampled_tokens']:.1f}/sampled "
                  f"+ {c['forced_tokens']:.1f}/forced + {c['attention_kpos']:.3f}/k attended")
        load_avg = cm.meta.get("load_average_before", ["?"])[0]
        where = (f"{cm.profile.get('threads')} thread(s), clock {cm.clock}, {len(cm.samples)} decisions, load "
                 f"{load_avg:.2f}, {cm.machine.get('date', '?')[:10]}" if isinstance(load_avg, float) else cm.clock)
        held = (cm.fit.get("held_out") or {})
        held_first = held.get(cm.meta.get("legs", [None])[0]) if cm.meta.get("legs") else None
        lines.append(f"| {_name(recs[-1]['job']['subject'])} | {coeffs} | {where} | {pct(cm.fit.get('in_sample'))} | "
                     f"{pct(held_first)} | {over(recs, 'wall')} | {over(recs, 'thread_cpu')} |")
    loads = [r.get("load_average") for recs in by_file.values() for r in recs if r.get("load_average") is not None]
    if loads:
        lines += ["", f"Load average while the study ran: median {np.median(loads):.2f}, max {max(loads):.2f} "
                      "(2 cores here)."]
    return lines + [""]


def write_report(out_dir: str | Path, title: str | None = None, metric: str = METRIC) -> Path:
    """Write report.md, results.csv and plots/ from the results file in `out_dir`."""
    out = Path(out_dir)
    store = ResultStore(out / "results.jsonl")
    records = list(store.records().values())
    if not records:
        raise ValueError(f"{out}/results.jsonl holds no episodes; run `agent compare STUDY --out {out}` first")
    _write_csv(records, out / "results.csv")
    tables = aggregate(records, metric)
    plots = write_plots(records, tables, out / "plots")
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
             f"Closest approach (CA) in metres: {metric_label(records, metric)}; avg with its bootstrap 95% "
             "interval over seeds; captured = episodes ending within 5 m, with the Wilson 95% interval; "
             "latency per model decision as measured (wall), charged/dec = mission time charged per model "
             "decision; failure rate = replies without a valid action over model decisions; tok/s = new "
             "prompt plus completion tokens per second of model time.", ""]
    for scenario, rows in tables.items():
        lines += [f"## {scenario.upper()}", ""] + _table(rows, _several_profiles(tables)) + _published_table(scenario) + [""]
    lines += _paper_section(tables) + _grammar_section(tables)
    lines += _comparison_section(tables) + _power_section(tables) + _cost_model_section(records, out)
    lines += ["## Published results quoted for PE1 I3 (evader not stated)"] + _published_table(None)[1:] + [""]
    lines += ["## Plots", ""] + [f"![{p.stem}](plots/{p.name})" for p in plots] + [""]
    pk = env.get("packages", {})
    lines += ["## Environment", "", ", ".join(f"{k} {v}" for k, v in pk.items() if v), ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


def _flat(rec: dict[str, Any]) -> dict[str, Any]:
    job, res = rec["job"], rec.get("result") or {}
    row = {"key": rec["key"], "status": rec["status"], "error": rec.get("error"), "scenario": job["scenario"],
           "seed": job["seed"], "subject": job["subject"], "model": job.get("model"), "backend": job.get("backend"),
           "policy": job.get("policy"), "strategy": job["strategy"], "profile": job["profile"]["name"],
           "threads": job["profile"]["threads"], "memory_gib": job["profile"]["memory_gib"],
           "peak_memory_mb": rec.get("peak_memory_mb"), "sha256": (rec.get("operator") or {}).get("sha256"),
           "finished_at": rec.get("finished_at")}
    for k, v in res.items():
        if not isinstance(v, (dict, list)):
            row[k] = v
    row["failure_reasons"] = json.dumps(res.get("failure_reasons", {}))
    return row


def _write_csv(records: list[dict[str, Any]], path: Path) -> None:
    rows = [_flat(r) for r in records]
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


def write_plots(records: list[dict[str, Any]], tables: dict[str, list[dict[str, Any]]], folder: Path) -> list[Path]:
    """The four comparison figures (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    by_subject: dict[str, list[dict[str, Any]]] = defaultdict(list)
    show, modes = _several_profiles(tables), _several_modes(tables)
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
    ax.set_ylabel("average closest approach [m]")
    ax.grid(alpha=0.3)
    paths.append(_save(fig, ax, folder / "closest_vs_latency.png", plt))

    fig, ax = plt.subplots(figsize=(7, 5))
    for n in names:
        row = by_subject[n][0]
        if row.get("params"):
            ax.scatter([row["params"] / 1e6], [np.mean([r["avg"] for r in by_subject[n]])], label=n)
    ax.set_xscale("log")
    ax.set_xlabel("model parameters [millions]")
    ax.set_ylabel("average closest approach [m]")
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
    from agent import transcript as tr
    from agent.plots import steps_array

    obs = steps_array(tr.read(path))
    return obs[:, 0], np.linalg.norm(obs[:, 9:12] - obs[:, 3:6], axis=1)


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
