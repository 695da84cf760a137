"""The README's result tables, each made from committed records (issue 30).

`TABLES` maps a table's name to the function that makes it, as the README prints it (header,
rows, and any bullets of differences below it). `python scripts/readme_tables.py` prints them and
`tests/test_readme.py` checks that every row of each is in README.md verbatim, so a figure in a
result table is a function of `results/` and a record that moves shows up as a failing row.
"""
from __future__ import annotations

from collections.abc import Callable

from . import baselines, bench, finetune, games, headless, onboard, paper, speed

TABLES: dict[str, Callable[[], str]] = {}
for _module in (headless, baselines, bench, games, onboard, finetune, speed, paper):
    TABLES.update(_module.TABLES)
