"""The README's headline table, the on-board comparison (issue 30), from results/onboard.

One row per model cell of studies/onboard.toml (in the study's order) and per baseline: closest
approach as KSPDG samples it, metres, per scenario as the mean over seeds with its bootstrap 95%
interval, the average of the four scenario means with its interval (seeds resampled within each
scenario), captures, the charged decision latency (median of the episodes' p50) beside the measured
one, peak resident memory and failed replies. A cell that did not fly says why (out of memory).
Below it, the differences a reader asks about, with permutation p-values (labels shuffled within
each scenario): each model against the best baseline, and each model against the next-smaller one.
Then the control for the study's choice of file (SmolLM2 on Q4_0 against its shipped Q4_1,
results/onboard-q4_1) and the cost models both charged.
"""
from __future__ import annotations

import statistics
from collections.abc import Callable

from .records import ROOT, by_scenario, cells, difference, interval, mean_interval, memory_gib, ms, ok, records, \
    registry, study, subject

SCENARIOS = ("pe1_e1_i3", "pe1_e2_i3", "pe1_e3_i3", "pe1_e4_i3")
BASELINES = {"naive": "naive (full throttle at the evader)", "predictive": "predictive (the few-shot rules, no model)",
             "lambert": "Lambert-MPC"}
HEAD = ("| operator | params | file | seeds | E1 | E2 | E3 | E4 | avg (95% CI) | captured | charged p50 | measured p50 | peak RSS | failed replies |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")


def _cells(folder: str) -> dict:
    """{(model or baseline, memory cap in GiB): records}."""
    return cells(records(folder), key=lambda r: (subject(r), memory_gib(r)))


def _ca(rs: list[dict]) -> dict[str, list[float]]:
    return by_scenario(rs, scenarios=SCENARIOS)


def label(model: str, gib: float, models: dict, default_gib: float = 2.0) -> tuple[str, str, str]:
    """(operator, params, file) of a model cell from models.toml."""
    entry = models[model]
    source = models.get(entry.get("quantise_from", ""), {})
    params = entry.get("parameters") or source.get("parameters", "")
    size = entry.get("size") or source.get("size")
    cap = f", {gib:g} GiB" if gib != default_gib else ""
    quant = entry.get("quantisation") or source.get("quantisation", "")
    return f"`{model}`{cap}", params, f"{quant}, {size / 1e6:.0f} MB" if size else quant


def row(cell: tuple[str, float], rs: list[dict], models: dict) -> str:
    name, gib = cell
    if name in BASELINES:
        operator, params, file = BASELINES[name], "-", "-"
    else:
        operator, params, file = label(name, gib, models)
    res = ok(rs)
    if not res:
        if rs[0]["status"] == "out_of_memory":
            why = f"**out of memory**: does not load under the {gib:g} GiB cap"
        else:
            why = f"**{rs[0]['status'].replace('_', ' ')}**: {rs[0].get('error', '')[:80]}"
        return f"| {operator} | {params} | {file} | {why} | | | | | | | | | | |"
    ca = _ca(rs)
    seeds = min(len(v) for v in ca.values())
    per = " | ".join(interval(ca[s]) if s in ca else "-" for s in SCENARIOS)
    model = name not in BASELINES
    charged = ms(statistics.median(x["charged_latency_p50"] for x in res)) if model else "-"
    measured = ms(statistics.median(x["latency_p50"] for x in res))
    rss = f"{max(r['peak_memory_mb'] for r in rs if r['status'] == 'ok'):.0f} MB"
    failed = f"{sum(x['failures'] for x in res):,} / {sum(x['decisions'] for x in res):,}" if model else "-"
    return (f"| {operator} | {params} | {file} | {seeds} | {per} | {interval(ca)} | "
            f"{sum(x['captured'] for x in res)}/{len(res)} | {charged} | {measured} | {rss} | {failed} |")


def order(spec: dict, found: dict) -> list[tuple[str, float]]:
    """The study's model cells in its order, then its baselines, as (name, memory cap)."""
    default_gib = float(spec.get("profiles", {}).get(spec.get("profile", ""), {}).get("memory_gib", 2.0))
    subjects = []
    for m in spec["models"]:
        name, profile = (m, None) if isinstance(m, str) else (m["name"], m.get("profile"))
        gib = float(spec["profiles"][profile].get("memory_gib", default_gib)) if profile else default_gib
        subjects.append((name, gib))
    subjects += [(b, default_gib) for b in spec.get("baselines", [])]
    return [s for s in subjects if s in found]


