"""``python -m harness.hardcases_report``: the hard-case table (kept name of ``harness.run.hardcases``)."""
import sys

from harness.run.hardcases import main

if __name__ == "__main__":
    sys.exit(main())
