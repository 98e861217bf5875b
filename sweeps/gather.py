"""``python sweeps/gather.py MULTIRUN_DIR [column …]``: the table of a multirun's jobs, written again
(the code is :mod:`singleshot6d.tasks.sweeps`; the sweep configs here use its ``GatherMetrics`` callback)."""
import sys

from singleshot6d.tasks.sweeps import GatherMetrics, gather, main, write_tables  # noqa: F401 - also importable here

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
