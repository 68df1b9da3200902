"""The results store: what the runner writes and every later stage reads.

Layout of a store folder (``results/<suite>/`` by default)::

    cells.parquet                   one row per cell, append-only, every run of the suite
    runs/<run_id>.json              one file per run: machine, versions, suite hash, timestamps, status
    images/<run_id>/<cell_id>.png   the cell's image (8-bit sRGB) + .npy (linear float32) + _flip maps;
                                    per run, so a row's image is the one its run wrote
    cache/<scene_key>/scene/        the built scene: one .npy per array and meta.json (never a pickle)
    cache/<scene_key>/reference-*.npz  per-scene reference data (hits, shadow rays, image) shared by cells
    .run.lock                       the run lock (harness.store.lock): who is writing the store

``scene_key`` is the scene's content key (harness.run.scene_cache): a mesh replaced under its
old path, or a generator changed by a commit, gets a new one. Older stores keep their flat
``images/<cell_id>.png``; the rows say where each image is.

Choices and reasons:
- Append-only and atomic: each cell's row is appended by rewriting the table to a temporary
  file in the same folder and ``os.replace``-ing it over ``cells.parquet``. A killed run loses at
  most the cell in flight; a half-written temporary file is never read (only ``cells.parquet``
  is) and stale ones are removed by the next write. Rewriting is O(rows) per cell, fine for
  the hundreds of cells a suite has, and keeps one self-describing file.
- Versioned like asv's ``Results.api_version``: ``schema_version`` lives in the Parquet
  metadata; ``load`` upgrades older stores in memory through ``MIGRATIONS`` (one function per
  old version) and the next append writes the current version. A store from a newer raybench is
  refused with a one-line error.
- A new column whose null means "does not apply" (``lod`` and its companions: the scene is not
  a level of detail) or "was not measured then" (``leak``, ``closest_mismatch``: older rows
  cannot be recomputed without their hits, which the store does not keep) needs no migration:
  ``load`` gives older stores every documented column, null. A migration is for a column whose old rows need a value, or a changed meaning.
- A row of a failed cell keeps ``status`` and ``error`` (asv ``runner.fail_benchmark``): results
  are never lost, only marked.
- Appends take an advisory lock (``.lock`` beside the table), so two writers appending to one
  store at once keep both their rows; a whole run also holds the store's run lock
  (``harness.store.lock``), so a second run into the store stops before any work.
- Every write goes through ``harness.store.safe_io``: a temporary file in the same folder,
  ``os.replace``-d over the target, so a symlink planted at a store's file is replaced rather
  than followed, a full disk leaves no half-written file, and files honour the umask.
- A store that cannot be read (a truncated or overwritten ``cells.parquet``, a Parquet file that
  is not a raybench table, a run record that is not JSON) is one ``UserError`` naming the file
  and the fix, from every command that reads it (``check`` is the up-front form a run uses).
- Several runs of one suite append rows with the same ``cell_id`` and different ``run_id``;
  ``latest`` keeps the most recent row per cell for reports that want one.

``COLUMNS`` documents every column (name -> (arrow type, meaning)).
"""
from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from harness.errors import UserError
from harness.store import safe_io

SCHEMA_VERSION = 4
META_KEY = b"raybench.schema_version"
CELLS = "cells.parquet"
STATUSES = ("ok", "failed", "crashed", "timeout", "skipped", "unavailable", "lost")

_S, _F, _I, _B = pa.string(), pa.float64(), pa.int64(), pa.bool_()
_L = pa.list_(pa.float64())

