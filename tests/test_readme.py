"""The README holds what the code and the records say: its command reference is what `--help` says
(the same options and defaults), and every result table is what scripts/tables makes from the
committed records under results/, row for row."""
from __future__ import annotations

import functools
import re
import sys
from pathlib import Path

import pytest

from agent.cli import _parser

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from tables import TABLES  # noqa: E402  (scripts/tables: the README's result tables, made from results/)
from tables.records import rows  # noqa: E402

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


#: README tables that hold no measured figure (documentation), by the start of their header row
DOCUMENTATION = ("| | evader policy |", "| | Lady and Guard (lbg1) |", "| option | default |",
                 "| part | what it does", "| fault | what happens |", "| folder | job |")


@functools.cache
def _made(name: str) -> str:
    """A table as scripts/tables makes it, once per session (the paper's bootstraps take a while)."""
    return TABLES[name]()


@pytest.mark.parametrize("name", sorted(TABLES))
def test_every_result_table_is_the_committed_records(name):
    """Each result table, made from the committed records by scripts/tables, is in the README row
    for row (and the differences below it): a record that moves, or a figure typed by hand, fails."""
    made = rows(_made(name))
    assert len(made) >= 3, f"{name}: no records behind the table"
    missing = [line for line in made if line not in README]
    assert not missing, f"{name}: README.md lacks {len(missing)} of {len(made)} rows " \
                        f"(`python scripts/readme_tables.py {name}` prints them):\n" + "\n".join(missing)


def test_every_readme_table_is_made_from_records_or_is_documentation():
    """No result table is typed: every table in the README is one scripts/tables makes (its header
    row is a made one) or is listed above as documentation."""
    made = {line for name in TABLES for line in _made(name).splitlines()[:1]}
    lines = README.splitlines()
    headers = [lines[i - 1] for i, line in enumerate(lines) if line.startswith("|---")]
    typed = [h for h in headers if h not in made and not h.startswith(DOCUMENTATION)]
    assert not typed, "tables neither made from records nor documentation:\n" + "\n".join(typed)
