"""How often the paired timing gate cries wolf, and the smallest slowdown it catches.

Why a script, not a suite: it measures the gate itself: planted slowdowns in throwaway commits,
the paired gate run many times.

    python benchmarks/gate_false_alarms.py aa [--runs 10]                   unchanged code, A/A
    python benchmarks/gate_false_alarms.py slow [--factors 1.1,1.2,1.5 --runs 3]
    python benchmarks/gate_false_alarms.py all --json reports/gate/false_alarms.json [--repeats 24]

``aa`` runs ``raybench gate --against HEAD --base-tree <this tree>`` on configs/gate.yaml
(kd-cpu and opencl-kd), i.e. the same code on both sides, ``--runs`` times in a row, and counts
runs that failed (a false alarm) and runs that flagged a cell before its re-run. ``slow`` runs the
same suite with the test-only ``busy`` renderer (tests/harness/gate_plugins.py: kd-cpu whose
head side re-traces ``work - 1`` of its rays) in place of the gated renderers, for each factor,
and counts the runs that failed (a detection). Both go through ``harness.run.paired.paired_gate``,
the function behind ``raybench gate --against``, re-run of flagged cells included.

Not collected by pytest: a run takes minutes and its figures depend on the machine's load, so it
is a measurement (see the report it writes), not a test.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))

from harness import registry  # noqa: E402
from harness.run.paired import paired_gate  # noqa: E402
from harness.run import config as cfg  # noqa: E402
from harness.run import paired  # noqa: E402


REPEATS = None  # --repeats: rounds per side instead of the suite's


def _suite(renderers: list[str]):
    suite = cfg.load_suite(ROOT / "configs" / "gate.yaml")
    data = suite.model_dump(mode="json")
    if REPEATS:
        data["repeats"] = REPEATS
    data["renderers"] = [{"name": "embree"}] + [{"name": r} for r in renderers]
    return cfg.Suite.model_validate({**data, "base_dir": suite.base_dir, "source": suite.source})


def _one(suite, head_params: dict, only) -> dict:
    base = paired.Side("base", ROOT, "A", threads=1)
    head = paired.Side("head", ROOT, "B", params=head_params, threads=1)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="raybench-aa-") as tmp:
        out = paired_gate(suite, base, head, Path(tmp), only)
    m = out.metrics[out.metrics["kind"] == "timing"]
    return {"passed": out.passed, "first_flagged": out.first_flagged, "wall_s": time.perf_counter() - t0,
            "timing": [{"cell": f"{r.scene}/{r.label}", "metric": r.metric, "ratio": r.ratio, "p": r.p,
                        "verdict": r.verdict} for r in m.itertuples()]}


def aa(runs: int) -> dict:
    suite = _suite(["kd-cpu", "opencl-kd"])
    rows = []
    for i in range(runs):
        r = _one(suite, {}, None)
        rows.append(r)
        ratios = ", ".join(f"{t['cell']} {t['metric']} {t['ratio']:.3f}" for t in r["timing"])
        print(f"A/A {i + 1}/{runs}: {'pass' if r['passed'] else 'FALSE ALARM'}, flagged first "
              f"{len(r['first_flagged'])}, {r['wall_s']:.0f} s; {ratios}", flush=True)
    return {"runs": rows, "false_alarms": sum(not r["passed"] for r in rows),
            "runs_with_a_rerun": sum(bool(r["first_flagged"]) for r in rows)}


def slow(factors: list[float], runs: int) -> dict:
    registry.register_extra("busy", "tests.harness.gate_plugins:Busy")
    suite = _suite(["busy"])
    out = {}
    for f in factors:
        rows = []
        for i in range(runs):
            r = _one(suite, {"busy": {"work": f}}, None)
            rows.append(r)
            ratios = ", ".join(f"{t['cell']} {t['metric']} {t['ratio']:.3f} {t['verdict']}" for t in r["timing"])
            print(f"work {f}: run {i + 1}/{runs}: {'detected' if not r['passed'] else 'missed'}, "
                  f"{r['wall_s']:.0f} s; {ratios}", flush=True)
        out[str(f)] = {"runs": rows, "detected": sum(not r["passed"] for r in rows)}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("what", choices=["aa", "slow", "all"])
    p.add_argument("--runs", type=int, default=None)
    p.add_argument("--factors", default="1.1,1.2,1.5")
    p.add_argument("--repeats", type=int, help="rounds per side (default: configs/gate.yaml's)")
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    global REPEATS
    REPEATS = args.repeats
    result = {"started_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
              "commit": paired.resolve("HEAD") or "", "loadavg_start": os.getloadavg()}
    if args.what in ("aa", "all"):
        result["aa"] = aa(args.runs or 10)
    if args.what in ("slow", "all"):
        result["slow"] = slow([float(x) for x in args.factors.split(",")], args.runs or 3)
    result["loadavg_end"] = os.getloadavg()
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1, default=float))
    if "aa" in result:
        print(f"A/A: {result['aa']['false_alarms']} false alarms in {len(result['aa']['runs'])} runs "
              f"({result['aa']['runs_with_a_rerun']} needed a re-run)")
    for f, r in result.get("slow", {}).items():
        print(f"work {f}: detected in {r['detected']} of {len(r['runs'])} runs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