COLUMNS: dict[str, tuple[pa.DataType, str]] = {
    # identity
    "suite": (_S, "suite name (YAML 'suite')"),
    "scene": (_S, "scene name; decimated scenes are '<name>-<target>', levels of detail '<name>@lod<fraction>' "
                  "(the full level keeps '<name>')"),
    "scene_source": (_S, "where the triangles came from: 'generator:<g>', 'file:<path>', 'fallback:<g>'"),
    "triangles": (_I, "triangle count of the scene as traced"),
    "degenerate_f32": (_I, "triangles with a non-zero area in the scene's float64 source and a zero one in the "
                           "float32 vertices every renderer traces (scenes.validate); 0 when the source is "
                           "float32. Null in rows stored before it was counted"),
    "offset_extent": (_F, "distance of the scene's bounding-box centre from the origin over the box's diagonal: "
                          "float32 keeps about 24 bits of a coordinate, so at 1e4 the corners keep about 10 bits "
                          "of their place within the mesh. Null in rows stored before it was measured"),
    "renderer": (_S, "renderer name from the registry"),
    "label": (_S, "display label: the YAML 'label' or '<renderer>[k=v,...]' of the swept params"),
    "params": (_S, "JSON of the full validated parameters (defaults filled)"),
    "role": (_S, "'reference' for the cell whose hits define agreement and shadow rays, else 'cell'"),
    "ray_set": (_S, "the rays the cell traced: 'primary' (camera rays and their shadow rays) or a suite "
                    "ray set's kind ('vertices', 'edges', 'grazing', 'random', 'ao'; harness.run.raysets)"),
    "cell_id": (_S, "stable hash of the cell definition (suite, scene, renderer, params, rays, repeats)"),
    "run_id": (_S, "the run that produced the row; runs/<run_id>.json describes it"),
    "machine": (_S, "short machine label (CPU model / cores)"),
    "machine_id": (_S, "fingerprint of the machine that ran the cell (harness.run.machine.fingerprint: host, "
                       "CPU, cores, memory, GPUs); its facts are runs/<run_id>.json 'machines'[id]. Null in "
                       "rows stored before it existed"),
    "device": (_S, "what the renderer ran on (its BuildInfo.extra['device'], probe detail or capability)"),
    "status": (_S, "ok | failed | crashed | timeout | skipped | unavailable | lost (its Dask worker died, "
                   "twice)"),
    "error": (_S, "one line: why the cell is not ok (empty when ok)"),
    "notes": (_S, "non-fatal remarks, e.g. why agreement columns are null"),
    "wrong": (_B, "the cell ran (status ok) but its answers cannot be shipped: NaN rays, or hit/miss or "
                  "occlusion mismatch against the reference above the suite's tolerance "
                  "(harness.analyze.quality); never fastest, never in a Pareto set. Null when the "
                  "cell did not run ok and in rows stored before it was judged"),
    "wrong_reason": (_S, "why the cell is wrong, one line; null when it is not"),
    "stderr_tail": (_S, "last lines of the cell process's stderr"),
    "started_at": (_S, "UTC ISO time the cell started"),
    "wall_s": (_F, "wall seconds of the whole cell process (scene, build, timing, metrics)"),
    # rays
    "width": (_I, "image width in pixels"),
    "height": (_I, "image height in pixels"),
    "rays": (_I, "rays traced: primary rays (width * height), or the ray set's count"),
    "hits": (_I, "primary rays that hit something"),
    "shadow_rays": (_I, "shadow rays traced (the reference's set, shared by every renderer)"),
    "occluded": (_I, "shadow rays blocked"),
    # timing (seconds)
    "build_s": (_F, "acceleration-structure build, wall seconds measured by the harness: the median "
                    "of builds 2..build_repeats (the first pays JIT/kernel compilation), or the one "
                    "build when build_repeats is 1"),
    "build_compile_s": (_F, "the first build's extra cost over build_s (JIT/kernel compilation, cold "
                            "caches); null when build_repeats is 1"),
    "build_samples_s": (_L, "every build's wall seconds, in order (the first one included)"),
    "build_repeats": (_I, "builds per cell (YAML build_repeats)"),
    "measure": (_S, "how repeats were taken: 'rounds' (interleaved with the scene's other cells) or "
                    "'cells' (one cell at a time)"),
    "trace_s": (_F, "median over repeats of intersect(primary) + occluded(shadow), end to end: numpy "
                    "rays in, numpy results out"),
    "traverse_s": (_F, "median over repeats of the traversal alone: intersect + occluded on rays already "
                       "in the renderer's memory, results left there (equals trace_s for renderers "
                       "that trace numpy arrays)"),
    "transfer_s": (_F, "median over repeats of trace minus traverse_wall: rays into the renderer's "
                       "memory and results back (0 for renderers that trace numpy arrays)"),
    "traverse_wall_s": (_F, "median over repeats of the traversal calls timed by the host clock (launch "
                            "and synchronisation included); equals traverse_s where traverse_clock is "
                            "'host'"),
    "traverse_clock": (_S, "the clock of traverse_s: 'device' (the renderer's own, e.g. OpenCL "
                           "profiling events: the kernels alone) or 'host' (wall time of the calls)"),
    "traverse_kernel_s": (_F, "median over repeats of the renderer's kernels alone, by their own clock "
                              "(OpenCL profiling events, Dr.Jit's kernel history), also where "
                              "traverse_clock is 'host' (Mitsuba llvm_*: its kernels run on the host's "
                              "threads); null where the renderer has no such clock"),
    "traverse_intersect_s": (_F, "median over repeats of traverse_s's intersect(primary) part, on the same "
                                 "clock: the primary rays' traversal alone"),
    "traverse_occluded_s": (_F, "median over repeats of traverse_s's occluded(shadow) part, on the same "
                                "clock: the shadow rays' traversal alone (0 without shadow rays)"),
    "steal_frac": (_F, "fraction of the machine's CPU time its hypervisor took (/proc/stat steal) "
                       "during the cell's timed repeats: on a shared virtual machine, a cell timed "
                       "while others' work ran is slower without any change of its own. Null off "
                       "Linux and in rows stored before it was measured"),
    "noisy": (_B, "the cell's timed repeats broke a noise bound of harness.analyze.quality (spread, two "
                  "modes, CPU steal, other processes' CPU time, load average) even after extra repeats "
                  "up to the suite's max_repeats; its timings are less certain. Null in rows stored "
                  "before it was judged"),
    "noise_reason": (_S, "which noise bounds the cell broke, one line; null when quiet"),
    "traverse_spread": (_F, "interquartile range over median of the traverse samples"),
    "others_cpu_frac": (_F, "CPU time other processes used during the cell's timed repeats, as a fraction "
                            "of the machine's capacity (busy time in /proc/stat minus the cell "
                            "process's own); idle workers of the same round whose pools spin show here"),
    "load_per_core": (_F, "largest one-minute load average per core seen during the timed repeats"),
    "trace_samples_s": (_L, "every timed repeat's trace seconds, in order"),
    "traverse_samples_s": (_L, "every timed repeat's traverse seconds, in order"),
    "traverse_intersect_samples_s": (_L, "every timed repeat's traverse_intersect seconds, in order (round k is "
                                         "sample k: ratios between cells of one run pair them)"),
    "traverse_occluded_samples_s": (_L, "every timed repeat's traverse_occluded seconds, in order"),
    "intersect_s": (_F, "median intersect(primary) seconds"),
    "occluded_s": (_F, "median occluded(shadow) seconds"),
    "trace_min_s": (_F, "fastest repeat of trace"),
    "trace_iqr_s": (_F, "interquartile range of trace over repeats"),
    "render_s": (_F, "one full pass of the shared pipeline (intersect, shadow rays, occluded, shade)"),
    "mrays_per_s": (_F, "(rays + shadow_rays) / trace_s / 1e6, end to end"),
    "traverse_mrays_per_s": (_F, "(rays + shadow_rays) / traverse_s / 1e6: the structure's own speed"),
    "traverse_intersect_mrays_per_s": (_F, "rays / traverse_intersect_s / 1e6: the primary (or ray set's) rays' "
                                           "traversal speed alone; null in rows stored before"),
    "traverse_occluded_mrays_per_s": (_F, "shadow_rays / traverse_occluded_s / 1e6: the shadow rays' traversal "
                                          "speed alone; null without shadow rays and in rows stored before"),
    "pipeline_s": (_F, "the shared pipeline's own work: shadow-ray generation + shading on the cell's "
                       "hits, the median of pipeline_samples_s (one sample at the start of each of "
                       "the cell's turns); the render pass's one timing where none was taken"),
    "pipeline_samples_s": (_L, "every pipeline_s sample, in order; null in rows stored before"),
    "compile_s": (_F, "first call minus median warm trace (JIT/kernel compile), + BuildInfo.compile_s"),
    "repeats": (_I, "timed repetitions taken after warmup: the suite's repeats, more where a noisy cell "
                    "was given extra ones (up to max_repeats)"),
    "warmup": (_I, "untimed warmup calls"),
    # energy (harness.run.energy; the method is in docs/schema.md)
    "energy_j": (_F, "joules of one traversal of the cell's rays (primary + shadow, or the ray set's; already "
                     "in the renderer's memory, as traverse_s): the device's energy counter over "
                     "energy_calls back-to-back traversals, divided by them; idle power not subtracted; "
                     "null with energy_reason where no counter is readable"),
    "power_w": (_F, "the counter's joules over those traversals' wall seconds"),
    "rays_per_joule": (_F, "the traversal's rays / energy_j"),
    "idle_power_w": (_F, "the same counter over half a second of sleep just before the traversals"),
    "energy_calls": (_I, "back-to-back traversals the energy was read over (they last at least energy_min_s)"),
    "energy_source": (_S, "the counter: 'nvml:<GPU name>' or 'rapl:<package zones>'"),
    "energy_reason": (_S, "why the energy columns are null, and the fix; null when measured"),
    # memory and structure
    "peak_rss_bytes": (_I, "peak resident set size of the cell process (workers run with fixed malloc thresholds, "
                           "harness/run/environment.py: freed memory stays in the heap for reuse, so the peak can "
                           "exceed the live maximum where the heap fragments)"),
    "peak_rss_scene_bytes": (_I, "the cell process's peak resident set size once its scene was made (scene_made) "
                                 "or loaded from the store's cache; null in rows stored before"),
    "peak_rss_build_bytes": (_I, "the cell process's peak resident set size once its structure was built (scene "
                                 "included); peak_rss_bytes adds tracing and the render pass"),
    "scene_made": (_B, "true when this cell made the scene (generated or loaded the mesh) rather than reading "
                       "the store's scene cache"),
    "accel_bytes": (_I, "bytes of the acceleration structure (BuildInfo)"),
    "nodes": (_I, "structure nodes (BuildInfo)"),
    "leaves": (_I, "leaves (BuildInfo)"),
    "empty_leaves": (_I, "empty leaves (BuildInfo)"),
    "max_depth": (_I, "depth of the deepest leaf (BuildInfo)"),
    "mean_leaf_tris": (_F, "mean triangles per non-empty leaf (BuildInfo)"),
    "tri_refs": (_I, "triangle references in leaves (BuildInfo)"),
    "build_extra": (_S, "JSON of BuildInfo.extra"),
    # counters (the cell's rays: primary or the ray set's; untimed call)
    "nodes_per_ray": (_F, "mean nodes visited per ray (primary rays, or the ray set's; renderers with counters)"),
    "tris_per_ray": (_F, "mean triangles tested per ray (primary rays, or the ray set's; renderers with counters)"),
    "boxes_per_ray": (_F, "mean bounding-box (slab) tests per ray (primary rays, or the ray set's; renderers whose "
                          "structure tests boxes, Hits.boxes; null for the others and in rows stored before)"),
    # agreement with the reference (harness.analyze.metrics), on the cell's rays
    "n_rays": (_I, "rays compared, primary or the ray set's (harness.analyze.metrics.ray_agreement)"),
    "hit_mismatch": (_F, "fraction of the rays (primary or the ray set's) whose hit/miss differs from the reference"),
    "false_miss": (_F, "fraction of the rays: reference hit, renderer missed"),
    "false_hit": (_F, "fraction of the rays: reference missed, renderer hit"),
    "false_miss_edge": (_F, "fraction of the rays: false misses within edge_eps of an edge/vertex"),
    "leak": (_F, "fraction of the rays: reference hit, renderer missed that surface (no hit, or another "
                 "triangle farther along, not a tie): the ray went through it. Null in rows stored before "
                 "it was measured"),
    "closest_mismatch": (_F, "fraction of the rays whose closest hit differs from the reference beyond a tie "
                             "(false miss, false hit, or another triangle at another t). Null in rows "
                             "stored before it was measured"),
    "prim_mismatch": (_F, "fraction of rays both hit: different triangle at a different t"),
    "prim_tie": (_F, "fraction of rays both hit: different triangle at the same t (a tie, not an error)"),
    "t_rel_p50": (_F, "median relative t error where both hit"),
    "t_rel_p99": (_F, "99th percentile relative t error"),
    "t_rel_max": (_F, "largest relative t error"),
    "nan_count": (_I, "rays with non-finite output the contract forbids"),
    "occ_mismatch": (_F, "fraction of shadow rays whose occlusion differs from the reference"),
    "occ_false_block": (_F, "fraction of shadow rays: reference passes, renderer blocks"),
    "occ_false_pass": (_F, "fraction of shadow rays: reference blocks, renderer passes (leak)"),
    "psnr": (_F, "image PSNR against the reference image, dB"),
    "flip_mean": (_F, "mean FLIP error against the reference image"),
    "flip_q1": (_F, "FLIP first quartile"),
    "flip_median": (_F, "FLIP median"),
    "flip_q3": (_F, "FLIP third quartile"),
    "max_abs_err": (_F, "largest absolute linear-radiance difference"),
    # levels of detail (YAML scenes[].lod); null for other scenes
    "lod": (_F, "level of detail: the fraction of the full mesh's triangles asked of the decimation "
                "(1 for the full mesh; the traced count is 'triangles')"),
    "lod_of": (_S, "the scene entry a level of detail is made from; its full level is the scene named so"),
    "lod_psnr": (_F, "image PSNR against the full mesh's reference image (lod 1), dB"),
    "lod_flip_mean": (_F, "mean FLIP error against the full mesh's reference image (lod 1): what the "
                          "coarser mesh costs in the image"),
    # hard cases (configs/hardcases.yaml: generator "hardcase:NAME"), against the case's closed form
    # rather than the reference (harness.run.hardcases); null for other scenes
    "closed_leak": (_F, "hard case: fraction of the rays that must hit (closed form) that missed"),
    "closed_false_hit": (_F, "hard case: fraction of the rays that must miss (closed form) that hit"),
    "t_exact_rel_max": (_F, "hard case: largest relative error of t against the closed-form t"),
    "t_ideal_rel_p50": (_F, "hard case (far and scaled spheres): median relative t error against the "
                            "unrounded float64 mesh and rays (float32 storage loss plus arithmetic)"),
    "t_ideal_rel_p99": (_F, "hard case: 99th percentile of the same"),
    "acne_scale_aware": (_F, "shadow hard case: fraction of the scale-aware offset's shadow rays blocked "
                             "although the light is visible (shadow acne)"),
    "leak_scale_aware": (_F, "shadow hard case: fraction of the scale-aware offset's shadow rays that pass "
                             "although the plate blocks them"),
    "shadow_rays_scale_aware": (_I, "shadow hard case: shadow rays made with the scale-aware offset"),
    "acne_epsilon": (_F, "shadow hard case: as acne_scale_aware, for the fixed-epsilon offset"),
    "leak_epsilon": (_F, "shadow hard case: as leak_scale_aware, for the fixed-epsilon offset"),
    "shadow_rays_epsilon": (_I, "shadow hard case: shadow rays made with the fixed-epsilon offset"),
    "image": (_S, "image PNG path relative to the store folder"),
    "flip_map": (_S, "FLIP error map path relative to the store folder"),
}


