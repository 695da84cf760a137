"""Print the README's result tables from the committed records, or check the README holds them.

    .venv/bin/python scripts/readme_tables.py                 # every table, as the README prints it
    .venv/bin/python scripts/readme_tables.py onboard         # one (names: --list)
    .venv/bin/python scripts/readme_tables.py --check         # the rows README.md lacks; exit 1 if any

The tables are made by the modules of scripts/tables/ (one per README section), from results/.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tables import TABLES
from tables.records import ROOT, rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("names", nargs="*", help="tables to print (default: all)")
    ap.add_argument("--list", action="store_true", help="the tables' names")
    ap.add_argument("--check", action="store_true", help="print the made rows README.md does not hold")
    args = ap.parse_args(argv)
    if args.list:
        print("\n".join(TABLES))
        return 0
    unknown = [n for n in args.names if n not in TABLES]
    if unknown:
        ap.error(f"unknown table {', '.join(unknown)}: choose from {', '.join(TABLES)}")
    names = args.names or list(TABLES)
    if args.check:
        readme = (ROOT / "README.md").read_text()
        missing = [(n, ln) for n in names for ln in rows(TABLES[n]()) if ln not in readme]
        for name, line in missing:
            print(f"{name}: {line}")
        return 1 if missing else 0
    print("\n\n".join(f"<!-- {n} -->\n{TABLES[n]()}" for n in names))
    return 0


if __name__ == "__main__":
    sys.exit(main())
