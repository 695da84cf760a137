"""The README's headline table, the on-board comparison (issue 30), from results/onboard.

    .venv/bin/python scripts/onboard_table.py          # the table and its differences, as the README has them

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

import json
import math
import statistics
import sys
import tomllib
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from comparison.reading.stats import compare, mean_interval  # noqa: E402

FOLDER = ROOT / "results" / "onboard"
SCENARIOS = ("pe1_e1_i3", "pe1_e2_i3", "pe1_e3_i3", "pe1_e4_i3")
BASELINES = {"naive": "naive (full throttle at the evader)", "predictive": "predictive (the few-shot rules, no model)",
             "lambert": "Lambert-MPC"}


def records(folder: Path = FOLDER) -> list[dict]:
    return [json.loads(line) for line in (folder / "results.jsonl").read_text().splitlines() if line.strip()]


def _subject(r: dict) -> tuple[str, float]:
    """(model or baseline, memory cap in GiB) of a record."""
    job = r["job"]
    return (job["model"] or job["policy"], float(job["profile"]["memory_gib"] or 0))


def cells(recs: list[dict]) -> dict[tuple[str, float], list[dict]]:
    out: dict[tuple[str, float], list[dict]] = defaultdict(list)
    for r in recs:
        out[_subject(r)].append(r)
    return out


def _ca(rs: list[dict]) -> dict[str, list[float]]:
    by: dict[str, list[float]] = defaultdict(list)
    for r in rs:
        if r["status"] == "ok":
            by[r["result"]["scenario"]].append(r["result"]["closest_approach"])
    return {s: by[s] for s in SCENARIOS if by.get(s)}


def _interval(values: list[float] | dict[str, list[float]]) -> str:
    m, lo, hi = mean_interval(values)
    return f"{m:.1f}" if math.isnan(lo) or hi - lo < 0.05 else f"{m:.1f} ({lo:.1f}-{hi:.1f})"


def _ms(seconds: float) -> str:
    ms = seconds * 1000
    return f"{ms:.0f} ms" if ms >= 10 else f"{ms:.1f} ms" if ms >= 0.1 else f"{ms:.2f} ms"


def _label(model: str, gib: float, registry: dict) -> tuple[str, str, str]:
    """(operator, params, file) of a model cell from models.toml."""
    entry = registry[model]
    source = registry.get(entry.get("quantise_from", ""), {})
    params = entry.get("parameters") or source.get("parameters", "")
    size = entry.get("size") or source.get("size")
    cap = f", {gib:g} GiB" if gib != 2.0 else ""
    quant = entry.get("quantisation") or source.get("quantisation", "")
    return f"`{model}`{cap}", params, f"{quant}, {size / 1e6:.0f} MB" if size else quant


def row(subject: tuple[str, float], rs: list[dict], registry: dict) -> str:
    name, gib = subject
    if name in BASELINES:
        operator, params, file = BASELINES[name], "-", "-"
    else:
        operator, params, file = _label(name, gib, registry)
    ok = [r for r in rs if r["status"] == "ok"]
    if not ok:
        if rs[0]["status"] == "out_of_memory":
            why = f"**out of memory**: does not load under the {gib:g} GiB cap"
        else:
            why = f"**{rs[0]['status'].replace('_', ' ')}**: {rs[0].get('error', '')[:80]}"
        return f"| {operator} | {params} | {file} | {why} | | | | | | | | | | |"
    ca = _ca(ok)
    res = [r["result"] for r in ok]
    seeds = min(len(v) for v in ca.values())
    per = " | ".join(_interval(ca[s]) if s in ca else "-" for s in SCENARIOS)
    model = name not in BASELINES
    charged = _ms(statistics.median(x["charged_latency_p50"] for x in res)) if model else "-"
    measured = _ms(statistics.median(x["latency_p50"] for x in res))
    rss = f"{max(r['peak_memory_mb'] for r in ok):.0f} MB"
    failed = f"{sum(x['failures'] for x in res):,} / {sum(x['decisions'] for x in res):,}" if model else "-"
    return (f"| {operator} | {params} | {file} | {seeds} | {per} | {_interval(ca)} | "
            f"{sum(x['captured'] for x in res)}/{len(res)} | {charged} | {measured} | {rss} | {failed} |")


HEAD = ("| operator | params | file | seeds | E1 | E2 | E3 | E4 | avg (95% CI) | captured | charged p50 | measured p50 | peak RSS | failed replies |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")


def _order(study: dict, found: dict) -> list[tuple[str, float]]:
    """The study's model cells in its order, then its baselines."""
    default_gib = float(study.get("profiles", {}).get(study.get("profile", ""), {}).get("memory_gib", 2.0))
    subjects = []
    for m in study["models"]:
        name, profile = (m, None) if isinstance(m, str) else (m["name"], m.get("profile"))
        gib = float(study["profiles"][profile].get("memory_gib", default_gib)) if profile else default_gib
        subjects.append((name, gib))
    subjects += [(b, default_gib) for b in study.get("baselines", [])]
    return [s for s in subjects if s in found]