def numeric_columns() -> set[str]:
    """The columns holding one number per row: what a ratio (a target's metric) can be taken of."""
    return {name for name, (typ, _) in COLUMNS.items() if typ in (_F, _I)}


# --------------------------------------------------------------------------- migrations


def _migrate_0_to_1(df: pd.DataFrame) -> pd.DataFrame:
    """Schema 0 (pre-release, no metadata): ``rays_per_s`` in rays/s, ``time_s`` for the trace
    median, ``mem_bytes`` for the structure size, no ``cell_id``/``role``/``scene_source``."""
    import hashlib

    df = df.rename(columns={"time_s": "trace_s", "mem_bytes": "accel_bytes"})
    if "rays_per_s" in df:
        df["mrays_per_s"] = df.pop("rays_per_s") / 1e6
    if "cell_id" not in df:
        key = df[["suite", "scene", "renderer", "params"]].astype(str).agg("|".join, axis=1)
        df["cell_id"] = key.map(lambda k: hashlib.sha256(k.encode()).hexdigest()[:16])
    for col, default in (("role", "cell"), ("scene_source", "unknown")):
        if col not in df:
            df[col] = default
    return df


def _migrate_1_to_2(df: pd.DataFrame) -> pd.DataFrame:
    """Schema 1 had no phase columns: its trace was end to end and one build was timed, so
    ``measure`` is 'cells' and ``build_repeats`` 1; traverse/transfer stay unknown (null)."""
    df = df.copy()
    if "measure" not in df:
        df["measure"] = "cells"
    if "build_repeats" not in df:
        df["build_repeats"] = 1
    return df


