"""``python -m harness.probe NAME``: print one renderer's availability as one JSON line.

Run by ``harness.registry.probe`` in a subprocess, so a backend that aborts the process (LLVM,
OpenCL drivers) only makes this child die.
"""
import dataclasses
import json
import sys

from harness import registry


def main() -> None:
    avail = registry.probe_in_process(sys.argv[1])
    print(json.dumps(dataclasses.asdict(avail)), flush=True)


if __name__ == "__main__":
    main()
