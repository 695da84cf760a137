"""What a study's records say, in markdown: the summary table, the paper's layout per model, what
the grammar changes, the headline comparisons with their tests, the seeds a difference needs,
and how well the latency cost models predicted the decisions.
"""
from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from comparison.reading.cells import (Cell, Tables, avg_ci, best_cells, cells_of, fmt, label, name, overall,
                                 ranked_cells, several_modes, several_profiles)
from comparison.reading.stats import compare
from comparison.reading.stats import detectable_difference, seeds_needed
from comparison.reading.stats import mean_interval
from agent.latency import load


def headline_pairs(tables: Tables) -> list[tuple[Cell, Cell, str]]:
    """The table's headline comparisons: each model (its best cell, when it flew several strategies
    or modes) against the best baseline (lowest average over the scenarios) and against the
    next-larger model's best cell."""
    cells = cells_of(tables)
    baselines = [k for k in cells if k[1] == "-"]
    best = min(baselines, key=lambda k: overall(cells[k])) if baselines else None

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


def comparison_section(tables: Tables) -> list[str]:
    pairs = headline_pairs(tables)
    if not pairs:
        return []
    cells = cells_of(tables)
    scenarios = list(tables)
    show, modes = several_profiles(tables), several_modes(tables)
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
            return diff_text(compare(xa, xb))

        lines.append("| " + " | ".join([f"{label(a, show, modes)} vs {label(b, show, modes)} ({why})", cell(scenarios)]
                                        + [cell([sc]) for sc in scenarios]) + " |")
    return lines + [""]


def diff_text(c: Any) -> str:
    """A comparison as the tables print it: difference (95% CI), p; bold when significant."""
    p = "p<0.001" if c.p_value < 0.001 else f"p={c.p_value:.3f}"
    interval = "1 seed on a side" if math.isnan(c.low) else f"{c.low:+.1f} to {c.high:+.1f}"
    text = f"{c.difference:+.1f} ({interval}), {p}"
    return f"**{text}**" if c.significant else text