def _migrate_2_to_3(df: pd.DataFrame) -> pd.DataFrame:
    """Schema 2 had no ray sets: every cell traced the camera's rays, so ``ray_set`` is 'primary'."""
    df = df.copy()
    if "ray_set" not in df:
        df["ray_set"] = "primary"
    return df


def _migrate_3_to_4(df: pd.DataFrame) -> pd.DataFrame:
    """Schema 3 timed every traversal on the host: ``traverse_clock`` is 'host' and
    ``traverse_wall_s`` equals ``traverse_s`` wherever a traversal was timed."""
    df = df.copy()
    timed = df["traverse_s"].notna() if "traverse_s" in df else pd.Series(False, index=df.index)
    if "traverse_clock" not in df:
        df["traverse_clock"] = pd.Series([("host" if x else None) for x in timed], index=df.index, dtype=object)
    if "traverse_wall_s" not in df:
        df["traverse_wall_s"] = df["traverse_s"] if "traverse_s" in df else None
    return df


# version -> function upgrading a DataFrame of that version to version + 1.
MIGRATIONS = {0: _migrate_0_to_1, 1: _migrate_1_to_2, 2: _migrate_2_to_3, 3: _migrate_3_to_4}


def migrate(df: pd.DataFrame, version: int) -> pd.DataFrame:
    while version < SCHEMA_VERSION:
        df = MIGRATIONS[version](df)
        version += 1
    return df


