"""The store's column table as a document: ``python -m harness.store.schema > docs/schema.md``.

Every column of ``harness.store.results.COLUMNS`` with its type, its unit, the phase of a cell it
measures and the clock that timed it. Type and meaning come from the column table itself; unit,
phase and clock follow from the column's name by the rules below (``_s`` seconds, ``traverse_``
the traversal phase on the renderer's clock, ...), with the few exceptions named. The test
``tests/harness/test_schema.py`` fails when docs/schema.md differs from what this prints, so a
column cannot be added to the store without the document.
"""
from __future__ import annotations

import pyarrow as pa

from harness.store import results

# (prefix or exact name, phase): first match wins
PHASES = [
    ("build_extra", "build"), ("build_", "build"),
    ("transfer_s", "transfer (rays in, results out)"),
    ("traverse_", "traverse (rays already in the renderer's memory)"),
    ("trace_", "trace (end to end: numpy rays in, numpy results out)"),
    ("intersect_s", "trace: camera rays"), ("occluded_s", "trace: shadow rays"),
    ("mrays_per_s", "trace (end to end)"),
    ("render_s", "render pass (shared pipeline)"), ("pipeline_s", "render pass: shadow rays + shading"),
    ("compile_s", "first call and build (JIT / kernel compilation)"),
    ("wall_s", "the whole cell process"), ("peak_rss_bytes", "the whole cell process"),
    ("peak_rss_scene_bytes", "scene (made or loaded)"), ("peak_rss_build_bytes", "build"), ("scene_made", "scene (made or loaded)"),
    ("steal_frac", "timed repeats"), ("others_cpu_frac", "timed repeats"), ("load_per_core", "timed repeats"),
    ("noisy", "timed repeats"), ("noise_reason", "timed repeats"),
    ("nodes_per_ray", "counters (an untimed call)"), ("tris_per_ray", "counters (an untimed call)"),
    ("boxes_per_ray", "counters (an untimed call)"),
    ("energy_", "energy (back-to-back traversals after the timed repeats)"),
    ("power_w", "energy (back-to-back traversals after the timed repeats)"),
    ("rays_per_joule", "energy (back-to-back traversals after the timed repeats)"),
    ("idle_power_w", "energy (sleep just before those traversals)"),
    ("accel_bytes", "build"), ("nodes", "build"), ("leaves", "build"), ("empty_leaves", "build"),
    ("max_depth", "build"), ("mean_leaf_tris", "build"), ("tri_refs", "build"),
]
AGREEMENT = ("n_rays", "hit_mismatch", "false_", "leak", "closest_mismatch", "prim_", "t_rel_", "nan_count",
             "occ_mismatch", "occ_false_", "psnr", "flip_", "max_abs_err", "lod_psnr", "lod_flip_mean", "wrong")
DEVICE_OR_HOST = "traverse_clock's: the renderer's device clock where it has one, else the host's"
CLOCKS = {
    "traverse_wall_s": "host (time.perf_counter around the calls)",
    "traverse_kernel_s": "the renderer's kernel clock (OpenCL profiling events, Dr.Jit kernel history)",
    "traverse_clock": "names the clock of traverse_s",
    "energy_j": "the device's energy counter (energy_source)", "power_w": "energy counter / host wall time",
    "rays_per_joule": "the device's energy counter (energy_source)", "idle_power_w": "energy counter / host wall time",
}
ENERGY_METHOD = """
## Energy: the method

`energy_j`, `power_w`, `rays_per_joule` and `idle_power_w` come from a cumulative energy counter
(`harness.run.energy`), chosen by where the renderer traverses (`Renderer.device_kind()`):

- **GPU**: NVML's total-energy counter of the GPU (`nvmlDeviceGetTotalEnergyConsumption`, mJ;
  Volta and later; `pip install 'raybench[energy]'` for nvidia-ml-py). It covers the GPU alone: a
  GPU cell's host work draws CPU power that its figure does not hold.
- **CPU**: the RAPL package zones under `/sys/class/powercap` (`intel-rapl:N/energy_uj`, the
  top-level zones only, wraps at `max_energy_range_uj` unwound). Often readable by root only.
- After the timed repeats, the counter is read over half a second of sleep (`idle_power_w`), then
  around K back-to-back traversals of the cell's rays, already in the renderer's memory as for
  `traverse_s`, lasting at least `energy_min_s` (suite key, default 1 s; one launch is shorter
  than the counters' update interval). `energy_j` is the difference over K, the joules of one
  traversal; `power_w` the difference over the calls' wall time; `rays_per_joule` the
  traversal's rays over `energy_j`. Rows stored by raybench before this rule (commit `a90f492`)
  read the counter around end-to-end traces (rays in and results out) instead.
- Idle power is stored beside the figures and never subtracted from them.
- A traversal slower than 5 s is not repeated for its energy (it would stretch the cell towards
  its timeout), and a counter that fails mid-read leaves the cell ok: both give nulls with the
  reason. The GPU read is NVML's index of CUDA's device 0 (`CUDA_VISIBLE_DEVICES`' first index).
- Without a readable counter every energy column is null and `energy_reason` says why and the
  fix; `energy: false` in a suite skips the measurement.
"""


