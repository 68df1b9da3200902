"""``python -m harness.probe NAME``: print one renderer's availability as one JSON line.

Run by ``harness.registry.probe`` in a subprocess, so a backend that aborts the process (LLVM,
OpenCL drivers) only makes this child die.
"""
import dataclasses
import json
import sys

from harness import registry


def main() -> None:
    # The real stdout is kept for the answers: a plugin that prints at import (or replaces
    # sys.stdout) cannot mix its output into them.
    out = sys.stdout
    sys.stdout = sys.stderr
    avail = registry.probe_in_process(sys.argv[1],
                                      on_imported=lambda: print(json.dumps({"imported": True}), file=out,
                                                                flush=True))
    print(json.dumps(dataclasses.asdict(avail)), file=out, flush=True)


if __name__ == "__main__":
    main()