# --------------------------------------------------------------------------- reading


def cells_path(root: str | Path) -> Path:
    """``root`` may be the store folder or its cells.parquet."""
    root = Path(root)
    return root if root.suffix == ".parquet" else root / CELLS


def schema_version(path: str | Path) -> int:
    meta = _read_schema(Path(path)).metadata or {}
    raw = meta.get(META_KEY, b"0")
    try:
        return int(raw)
    except ValueError:
        raise UserError(f"{path}: its raybench.schema_version is {raw[:40]!r}, not a number; the file was "
                        f"not written by raybench. {_UNREADABLE_FIX}") from None


# Columns every raybench store has had since its first schema (migrations start from them).
REQUIRED = ("scene", "renderer", "status")
_UNREADABLE_FIX = ("Restore it from a copy, or move it away (the next run starts a new store "
                   "there); raybench never repairs or deletes it")


def _unreadable(path: Path, exc: BaseException) -> UserError:
    why = " ".join(str(exc).split())[:160]
    return UserError(f"{path}: not a readable results table ({type(exc).__name__}: {why}); it is truncated, "
                     f"overwritten or not a raybench store. {_UNREADABLE_FIX}.")


def _read_schema(path: Path) -> pa.Schema:
    try:
        return pq.read_schema(path)
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise _unreadable(path, exc) from None


