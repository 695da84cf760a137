"""The README's two fine-tuning tables (section "Fine-tuning: tuned small models that fly"), from
the committed records.

1. `finetune`: results/finetune (studies/finetune.toml), PE1 E1-E4 I3.
2. `finetune-generalise`: results/finetune-generalise (studies/finetune-generalise.toml), PE1
   E1-E4 on I1, I2 and I4.

One row per operator with records, in the README's order (`LABELS`; an operator that has records
but no label follows, under its name; one the study lists that has no records is left out).
Closest approach as KSPDG samples it, metres:

- per scenario, in `finetune`: best / average over seeds, the average with its bootstrap 95%
  interval (`interval`: none where the seeds do not differ); in `finetune-generalise`: the
  average over seeds only, the scenarios grouped by initial orbit (I1: E1 / E2 / E3 / E4).
- avg (95% CI): the mean of the scenarios' means, its interval from resampling seeds within each
  scenario. Bold for the operators whose label is bold (the default and the tuned Qwen, the
  cells the section's targets are about).
- The bootstrap draws from a fixed RNG seed, so an interval depends on the order of its values:
  each cell's episodes are taken in seed order and its scenarios (for avg) in name order, as the
  study's report.md takes them, so the intervals here are report.md's whatever order the records
  were appended in.
- seeds: the fewest episodes flown on any one scenario; captured: episodes that ended within
  5 m, over the episodes flown.
- decision p50 measured (charged mean): measured = wall time of a model decision, the median
  over scenarios of the median of the episodes' p50 (as the study's report.md gives it);
  charged mean = the mission time charged per model decision, the mean over scenarios of each
  scenario's charged total over its asked decisions (few-shot turns cost nothing). This is what
  the episodes flew (latency "calibrated"). A baseline is charged nothing, so it shows the
  measured figure only.
- `*` after the measured figure: the measured p50 is above the charged mean (a median against a
  mean, each as defined above), i.e. the machine was slower when the cell flew than its cost
  model says a decision costs; the bullet below the
  table gives the load those cells flew at (the lowest and highest of their medians of the
  1-minute load average as each episode ended) and the machine's cores.
- failed replies: replies with no valid action, over the asked decisions; "-" for a baseline.
"""
from __future__ import annotations

import statistics
from collections.abc import Callable

from .records import by_scenario, cells, interval, median, ms, ok, records, study

# (label, bold) per model or baseline, in the README's order.
LABELS: dict[str, dict[str, tuple[str, bool]]] = {
    "finetune": {
        "smollm2-135m-q4_0-mpc-dagger-merged": ("smollm2-135m-q4_0-mpc-dagger-merged (the one below, merged: the default)", True),
        "smollm2-135m-q4_0-mpc-dagger": ("smollm2-135m-q4_0-mpc-dagger (tuned, Q4_0, one DAgger round)", True),
        "smollm2-135m-q4_0-mpc-discrete": ("smollm2-135m-q4_0-mpc-discrete (tuned, Q4_0, before DAgger)", False),
        "qwen2.5-coder-0.5b-q4_0-mpc-discrete": ("qwen2.5-coder-0.5b-q4_0-mpc-discrete (tuned, Q4_0)", True),
        "qwen2.5-coder-0.5b-q4_0-mpc-discrete-merged": ("qwen2.5-coder-0.5b-q4_0-mpc-discrete-merged (the one above, merged)", False),
        "smollm2-135m-mpc-discrete": ("smollm2-135m-mpc-discrete (tuned, Q4_1)", False),
        "smollm2-135m": ("smollm2-135m, `compact+fewshot` (untuned base)", False),
        "gemma3-270m": ("gemma3-270m, `compact+fewshot` (untuned)", False),
        "qwen2.5-coder-0.5b": ("qwen2.5-coder-0.5b, `compact+fewshot` (untuned)", False),
        "mpc": ("the `mpc` expert", False),
        "predictive": ("predictive (the few-shot rules, no model)", False),
        "lambert": ("Lambert-MPC", False),
    },
    "finetune-generalise": {
        "smollm2-135m-q4_0-mpc-dagger": ("smollm2-135m-q4_0-mpc-dagger (tuned, one DAgger round: the default)", True),
        "smollm2-135m-q4_0-mpc-discrete": ("smollm2-135m-q4_0-mpc-discrete (tuned, before DAgger)", False),
        "qwen2.5-coder-0.5b-q4_0-mpc-discrete": ("qwen2.5-coder-0.5b-q4_0-mpc-discrete (tuned)", True),
        "smollm2-135m": ("smollm2-135m, `compact+fewshot` (untuned, flown before the decoder fix)", False),
        "mpc": ("the `mpc` expert", False),
        "predictive": ("predictive", False),
        "lambert": ("Lambert-MPC", False),
    },
}


def _bold(text: str, bold: bool) -> str:
    return f"**{text}**" if bold else text


