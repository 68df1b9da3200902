"""Verdicts on raybench's CPU speed targets from repeated runs of ``bench_bvh.py``: each target's
ratio in every run, their median, a confidence interval of that median, and a verdict.

Why a script, not a suite: it re-judges the raw files earlier script runs wrote (reports/bvh/raw);
new verdicts come from configs/targets.yaml and raybench targets.

    python benchmarks/bench_targets.py run [--runs 5] [--build] [--raw-dir DIR] [--json OUT]
                                           [--mesh ...] [--size 512] [--repeats 30] [--settle 0.5]
                                           [--sections throughput,occluded,build] [--triangles N]
    python benchmarks/bench_targets.py judge FILE.json [FILE.json ...] [--json OUT] [--max-steal 0.05]

``run`` starts ``bench_bvh.py throughput`` and ``bench_bvh.py occluded`` (and ``build`` with
``--build``; ``--sections`` names them outright, e.g. ``build`` alone) in a fresh process each,
alternately, ``--runs`` times, and keeps every run's raw file; ``judge`` reads raw files
written earlier by ``bench_bvh.py --json`` (those in ``reports/bvh/raw``, say), so every
verdict can be made again from stored runs.

Why a verdict from several runs: on a shared machine one run's ratio lands on either side of a
target from one run to the next, for unchanged code, so a single run is one sample. The median
over runs is judged by the distribution-free interval of ``scipy.stats.quantile_test`` (order
statistics, a sign-test interval: it assumes nothing of how the ratios are distributed, which on
a drifting machine they are not in any known way). A percentile bootstrap was not used: with
five to ten runs its intervals are known to come out too narrow. Verdicts: ``met`` when the
interval lies at or above the target, ``missed`` when it lies below, ``undecided`` when it
straddles the target, or when there are too few runs for the confidence asked (five for 90 %,
six for 95 %).

CPU steal: each run records the share of CPU time the hypervisor took during its timed blocks
(``harness.run.machine.StealMeter``), and the verdicts print it per run. On a shared virtual
machine it is what moves a run's speeds most without any change of code, and it does not show in
the load average. ``--max-steal`` leaves out the runs above it, a rule to be set before the
runs are seen.

Each run is a fresh process, as the targets are defined per run and a Mitsuba call slows the
work that follows it in the same process (``reports/bvh/BVH_RUN.md``).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# (name, section of a bench_bvh raw file, key path in it, target, what it compares)
TARGETS = [
    ("bvh_over_kd", "throughput", ("bvh_over_kd",), 1.0,
     "best bvh-cpu / kd-cpu SAH, camera rays, all threads"),
    ("bvh_over_mitsuba", "throughput", ("bvh_over_mitsuba",), 1.0,
     "best bvh-cpu / Mitsuba llvm_ad_rgb, resident camera rays, all threads"),
    ("kd_over_embree", "occluded", ("kd_over_embree",), 0.8,
     "kd-cpu SAH / Embree, shadow rays"),
    ("bvh_over_embree", "occluded", ("bvh_over_embree",), 0.8,
     "best bvh-cpu / Embree, shadow rays"),
    ("build_speedup_w2", "build", ("speedup_w2",), 3.0,
     "SAH KD build time / bvh-cpu w2 build time"),
]

# ratios reported beside the targets, judged against none: Embree inside Mitsuba (llvm_ad_rgb
# ray_test, native threads) is the stronger Embree, and on machines of many cores the fair
# all-thread one (benchmarks/bench_bvh.py)
INFORMATIVE = [
    ("kd_over_mitsuba_test", ("kd_over_mitsuba",), "kd-cpu SAH / Mitsuba ray_test (Embree inside), shadow rays"),
    ("bvh_over_mitsuba_test", ("bvh_over_mitsuba",),
     "best bvh-cpu / Mitsuba ray_test (Embree inside), shadow rays"),
]
# (section of per-thread-count rows, ratio key, its target where the count is all the run's CPUs)
PER_THREAD = [
    ("throughput_threads", "bvh_over_mitsuba", 1.0, "best bvh-cpu / Mitsuba"),
    ("occluded_threads", "kd_over_embree", 0.8, "kd-cpu SAH / Embree, shadow rays"),
    ("occluded_threads", "bvh_over_embree", 0.8, "best bvh-cpu / Embree, shadow rays"),
]


class TargetsError(Exception):
    """A user mistake, printed as one line."""


def _dig(d: dict, path):
    for k in path:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d if isinstance(d, (int, float)) and math.isfinite(d) else None


def ratios_of(raw: dict) -> dict:
    """Every target ratio one bench_bvh raw file holds: the fixed targets above, the
    informative ones, and the per-thread-count ratios of PER_THREAD (a target where that count
    is all the run's CPUs, informative otherwise)."""
    out = {}
    for name, section, path, target, what in TARGETS:
        v = _dig(raw.get(section) or {}, path)
        if v is not None:
            out[name] = (v, target, what)
    for name, path, what in INFORMATIVE:
        v = _dig(raw.get("occluded") or {}, path)
        if v is not None:
            out[name] = (v, None, what)
    cpus = raw.get("cpu_count")
    for section, key, target, what in PER_THREAD:
        for nt, rows in sorted((raw.get(section) or {}).items(), key=lambda kv: int(kv[0])):
            v = _dig(rows, (key,))
            if v is not None:
                all_cpus = cpus is not None and int(nt) >= cpus
                out[f"{key}_{nt}t"] = (v, target if all_cpus else None, f"{what}, {nt} thread(s)")
    return out


def min_runs(confidence: float) -> int:
    """Fewest runs whose [min, max] interval of the median reaches ``confidence``: the median
    lies outside it with probability 2 / 2^n."""
    return math.ceil(math.log2(2.0 / (1.0 - confidence)))


def judge_one(values, target, confidence: float) -> dict:
    """Median, interval and verdict for one target's per-run ratios (module docstring)."""
    from scipy.stats import quantile_test

    vals = sorted(float(v) for v in values)
    med = statistics.median(vals)
    low = high = float("nan")
    if len(vals) >= min_runs(confidence):
        ci = quantile_test(vals, q=med, p=0.5).confidence_interval(confidence)
        low, high = float(ci.low), float(ci.high)
    if target is None:
        verdict = "(no target)"
    elif math.isnan(low):
        verdict = f"undecided ({len(vals)} runs; {min_runs(confidence)} needed)"
    elif low >= target:
        verdict = "met"
    elif high < target:
        verdict = "missed"
    else:
        verdict = "undecided"
    return {"values": vals, "median": med, "low": low, "high": high, "target": target,
            "runs": len(vals), "verdict": verdict}


def steal_of(raw: dict) -> float | None:
    """The largest share of CPU time the hypervisor took during any timed section of a run
    (``steal_frac`` of its throughput and occluded rounds, per-thread ones included); None for
    raw files from before it was recorded, or off Linux."""
    vals = []
    for sec in ("throughput", "occluded"):
        blocks = [raw.get(sec) or {}] + list((raw.get(f"{sec}_threads") or {}).values())
        vals += [b["steal_frac"] for b in blocks
                 if isinstance(b, dict) and isinstance(b.get("steal_frac"), (int, float))]
    return max(vals) if vals else None


def select(raws: list[dict], max_steal: float | None) -> tuple[list[dict], str]:
    """The runs judged, and a line saying what each run's CPU steal was and which were left out:
    with ``max_steal``, runs timed under more steal than that (their speeds measure the host's
    other guests; a rule declared before judging, not a choice of runs after it). Runs that
    recorded no steal are kept and counted as such."""
    steals = [steal_of(r) for r in raws]
    known = sorted(x for x in steals if x is not None)
    line = f"# CPU steal per run: {', '.join(f'{x:.0%}' for x in known) or 'none recorded'}"
    if len(known) < len(raws):
        line += f" ({len(raws) - len(known)} run(s) recorded none)"
    if max_steal is None:
        return raws, line
    kept = [r for r, x in zip(raws, steals) if x is None or x <= max_steal]
    line += f"; {len(raws) - len(kept)} of {len(raws)} left out (more than {max_steal:.0%})"
    return kept, line


def judge(raws: list[dict], confidence: float) -> dict:
    per = {}
    for raw in raws:
        for name, (v, target, what) in ratios_of(raw).items():
            per.setdefault(name, {"target": target, "what": what, "values": []})["values"].append(v)
    return {name: {"what": p["what"], **judge_one(p["values"], p["target"], confidence)}
            for name, p in per.items()}


def table(verdicts: dict, confidence: float) -> str:
    lines = [f"| target | ratios per run | median | {confidence:.0%} interval | needed | verdict |",
             "|---|---|---:|---|---:|---|"]
    for name, v in verdicts.items():
        ci = "–" if math.isnan(v["low"]) else f"{v['low']:.2f}–{v['high']:.2f}"
        need = "–" if v["target"] is None else f"≥ {v['target']:g}"
        vals = ", ".join(f"{x:.2f}" for x in v["values"])
        lines.append(f"| {v['what']} | {vals} | {v['median']:.2f} | {ci} | {need} | {v['verdict']} |")
    return "\n".join(lines)


def load(paths) -> list[dict]:
    raws = []
    for p in map(Path, paths):
        if not p.is_file():
            raise TargetsError(f"no such file {p}: give raw JSON files written by bench_bvh.py --json")
        try:
            raw = json.loads(p.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise TargetsError(f"{p} is not JSON ({e}): give raw files written by bench_bvh.py --json")
        if not isinstance(raw, dict) or not ratios_of(raw):
            raise TargetsError(f"{p} holds no bench_bvh ratio (sections throughput, occluded, build): "
                               "give raw files written by bench_bvh.py --json")
        raws.append(raw)
    return raws


SECTIONS = ("throughput", "occluded", "build")


def sections(args) -> list[str]:
    """The bench_bvh.py sections a ``run`` starts, in SECTIONS order: ``--sections`` where
    given, else throughput and occluded, with build added by ``--build``."""
    if args.sections is None:
        return ["throughput", "occluded"] + (["build"] if args.build else [])
    asked = [x.strip() for x in args.sections.split(",") if x.strip()]
    bad = [x for x in asked if x not in SECTIONS]
    if bad or not asked:
        raise TargetsError(f"--sections {args.sections!r}: give some of {', '.join(SECTIONS)}, "
                           "comma-separated")
    return [x for x in SECTIONS if x in asked or (x == "build" and args.build)]


def run(args) -> list[dict]:
    raw_dir = Path(args.raw_dir) if args.raw_dir else Path(tempfile.mkdtemp(prefix="bench_targets_"))
    raw_dir.mkdir(parents=True, exist_ok=True)
    kinds = sections(args)
    common = ["--widths", "2", "--size", str(args.size), "--repeats", str(args.repeats),
              "--settle", str(args.settle)] + (["--mesh", args.mesh] if args.mesh else [])
    if args.triangles:
        common += ["--triangles", str(args.triangles)]
    raws = []
    for i in range(1, args.runs + 1):
        for kind in kinds:
            out = raw_dir / f"{kind}_{i}.json"
            extra = ["--threads", args.threads] if kind != "build" and args.threads else []
            cmd = [sys.executable, str(ROOT / "benchmarks" / "bench_bvh.py"), kind, *common, *extra,
                   "--json", str(out)]
            print(f"# run {i}/{args.runs}: {kind}", flush=True)
            done = subprocess.run(cmd, capture_output=True, text=True)
            if done.returncode != 0:
                tail = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["no output"]
                raise TargetsError(f"bench_bvh.py {kind} failed (exit {done.returncode}): {tail[0]}")
            raws.append(json.loads(out.read_text()))
    print(f"# raw files in {raw_dir}")
    return raws


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    r = sub.add_parser("run", help="run bench_bvh.py several times, then judge")
    r.add_argument("--runs", type=int, default=5)
    r.add_argument("--build", action="store_true", help="also run the build section (slow: 10^6 triangles)")
    r.add_argument("--sections", help="comma-separated bench_bvh.py sections to run (throughput, occluded, "
                                      "build); default throughput,occluded (+ build with --build)")
    r.add_argument("--triangles", type=int, help="build section: the blob's triangles (bench_bvh.py default 10^6)")
    r.add_argument("--raw-dir", help="keep each run's raw file here (default: a temporary folder)")
    r.add_argument("--mesh")
    r.add_argument("--size", type=int, default=512)
    r.add_argument("--repeats", type=int, default=30)
    r.add_argument("--settle", type=float, default=0.5)
    r.add_argument("--threads", default="1,2", help="bench_bvh.py --threads, for the throughput and "
                                                    "occluded sections ('' for none)")
    j = sub.add_parser("judge", help="judge raw files written by bench_bvh.py --json")
    j.add_argument("files", nargs="+")
    for p in (r, j):
        p.add_argument("--confidence", type=float, default=0.9)
        p.add_argument("--max-steal", type=float, default=None,
                       help="leave out runs timed under more than this share of CPU steal (e.g. 0.05)")
        p.add_argument("--json", help="write the verdicts here")
    args = ap.parse_args(argv)
    try:
        if not 0.5 <= args.confidence < 1.0:
            raise TargetsError(f"--confidence {args.confidence} is outside [0.5, 1): give e.g. 0.9")
        if args.what == "run" and args.runs < 1:
            raise TargetsError(f"--runs {args.runs}: give at least 1 (5 for a 90 % interval)")
        if args.max_steal is not None and not 0.0 <= args.max_steal < 1.0:
            raise TargetsError(f"--max-steal {args.max_steal} is outside [0, 1): give e.g. 0.05")
        raws = run(args) if args.what == "run" else load(args.files)
        raws, steal_line = select(raws, args.max_steal)
        if not raws:
            raise TargetsError(f"every run was timed under more than {args.max_steal:.0%} CPU steal: "
                               "nothing left to judge; run again when the host is quieter")
    except TargetsError as e:
        print(f"bench_targets: {e}", file=sys.stderr)
        return 2
    print(steal_line)
    verdicts = judge(raws, args.confidence)
    print(table(verdicts, args.confidence))
    if args.json:
        Path(args.json).write_text(json.dumps({"argv": sys.argv, "cpu_count": os.cpu_count(),
                                               "confidence": args.confidence, "max_steal": args.max_steal,
                                               "steal": steal_line, "verdicts": verdicts},
                                              indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