def _difference(a: list[dict], b: list[dict]) -> str:
    d = compare(_ca(a), _ca(b))
    p = "p < 0.001" if d.p_value < 0.001 else f"p = {d.p_value:.2g}"
    return f"{d.difference:+.1f} m ({d.low:+.1f} to {d.high:+.1f}, {p})"


def table(folder: Path = FOLDER) -> str:
    study = tomllib.loads((ROOT / "studies" / "onboard.toml").read_text())
    registry = tomllib.loads((ROOT / "models.toml").read_text())["models"]
    found = cells(records(folder))
    order = _order(study, found)
    lines = [HEAD] + [row(s, found[s], registry) for s in order]
    flown = [s for s in order if s[0] not in BASELINES and _ca(found[s])]
    base = [s for s in order if s[0] in BASELINES and _ca(found[s])]
    if flown and base:
        best = min(base, key=lambda s: mean_interval(_ca(found[s]))[0])
        lines.append("")
        for s in flown:
            lines.append(f"- `{s[0]}`{'' if s[1] == 2.0 else f' ({s[1]:g} GiB)'} - {best[0]}: "
                         f"{_difference(found[s], found[best])}")
        for smaller, larger in zip(flown, flown[1:]):
            lines.append(f"- `{larger[0]}`{'' if larger[1] == 2.0 else f' ({larger[1]:g} GiB)'} - `{smaller[0]}`: "
                         f"{_difference(found[larger], found[smaller])}")
    return "\n".join(lines)


def control_table(folder: Path = FOLDER, control: Path = ROOT / "results" / "onboard-q4_1") -> str:
    """SmolLM2 on its Q4_0 file (the study's) against its shipped Q4_1 file (studies/onboard-q4_1.toml):
    the same cell, profile and seeds, each charged by its own cost model."""
    registry = tomllib.loads((ROOT / "models.toml").read_text())["models"]
    fast = cells(records(folder)).get(("smollm2-135m-q4_0", 2.0), [])
    shipped = cells(records(control)).get(("smollm2-135m", 2.0), [])
    lines = [HEAD, row(("smollm2-135m", 2.0), shipped, registry), row(("smollm2-135m-q4_0", 2.0), fast, registry)]
    if _ca(fast) and _ca(shipped):
        lines += ["", f"- Q4_0 - Q4_1: {_difference(fast, shipped)}"]
    return "\n".join(lines)


def calibration_table(folder: Path = FOLDER) -> str:
    """The cost models the study charged (folder/calibration): coefficients, fit, and how the fit
    charges the study's own leg (compact+fewshot) against what its decisions measured."""
    from agent.latency import load

    study = tomllib.loads((ROOT / "studies" / "onboard.toml").read_text())
    lines = ["| cost model | per call | per new prompt token | per sampled token | per forced token | per k attended "
             "| r² (decisions) | compact+fewshot measured / charged | load average | took |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    paths = [*(folder / "calibration").glob("*.json"), *(ROOT / "results" / "onboard-q4_1" / "calibration").glob("*.json")]
    for path in sorted(paths, key=lambda p: _rank(study, p.name)):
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


def _rank(study: dict, file: str) -> int:
    names = [m if isinstance(m, str) else m["name"] for m in study["models"]]
    names.insert(0, "smollm2-135m")  # the control's shipped file (studies/onboard-q4_1.toml) first
    stem = file.split("@")[0]
    return names.index(stem) if stem in names else len(names)


def main() -> int:
    print(table() + "\n\n" + control_table() + "\n\n" + calibration_table())
    return 0


if __name__ == "__main__":
    sys.exit(main())