def _starts(name: str, prefixes) -> bool:
    return any(name == p or (p.endswith("_") and name.startswith(p)) for p in prefixes)


def phase_of(name: str) -> str:
    for prefix, phase in PHASES:
        if name == prefix or (prefix.endswith("_") and name.startswith(prefix)):
            return phase
    if _starts(name, AGREEMENT):
        return "agreement with the reference"
    return "identity and outcome"


def unit_of(name: str, typ: pa.DataType) -> str:
    if name.endswith("_mrays_per_s") or name == "mrays_per_s":
        return "Mrays/s"
    if name.endswith("_samples_s"):
        return "s, one per repeat"
    if name.endswith("_s"):
        return "s"
    if name.endswith("_bytes"):
        return "bytes"
    if name == "energy_j":
        return "J"
    if name.endswith("power_w"):
        return "W"
    if name == "rays_per_joule":
        return "rays/J"
    if name.endswith("psnr"):
        return "dB"
    if name.startswith("flip") or name.startswith("lod_flip"):
        return "FLIP (0–1)"
    if name.startswith("t_rel_"):
        return "relative error"
    if name == "offset_extent":
        return "ratio (distance over diagonal)"
    if typ == pa.float64() and (name.endswith("_frac") or _starts(name, AGREEMENT) or name == "traverse_spread"):
        return "fraction"
    if typ == pa.int64():
        return "count"
    if typ == pa.bool_():
        return "true / false"
    if typ == pa.float64():
        return "number"
    return "text"


def clock_of(name: str, typ: pa.DataType) -> str:
    if name in CLOCKS:
        return CLOCKS[name]
    timed = name.endswith("_s") or name.endswith("_samples_s")
    if name.startswith("traverse_") and timed:
        return DEVICE_OR_HOST
    if timed:
        return "host (time.perf_counter)"
    return "–"


def _type(typ: pa.DataType) -> str:
    return {pa.string(): "string", pa.float64(): "float64", pa.int64(): "int64", pa.bool_(): "bool"}.get(
        typ, "list<float64>" if pa.types.is_list(typ) else str(typ))


def markdown() -> str:
    lines = [
        "# The results store's columns",
        "",
        "`cells.parquet` holds one row per cell and run (`raybench show STORE --format json` prints them).",
        f"Schema version {results.SCHEMA_VERSION}. Generated by `python -m harness.store.schema > docs/schema.md`",
        "from `harness.store.results.COLUMNS`; `tests/harness/test_schema.py` fails when the two differ.",
        "",
        "Phase: which part of a cell's work the column measures (build, traverse, trace, the render pass,",
        "counters, agreement). Clock: what timed it. `traverse_*` times are on the clock `traverse_clock`",
        "names, so compare them only between rows of the same clock (the reports do).",
        "",
        "| column | type | unit | phase | clock | meaning |",
        "|---|---|---|---|---|---|",
    ]
    for name, (typ, meaning) in results.COLUMNS.items():
        cells = [f"`{name}`", _type(typ), unit_of(name, typ), phase_of(name), clock_of(name, typ),
                 meaning.replace("|", "/")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n" + ENERGY_METHOD


if __name__ == "__main__":
    import sys

    sys.stdout.write(markdown())