def _label(name: str, labels: dict[str, tuple[str, bool]]) -> tuple[str, bool]:
    text, bold = labels.get(name, (name, False))
    if bold:  # the name bold, the description after it plain
        head, _, rest = text.partition(" ")
        head = head.rstrip(",")
        return f"**{head}**{text[len(head):]}", True
    return text, False


def _order(found: dict[str, list[dict]], labels: dict) -> list[str]:
    return [n for n in labels if n in found] + [n for n in found if n not in labels]


def _asked(xs: list[dict]) -> int:
    return sum(x["decisions"] - x["fewshot_decisions"] for x in xs)


def _latency(rs: list[dict], scenarios: list[str]) -> tuple[float, float | None]:
    """(measured p50, charged mean) in seconds; charged is None for a baseline."""
    res = ok(rs)
    per = [[x for x in res if x["scenario"] == s] for s in scenarios]
    per = [xs for xs in per if xs]
    measured = median(median(x["latency_p50"] for x in xs) for xs in per)
    if rs[0]["job"]["policy"]:
        return measured, None
    charged = statistics.mean(sum(x["charged_latency_total"] for x in xs) / max(_asked(xs), 1) for xs in per)
    return measured, charged


def _decision(measured: float, charged: float | None) -> str:
    if charged is None:
        return ms(measured)
    star = "*" if measured > charged else ""
    return f"{ms(measured)}{star} ({ms(charged).removesuffix(' ms')})"


def _failed(rs: list[dict]) -> str:
    if rs[0]["job"]["policy"]:
        return "-"
    res = ok(rs)
    return f"{sum(x['failures'] for x in res):,} / {_asked(res):,}"


def _footnote(starred: list[list[dict]]) -> list[str]:
    """The bullet under a table with starred cells: the load they flew at."""
    if not starred:
        return []
    loads = [median(r["load_average"] for r in rs) for rs in starred]
    cores = {r["environment"]["cores"] for rs in starred for r in rs}
    return ["", f"- \\* measured above the charged mean, at a load of {min(loads):.1f}-{max(loads):.1f} on "
                f"{'/'.join(str(c) for c in sorted(cores))} cores (each starred cell's median 1-minute load "
                f"average as its episodes ended); the charged figure, from the cell's cost model, is what the "
                f"episodes flew."]


def _table(folder: str, head: list[str], row: Callable[[list[dict], list[str]], list[str]]) -> str:
    scenarios = study(folder)["scenarios"]
    labels = LABELS[folder]
    found = {n: rs for n, rs in cells(records(folder)).items() if ok(rs)}
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    starred = []
    for name in _order(found, labels):
        rs = sorted(found[name], key=lambda r: r["job"]["seed"])
        ca = by_scenario(rs, scenarios=sorted(scenarios))
        label, bold = _label(name, labels)
        measured, charged = _latency(rs, scenarios)
        if charged is not None and measured > charged:
            starred.append(rs)
        res = ok(rs)
        lines.append("| " + " | ".join([label, str(min(len(v) for v in ca.values())), *row(rs, scenarios),
                                         _bold(interval(ca), bold), f"{sum(x['captured'] for x in res)}/{len(res)}",
                                         _decision(measured, charged), _failed(rs)]) + " |")
    return "\n".join(lines + _footnote(starred))


def _short(scenario: str, part: int) -> str:
    return scenario.split("_")[part].upper()


def finetune() -> str:
    scenarios = study("finetune")["scenarios"]

    def per(rs: list[dict], scenarios: list[str]) -> list[str]:
        ca = by_scenario(rs, scenarios=scenarios)
        return [f"{min(ca[s]):.1f} / {interval(ca[s])}" if s in ca else "-" for s in scenarios]

    head = ["operator", "seeds", *(_short(s, 1) for s in scenarios), "avg (95% CI)", "captured",
            "decision p50 measured (charged mean)", "failed replies"]
    return _table("finetune", head, per)


def finetune_generalise() -> str:
    scenarios = study("finetune-generalise")["scenarios"]
    orbits = list(dict.fromkeys(_short(s, 2) for s in scenarios))

    def per(rs: list[dict], scenarios: list[str]) -> list[str]:
        ca = by_scenario(rs, scenarios=scenarios)
        return [" / ".join(f"{statistics.mean(ca[s]):.1f}" if s in ca else "-"
                           for s in scenarios if _short(s, 2) == orbit) for orbit in orbits]

    head = ["operator", "seeds",
            *(f"{orbit}: " + " / ".join(_short(s, 1) for s in scenarios if _short(s, 2) == orbit) for orbit in orbits),
            "avg (95% CI)", "captured", "decision p50 measured (charged mean)", "failed replies"]
    return _table("finetune-generalise", head, per)


TABLES: dict[str, Callable[[], str]] = {"finetune": finetune, "finetune-generalise": finetune_generalise}
