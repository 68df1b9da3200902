"""The hard cases' own checks, computed in the cell (``harness.run.cell``) of every
``generator: "hardcase:NAME"`` scene of ``configs/hardcases.yaml`` and stored as its columns.

Agreement with the suite's reference (the float64 ``oracle``) is the cell's usual agreement
columns (``leak``, ``false_hit``, ``nan_count``, ``t_rel_*``, ``occ_mismatch``). The cases also
know their answer in closed form, which judges the reference itself, so a wrong oracle shows as
oracle rows with non-zero closed-form columns:

- ``closed_form``: ``closed_leak`` misses among the case's ``must_hit`` rays (fraction of those),
  ``closed_false_hit`` hits among ``must_miss`` rays, ``t_exact_rel_max`` against the closed-form
  t, ``t_ideal_rel_p50/p99`` (far and scaled spheres) against the unrounded float64 mesh and rays,
  i.e. float32 storage loss plus arithmetic.
- ``shadow_rates`` (shadow cases): ``acne_<method>`` (blocked although the light is visible) and
  ``leak_<method>`` (passes although the plate blocks), fractions of that method's shadow rays,
  for both ``harness.pipeline.offset_origins`` methods, and ``shadow_rays_<method>``.

These once ran in a second loop of their own (a subprocess per renderer, its own column names)
beside ``raybench run``; that loop is gone, so the hard-case report is made from a store alone
(``python -m harness.hardcases_report``, ``harness.publish.hardcases``).
"""
from __future__ import annotations

import numpy as np

from harness.analyze import metrics
from harness import pipeline
from harness.contract import Hits, RayBatch
from scenes import hardcases

OFFSETS = pipeline.OFFSET_METHODS  # ("scale-aware", "epsilon")


def case_batch(case: hardcases.HardCase) -> RayBatch:
    """The case's rays as a RayBatch (copied, so a renderer that mutates rays cannot leak it)."""
    return RayBatch(*(np.array(a, copy=True) for a in case.rays))


def closed_form(case: hardcases.HardCase, hits: Hits) -> dict:
    e = case.expect
    hit = (hits.prim >= 0) & ~metrics.nan_rays(hits)
    out = {}
    mh = e.get("must_hit")
    out["closed_leak"] = float(np.mean(~hit[mh])) if mh is not None and mh.any() else float("nan")
    mm = e.get("must_miss")
    out["closed_false_hit"] = float(np.mean(hit[mm])) if mm is not None and mm.any() else float("nan")
    te = e.get("t_exact")
    if te is not None:
        k = ~np.isnan(te) & hit
        with np.errstate(invalid="ignore", divide="ignore"):
            rel = np.abs(hits.t[k].astype(np.float64) - te[k]) / np.abs(te[k])
        out["t_exact_rel_max"] = float(rel.max()) if k.any() else float("nan")
    else:
        out["t_exact_rel_max"] = float("nan")
    ti = e.get("t_ideal")
    if ti is not None:
        k = np.isfinite(ti) & hit
        rel = np.abs(hits.t[k].astype(np.float64) - ti[k]) / np.abs(ti[k])
        out["t_ideal_rel_p50"] = float(np.median(rel)) if k.any() else float("nan")
        out["t_ideal_rel_p99"] = float(np.percentile(rel, 99)) if k.any() else float("nan")
    return out


def shadow_rates(case: hardcases.HardCase, rend, rays: RayBatch, hits: Hits) -> dict:
    out = {}
    truth = case.expect["shadow_blocked"]
    for method in OFFSETS:
        sh = pipeline.shadow_rays(case.scene, rays, hits, method)
        occ = np.asarray(rend.occluded(sh.batch), bool) if len(sh) else np.zeros(0, bool)
        t = truth[sh.ray_index]
        key = method.replace("-", "_")
        n = max(len(sh), 1)
        out[f"acne_{key}"] = float(np.count_nonzero(occ & ~t)) / n
        out[f"leak_{key}"] = float(np.count_nonzero(~occ & t)) / n
        out[f"shadow_rays_{key}"] = int(len(sh))
    return out