def _conform(df: pd.DataFrame) -> pd.DataFrame:
    """Every documented column present with its type, documented columns first."""
    for name, (typ, _) in COLUMNS.items():
        if name not in df:
            df[name] = pd.Series([None] * len(df), dtype=object)
        df[name] = _cast(df[name], typ)
    extra = [c for c in df.columns if c not in COLUMNS]
    return df[list(COLUMNS) + extra]


def _cast(s: pd.Series, typ: pa.DataType) -> pd.Series:
    if typ == _S:
        return s.astype(object).where(s.notna(), None)
    if typ == _I:
        return pd.to_numeric(s, errors="coerce").astype("Int64")
    if typ == _F:
        return pd.to_numeric(s, errors="coerce").astype("float64")
    if typ == _B:
        return s.astype(object).map(lambda v: None if v is None or v is pd.NA or (isinstance(v, float) and v != v)
                                    else bool(v)).astype("boolean")
    if typ == _L:
        return s.astype(object).map(lambda v: None if v is None or (not hasattr(v, "__len__") and pd.isna(v))
                                    else [float(x) for x in v])
    return s


def load(root: str | Path) -> pd.DataFrame:
    """All rows of a store as a DataFrame (migrated to the current schema, typed columns)."""
    path = cells_path(root)
    if not path.exists():
        raise UserError(f"{path}: no results store here. Run `raybench run CONFIG` first, or give the "
                        "folder that holds cells.parquet.")
    if not path.is_file():
        raise UserError(f"{path}: not a file; a store's cells.parquet is a Parquet file. Give the folder "
                        "that holds it.")
    version = schema_version(path)
    if version > SCHEMA_VERSION:
        raise UserError(f"{path}: schema_version {version} is newer than this raybench's "
                        f"({SCHEMA_VERSION}). Upgrade raybench to read it.")
    try:
        df = pq.read_table(path).to_pandas()
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise _unreadable(path, exc) from None
    missing = [c for c in REQUIRED if c not in df.columns]
    if missing:
        raise UserError(f"{path}: a Parquet table without the column {missing[0]!r} every raybench store "
                        f"has; it is not a raybench store. {_UNREADABLE_FIX}.")
    try:
        df = migrate(df, version)
    except KeyError as exc:  # an old schema's migration needs a column this table lacks
        raise UserError(f"{path}: schema_version {version} table without the column {exc.args[0]!r} its "
                        f"upgrade needs; it is not a raybench store. {_UNREADABLE_FIX}.") from None
    return _conform(df)


