"""`make bench`: every benchmark table, each figure printed beside its target.

    python -m benchmarks            # all
    python -m benchmarks sim        # one suite: sim, backend, agent
"""
import sys

from benchmarks import report

if __name__ == "__main__":
    sys.exit(report.main(sys.argv[1:]))