def _cap(cell: tuple[str, float]) -> str:
    return "" if cell[1] == 2.0 else f" ({cell[1]:g} GiB)"


def table() -> str:
    models = registry()
    found = _cells("onboard")
    cells_ = order(study("onboard"), found)
    lines = [HEAD] + [row(s, found[s], models) for s in cells_]
    flown = [s for s in cells_ if s[0] not in BASELINES and _ca(found[s])]
    base = [s for s in cells_ if s[0] in BASELINES and _ca(found[s])]
    if flown and base:
        best = min(base, key=lambda s: mean_interval(_ca(found[s]))[0])
        lines.append("")
        for s in flown:
            lines.append(f"- `{s[0]}`{_cap(s)} - {best[0]}: {difference(_ca(found[s]), _ca(found[best]))}")
        for smaller, larger in zip(flown, flown[1:]):
            lines.append(f"- `{larger[0]}`{_cap(larger)} - `{smaller[0]}`: "
                         f"{difference(_ca(found[larger]), _ca(found[smaller]))}")
    return "\n".join(lines)


#: the study's file -> the file its model ships as (studies/onboard-q4_1.toml flies the latter)
CONTROLS = {"smollm2-135m-q4_0": "smollm2-135m", "qwen2.5-coder-0.5b-q4_0": "qwen2.5-coder-0.5b"}


def control_table() -> str:
    """Each model on its Q4_0 file (the study's) against its shipped file (studies/onboard-q4_1.toml):
    the same cell, profile and seeds, each charged by its own cost model; a pair is shown once both
    have flown."""
    models = registry()
    study_cells, control_cells = _cells("onboard"), _cells("onboard-q4_1")
    lines, diffs = [HEAD], [""]
    for fast, shipped in CONTROLS.items():
        f, c = study_cells.get((fast, 2.0), []), control_cells.get((shipped, 2.0), [])
        if not (_ca(f) and _ca(c)):
            continue
        lines += [row((shipped, 2.0), c, models), row((fast, 2.0), f, models)]
        quant = models[shipped].get("quantisation", "shipped")
        diffs.append(f"- `{fast}` - `{shipped}` (Q4_0 - {quant}): {difference(_ca(f), _ca(c))}")
    return "\n".join(lines + diffs)


def calibration_table() -> str:
    """The cost models the study charged (results/onboard/calibration): coefficients, fit, and how the
    fit charges the study's own leg (compact+fewshot) against what its decisions measured."""
    from agent.latency import load

    spec = study("onboard")
    lines = ["| cost model | per call | per new prompt token | per sampled token | per forced token | per k attended "
             "| r² (decisions) | compact+fewshot measured / charged | load average | took |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    paths = [*(ROOT / "results" / "onboard" / "calibration").glob("*.json"),
             *(ROOT / "results" / "onboard-q4_1" / "calibration").glob("*.json")]
    for path in sorted(paths, key=lambda p: _rank(spec, p.name)):
        cm = load(path)
        c = cm.coefficients_ms
        legs = cm.meta["legs"]
        own = [s for s in cm.samples if legs[s["leg"]].startswith("compact+fewshot ")]
        measured = statistics.mean(s["cpu_s"] for s in own) * 1000
        charged = statistics.mean(cm.predict(s) for s in own) * 1000
        load_avg = (cm.meta["load_average_before"][0] + cm.meta["load_average_after"][0]) / 2
        lines.append(f"| `{path.stem}` | {c['call']:.0f} | {c['new_prompt_tokens']:.2f} | {c['sampled_tokens']:.1f} | "
                     f"{c['forced_tokens']:.1f} | {c['attention_kpos']:.2f} | {cm.fit['r2']:.3f} ({len(cm.samples)}) | "
                     f"{measured:.0f} / {charged:.0f} ms | {load_avg:.1f} | {cm.meta['seconds'] / 60:.0f} min |")
    return "\n".join(lines)


def _rank(spec: dict, file: str) -> int:
    names = [m if isinstance(m, str) else m["name"] for m in spec["models"]]
    names = [*CONTROLS.values(), *names]  # the control's shipped files (studies/onboard-q4_1.toml) first
    stem = file.split("@")[0]
    return names.index(stem) if stem in names else len(names)


TABLES: dict[str, Callable[[], str]] = {"onboard": table, "onboard-control": control_table,
                                         "onboard-cost-models": calibration_table}