def check(root: str | Path) -> None:
    """Raise the UserError ``load`` would for an unreadable store (nothing when there is no
    store yet), and refuse a store whose folders are symbolic links: what a run checks before
    any work, so it never stops half way on a store it could not append to."""
    root = Path(root)
    path = cells_path(root)
    if path.exists() or path.is_symlink():
        load(path)
    for sub in ("runs", "images", "cache"):
        if (root / sub).exists() or (root / sub).is_symlink():
            safe_io.ensure_dir(root, sub)
    if (root / ".lock").is_symlink():
        raise UserError(f"{root / '.lock'}: is a symbolic link; a store's lock file must be its own. Remove it "
                        "and run again.")
    load_runs(root)


def latest(df: pd.DataFrame) -> pd.DataFrame:
    """The most recent row per cell_id (rows are stored in run order)."""
    return df.drop_duplicates("cell_id", keep="last").reset_index(drop=True)


# --------------------------------------------------------------------------- writing


def _to_table(df: pd.DataFrame) -> pa.Table:
    fields, arrays = [], []
    for name in df.columns:
        typ = COLUMNS[name][0] if name in COLUMNS else None
        col = df[name]
        if typ is None:  # undocumented column (e.g. a new metric): let arrow infer it
            arr = pa.array(col.astype(object).where(col.notna(), None).tolist())
        else:
            arr = pa.array(col.astype(object).where(col.notna(), None).tolist(), type=typ)
        fields.append(pa.field(name, arr.type))
        arrays.append(arr)
    schema = pa.schema(fields, metadata={META_KEY: str(SCHEMA_VERSION).encode()})
    return pa.Table.from_arrays(arrays, schema=schema)


