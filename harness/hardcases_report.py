"""``python -m harness.hardcases_report``: the hard-case tables, from a store of
``configs/hardcases.yaml``.

    python -m harness.hardcases_report --store results/hardcases     # tabulate a store
    python -m harness.hardcases_report [--renderer R ...] [--case C ...] [-o STORE]

Without ``--store`` it first runs the suite (``raybench run configs/hardcases.yaml``, the only
way cells run; ``--case`` picks scenes, ``--renderer`` renderers) into ``-o`` (default
results/hardcases), then prints the tables of that store (``harness.publish.hardcases``).
"""
from __future__ import annotations

import argparse
import sys


def main(argv=None) -> int:
    from harness.errors import UserError

    ap = argparse.ArgumentParser(prog="python -m harness.hardcases_report", description=__doc__.splitlines()[0])
    ap.add_argument("--store", help="tabulate this store of configs/hardcases.yaml instead of running")
    ap.add_argument("--renderer", action="append", help="renderer name (repeatable; default the suite's)")
    ap.add_argument("--case", action="append", help="case name (repeatable; default all)")
    ap.add_argument("-o", "--output", default="results/hardcases", help="store to run into")
    args = ap.parse_args(argv)
    try:
        if not args.store:
            from harness import cli

            run = ["run", "hardcases", "-q", "-o", args.output]
            run += sum((["--scene", c] for c in args.case or []), [])
            run += sum((["--renderer", r] for r in args.renderer or []), [])
            code = cli.main(run)
            if code == 2:
                return code
        from harness.publish.hardcases import store_table

        print(store_table(args.store or args.output))
    except UserError as exc:
        print(f"raybench: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
