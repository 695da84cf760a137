"""The README's command reference is what `--help` says: the same options, and the same defaults where
the parser has them."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from agent.cli import _parser

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


def _documented(command: str) -> dict[str, str]:
    """option -> default cell, from the table after the reference's "`agent COMMAND" paragraph."""
    lines = README.split("### Command reference")[1].split(f"`agent {command}")[1].splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("|"))
    table = []
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        table.append(line)
    rows = [re.match(r"\| `(--[a-z0-9-]+)[^`]*` \| ([^|]+) \|", ln) for ln in table]
    return {m.group(1): m.group(2).strip() for m in rows if m}


def _parsed(command: str) -> dict[str, object]:
    sub = next(a for a in _parser()._actions if a.dest == "command").choices[command]
    return {a.option_strings[-1]: a.default for a in sub._actions if a.option_strings and a.dest != "help"}


@pytest.mark.parametrize("command", ["run", "compare"])
def test_the_readme_documents_exactly_the_options_of_help(command):
    assert sorted(_documented(command)) == sorted(_parsed(command))


@pytest.mark.parametrize("command", ["run", "compare"])
def test_the_readme_states_the_parsers_defaults(command):
    documented = _documented(command)
    for option, default in _parsed(command).items():
        if default not in (None, False):
            assert documented[option].strip("`") == str(default), option


def test_the_headless_kspdg_table_is_the_committed_records():
    """The README's "Your KSPDG agent, headless" table is what scripts/kspdg_episode.py --table
    makes from results/kspdg-headless, figure for figure."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "scripts" / "kspdg_episode.py"
    spec = importlib.util.spec_from_file_location("kspdg_episode", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    made = module.table()
    assert made.count("\n") >= 2, "no records under results/kspdg-headless"
    assert made in README


def test_the_speed_tables_are_the_committed_records():
    """The README's merged-against-adapter and decision-interval tables (issue 31) are what
    scripts/speed_tables.py makes from results/finetune, results/interval-2s and results/interval-1s."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "scripts" / "speed_tables.py"
    spec = importlib.util.spec_from_file_location("speed_tables", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    for table in (module.merged_table(), module.interval_table()):
        rows = [ln for ln in table.splitlines() if ln.startswith("| ") and "seeds" not in ln]
        assert len(rows) >= 2
        for line in rows:
            assert line in README, line


def test_the_onboard_table_is_the_committed_records():
    """The README's headline table, the on-board comparison (issue 30), and the table of the cost
    models it charged are what scripts/onboard_table.py makes from results/onboard, row for row,
    with the differences."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "scripts" / "onboard_table.py"
    spec = importlib.util.spec_from_file_location("onboard_table", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    made = module.table()
    rows = [ln for ln in made.splitlines() if ln.startswith(("| ", "- "))]
    assert len(rows) >= 8, made  # the header, five model cells and three baselines at least
    rows += [ln for t in (module.control_table(), module.calibration_table()) for ln in t.splitlines()
             if ln.startswith(("| ", "- "))]
    for line in rows:
        assert line in README, line