def _write_atomic(table: pa.Table, path: Path) -> None:
    with safe_io.atomic_path(path) as tmp:
        pq.write_table(table, tmp)


def _remove_stale_temps(folder: Path) -> None:
    safe_io.remove_stale_temps(folder, CELLS)


def append(root: str | Path, rows: list[dict[str, Any]]) -> None:
    """Append ``rows`` (dicts of column -> value) to the store, atomically."""
    if not rows:
        return
    path = cells_path(root)
    safe_io.ensure_dir(path.parent)
    for row in rows:
        if row.get("status") not in STATUSES:
            raise ValueError(f"row status {row.get('status')!r} is not one of {STATUSES}")
        unknown = sorted(set(row) - set(COLUMNS))
        if unknown:  # a typo would otherwise become a new column of every later store
            raise ValueError(f"row column {unknown[0]!r} is not in the store's schema (COLUMNS); "
                             "document a new column there")
    new = _conform(pd.DataFrame(rows))
    # Two runs appending to one store must not lose each other's rows (read-modify-write):
    # an advisory lock serialises appends; readers never need it (os.replace is atomic).
    fd = os.open(path.parent / ".lock", os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, safe_io.file_mode())
    with os.fdopen(fd, "r+") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if path.exists():
            _remove_stale_temps(path.parent)
            df = _conform(pd.concat([load(path), new], ignore_index=True))
        else:
            df = new
        _write_atomic(_to_table(df), path)


def finished_cell_ids(root: str | Path) -> set[str]:
    """cell_ids that already have a row (any status): what ``--resume`` skips."""
    path = cells_path(root)
    if not path.exists():
        return set()
    return set(load(path)["cell_id"].dropna())


def write_run(root: str | Path, run_id: str, info: dict[str, Any]) -> Path:
    """Write (or rewrite) ``runs/<run_id>.json`` atomically."""
    folder = safe_io.ensure_dir(root, "runs")
    return safe_io.write_json(folder / f"{run_id}.json", info)


def load_runs(root: str | Path) -> dict[str, dict]:
    """run_id -> run.json contents for every run in the store (UserError naming a record that
    is not a JSON object: a run record is never silently dropped)."""
    folder = Path(root) / "runs"
    if not folder.is_dir():
        return {}
    out = {}
    for p in sorted(folder.glob("*.json")):
        try:
            info = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise UserError(f"{p}: not a readable run record ({type(exc).__name__}: "
                            f"{' '.join(str(exc).split())[:120]}). {_UNREADABLE_FIX}.") from None
        if not isinstance(info, dict):
            raise UserError(f"{p}: a run record must be a JSON object, got {type(info).__name__}. "
                            f"{_UNREADABLE_FIX}.")
        out[p.stem] = info
    return out