def cell_summary(cell: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """One cell over its scenarios: the paper's best / avg (mean of the scenarios' means, with the
    stratified bootstrap interval), captures, failures, charged latency and tokens per decision."""

    rows = list(cell.values())
    avg, lo, hi = mean_interval({sc: row["values"] for sc, row in cell.items()})
    return {"best": min(row["best"] for row in rows), "avg": avg, "ci": (lo, hi),
            "captured": sum(row["captured"][0] for row in rows), "episodes": sum(row["episodes"] for row in rows),
            "failure_rate": mean_or_none([row.get("failure_rate") for row in rows]),
            "charged": mean_or_none([row.get("charged") for row in rows]),
            "prompt_new": mean_or_none([row.get("new_prompt_tokens") for row in rows]),
            "completion": mean_or_none([row.get("completion_tokens") for row in rows]),
            "scenarios": len(rows)}


def mean_or_none(values: list[Any]) -> float | None:
    vals = [float(v) for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


def _peak(rows: list[dict[str, Any]]) -> str:
    """Peak RSS over a cell's rows; "-" for a remote model (the server's memory is not ours)."""
    known = [r["peak_mb"] for r in rows if r.get("peak_mb") is not None]
    return f"{max(known):.0f}" if known else "-"


def summary_section(tables: Tables) -> list[str]:
    """One row per cell over every scenario: the README's table (best / avg with its interval)."""
    cells = cells_of(tables)
    if not cells:
        return []
    scenarios = list(tables)
    show, modes = several_profiles(tables), several_modes(tables)
    short = [sc.split("_")[1].upper() for sc in scenarios]
    if len(set(short)) < len(short):  # several initial orbits: name them too (E1 I3)
        short = [" ".join(sc.split("_")[1:]).upper() for sc in scenarios]
    head = (["operator"] + [f"{sh} best / avg (95% CI)" for sh in short]
            + ["avg (95% CI)", "captured", "measured p50 [ms]", "charged mean [ms]", "peak RSS [MB]", "failed replies"])
    lines = ["## Summary", "", "Closest approach [m] per scenario, best / average with its bootstrap 95% interval over "
             "seeds; avg = the average of the scenarios' means (interval: seeds resampled within each scenario); "
             "measured p50 = wall time per model decision (median of the episodes' medians), charged mean = "
             "mission time charged per model decision, on average.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    order = sorted(cells, key=lambda k: (k[1] == "-", next(iter(cells[k].values())).get("params") or 0, label(k)))
    for key in order:
        cell = cells[key]
        m = cell_summary(cell)
        per = [f"{cell[sc]['best']:.1f} / {avg_ci(cell[sc]['avg'], cell[sc]['ci'])}"
               if sc in cell else "-" for sc in scenarios]
        rows = list(cell.values())
        failed = "-"
        if key[1] != "-":
            asked = sum(r.get("asked", 0) for r in rows)
            failed = f"{sum(r.get('failed', 0) for r in rows)} / {asked}"
        p50 = float(np.median([r["p50"] for r in rows]))
        lines.append("| " + " | ".join([label(key, show, modes)] + per + [
            avg_ci(m['avg'], m['ci']), f"{m['captured']}/{m['episodes']}",
            f"{p50:.0f}" if p50 >= 1 else f"{p50:.2f}", f"{m['charged']:.0f}" if m['charged'] >= 1 else f"{m['charged']:.2f}",
            _peak(rows), failed]) + " |")
    return lines + [""]


def paper_section(tables: Tables) -> list[str]:
    """Per model, every strategy and reply mode it flew, in the paper's layout (best / avg over the
    scenarios), the best one marked and tested against the runner-up."""

    cells = cells_of(tables)
    models = ranked_cells(tables)
    if not any(len(v) > 1 for v in models.values()):
        return []
    show = several_profiles(tables)
    n_sc = len(tables)
    lines = ["## Strategies and reply modes, per model (the paper's layout)", "",
             f"Closest approach over the {n_sc} scenarios: best episode, and the average of the scenarios' means "
             "with its bootstrap 95% interval (seeds resampled within each scenario); failure rate = model "
             "replies without a valid action; latency = mission time charged per model decision; tokens per "
             "model decision (new prompt tokens, completion tokens). **Bold**: the model's best cell; the "
             "line under each table tests it against the runner-up.", ""]
    for model, ranked in sorted(models.items()):
        keys = ranked
        summary = {k: cell_summary(cells[k]) for k in keys}
        title = name(model[0]) + (f" [{model[1]}]" if show else "")
        lines += [f"### {title}", "", "| strategy | mode | best [m] | avg [m] (95% CI) | captured | failure rate | "
                  "latency [ms] | new prompt tok/dec | completion tok/dec |", "|---|---|---|---|---|---|---|---|---|"]
        for k in sorted(keys, key=lambda k: (k[1], ("free", "text", "constrained").index(k[2]) if k[2] in ("free", "text", "constrained") else 9)):
            m = summary[k]
            avg = avg_ci(m['avg'], m['ci'])
            if k == ranked[0]:
                avg = f"**{avg}**"
            part = "" if m["scenarios"] == n_sc else f" ({m['scenarios']} of {n_sc} scenarios)"
            lines.append(f"| {k[1]}{part} | {k[2]} | {m['best']:.1f} | {avg} | {m['captured']}/{m['episodes']} | "
                         f"{fmt(m['failure_rate'], 'failure_rate')} | {m['charged']:.0f} | "
                         f"{m['prompt_new']:.0f} | {m['completion']:.1f} |")
        if len(ranked) > 1:
            a, b = ranked[0], ranked[1]
            c = compare({sc: cells[a][sc]["values"] for sc in cells[a]}, {sc: cells[b][sc]["values"] for sc in cells[b]})
            verdict = "significant" if c.significant else "not significant at the 5% level"
            lines += ["", f"Best: {a[1]} {a[2]}; minus the runner-up ({b[1]} {b[2]}) [m]: "
                          f"{diff_text(c).strip('*')}, {verdict}."]
        lines.append("")
    return lines


def grammar_section(tables: Tables) -> list[str]:
    """What the grammar changes, per model and strategy: free text against text-then-call against the
    call alone, in failures, control (average CA) and latency."""

    cells = cells_of(tables)
    by: dict[tuple[str, str, str], dict[str, Cell]] = defaultdict(dict)
    for key in cells:
        if key[1] != "-":
            by[(key[0], key[3], key[1])][key[2]] = key
    pairs = [("free", "text"), ("text", "constrained"), ("free", "constrained")]
    rows = []
    show = several_profiles(tables)
    for (subject, profile, strategy), modes in sorted(by.items()):
        if len(modes) < 2:
            continue
        summary = {m: cell_summary(cells[k]) for m, k in modes.items()}
        cols = []
        for mode in ("free", "text", "constrained"):
            m = summary.get(mode)
            cols.append("-" if m is None else f"{m['avg']:.1f} / {fmt(m['failure_rate'], 'failure_rate')} / "
                                               f"{m['charged']:.0f}")
        for a, b in pairs:
            if a in modes and b in modes:
                ka, kb = modes[a], modes[b]
                shared = [sc for sc in cells[ka] if sc in cells[kb]]
                cols.append(diff_text(compare({sc: cells[ka][sc]["values"] for sc in shared},
                                          {sc: cells[kb][sc]["values"] for sc in shared})))
            else:
                cols.append("-")
        who = name(subject) + (f" [{profile}]" if show else "")
        rows.append(f"| {who} | {strategy} | " + " | ".join(cols) + " |")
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


def power_section(tables: Tables) -> list[str]:
    cells = cells_of(tables)
    if not cells:
        return []
    show, modes = several_profiles(tables), several_modes(tables)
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
    for key in sorted(cells, key=lambda k: (k[1] == "-", label(k))):
        rows = cells[key].values()
        n = min(row["episodes"] for row in rows)
        var = [row["std"] ** 2 for row in rows if row["episodes"] > 1]
        sd = float(np.sqrt(np.mean(var))) if var else 0.0
        found = detectable_difference(sd, n) if sd > 0 else 0.0
        need = [str(seeds_needed(d, sd)) if sd > 0 else "-" for d in sizes]
        lines.append("| " + " | ".join([label(key, show, modes), str(n), f"{sd:.1f}", f"{found:.1f}"] + need) + " |")
    return lines + [""]


def cost_model_section(records: list[dict[str, Any]], out: Path) -> list[str]:
    """Each cost model's coefficients and fit: in its calibration, and over this study's episodes."""

    by_file: Tables = defaultdict(list)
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
             "episode of its first leg, compact+fewshot or a tuned model's own strategy, named below, predicted by "
             "a fit without it), and over this study's episodes "
             "(median of the episodes' median errors / worst decision) against the measured wall time (what a "
             "loaded machine adds) and the deciding thread's CPU time.", "",
             "| model | cost model [ms] | measured on | calibration fit | held-out episode | "
             "study: vs wall | study: vs thread CPU |", "|---|---|---|---|---|---|---|"]
    for file, recs in sorted(by_file.items()):
        rel = recs[-1]["cost_model"].get("dir") or "calibration"
        try:
            cm = load(out / rel / file)
        except ValueError:
            lines.append(f"| {file} | (file not found in {rel}/) | | | | {over(recs, 'wall')} | {over(recs, 'thread_cpu')} |")
            continue
        c = cm.coefficients_ms
        coeffs = (f"{c['call']:.0f} + {c['new_prompt_tokens']:.2f}/new prompt tok + {c['sampled_tokens']:.1f}/sampled "
                  f"+ {c['forced_tokens']:.1f}/forced + {c['attention_kpos']:.3f}/k attended")
        load_avg = cm.meta.get("load_average_before", ["?"])[0]
        where = (f"{cm.profile.get('threads')} thread(s), clock {cm.clock}, {len(cm.samples)} decisions, load "
                 f"{load_avg:.2f}, {cm.machine.get('date', '?')[:10]}" if isinstance(load_avg, float) else cm.clock)
        held = (cm.fit.get("held_out") or {})
        held_first = held.get(cm.meta.get("legs", [None])[0]) if cm.meta.get("legs") else None
        first = (cm.meta.get("legs") or ["?"])[0].split(" ")[0]
        lines.append(f"| {name(recs[-1]['job']['subject'])} | {coeffs} | {where} | {pct(cm.fit.get('in_sample'))} | "
                     f"{pct(held_first)} ({first}) | {over(recs, 'wall')} | {over(recs, 'thread_cpu')} |")
    loads = [r.get("load_average") for recs in by_file.values() for r in recs if r.get("load_average") is not None]
    if loads:
        lines += ["", f"Load average while the study ran: median {np.median(loads):.2f}, max {max(loads):.2f} "
                      "(2 cores here)."]
    return lines + [""]
