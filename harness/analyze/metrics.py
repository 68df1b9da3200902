"""Agreement metrics: how wrong a cell is, next to how fast it was.

Pure functions on arrays (no I/O except ``save_flip_map``), called by the runner on every cell.
Every key of the returned dicts is a result column of ``cells.parquet``.

Choices and their reasons:

- **Rates are fractions of all rays** (``hit_mismatch = false_miss + false_hit``), so leak rates
  of different ray sets add up and compare directly. ``prim_mismatch`` and ``prim_tie`` are
  fractions of the rays that *both* renderers hit, since only those have a primitive to compare.
- **Ties are not errors.** Two renderers that hit different triangles at the same point (a
  shared edge or vertex, duplicated or overlapping triangles) both returned a correct closest hit.
  A different primitive is a ``prim_tie`` when |Δt| <= ``tie_rtol`` · |t_ref|, or when the
  reference hit point lies on the test's triangle too (barycentrics >= -``edge_eps``, distance
  to its plane <= ``tie_rtol`` · |t_ref d|): at the apex of a fan of needle triangles float32 t
  is ill-conditioned (relative errors of 1e-4 are normal) although every needle contains the
  point. So is a different primitive that shares an edge or vertex with the reference's when
  the reference hit point lies within ``tie_rtol`` · |t_ref d| of that common boundary: a ray
  through a shared edge at grazing incidence meets the two planes at t values that differ
  beyond ``tie_rtol`` although it crosses both triangles' common edge, and a watertight test may
  give it to either. Only a different primitive at a different point is a ``prim_mismatch``.
- **A leak is a missed surface, not a missed scene** (``leak``): the reference hit, and the
  renderer either missed or returned another triangle farther along (not a tie) -- the ray went
  through the reference's surface. On a closed mesh a crack between two triangles never shows as
  a false miss: the ray goes on inside and hits the mesh's far wall, a different triangle at a
  larger t. ``false_miss`` alone counted only the cracks with nothing behind them (open meshes,
  silhouettes) and read 0 on every closed mesh whatever the triangle test did.
- **The closest hit, judged whole** (``closest_mismatch``): the fraction of all rays whose answer
  differs from the reference's beyond a tie -- a false miss, a false hit, or a different triangle
  at a different t (in front of or behind the reference's). It is the error a user of the hit
  sees, and the one the speed-against-error fronts plot.
- **t error over every ray both hit** (same primitive or not): a wrong primitive at a wrong
  distance must show in ``t_rel_*``, and a tie adds ~0. ``t_rel = |t - t_ref| / |t_ref|``, with
  0/0 = 0 (both exactly at the origin) and x/0 = inf. Percentiles are NaN when no ray was hit by
  both (not applicable, as opposed to 0 = exact).
- **Edge false misses** (``false_miss_edge``): a false miss whose reference hit point lies within
  ``edge_eps`` (barycentric) of an edge or vertex of the reference triangle. Barycentrics are
  recomputed in float64 from the scene and the reference t, so they do not depend on the
  reference renderer's u/v convention. This is the number that tells a watertightness leak
  (Embree's, a float32 Möller–Trumbore's) from a genuinely wrong traversal.
- **NaN count** counts rays with any non-finite output that the contract forbids: NaN anywhere in
  t, u, v; +-inf in u, v; a non-finite t on a reported hit.
- **Images are compared as displayed**: the linear radiance is clamped to [0, 1] and sRGB-encoded
  (float, not quantised to 8 bits), then PSNR (peak 1.0) and LDR-FLIP (``flip-evaluator``, whose
  LDR mode expects sRGB in [0, 1]) are taken on that. PSNR is ``inf`` for identical images (Parquet
  stores IEEE inf; reports print it as ∞) rather than an arbitrary cap that could be mistaken for
  a measurement. ``max_abs_err`` is taken on the *linear, unclamped* radiance, so a difference that
  clamping hides (an over-bright pixel) still shows.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from harness.contract import Hits, RayBatch
from scenes.model import Scene

TIE_RTOL = 1e-5  # float32 t of two triangles meeting at an edge differ by a few ULPs (~1e-7 rel)
EDGE_EPS = 1e-4  # barycentric distance to an edge that counts a false miss as an "edge" miss
FLIP_PPD = 67.0  # flip-evaluator's default: a 0.7 m viewing distance of a 24" 4K monitor

RAY_KEYS = ("n_rays", "hit_mismatch", "false_miss", "false_hit", "false_miss_edge", "leak",
            "closest_mismatch", "prim_mismatch", "prim_tie", "t_rel_p50", "t_rel_p99", "t_rel_max", "nan_count")
OCC_KEYS = ("occ_mismatch", "occ_false_block", "occ_false_pass")
IMAGE_KEYS = ("psnr", "flip_mean", "flip_q1", "flip_median", "flip_q3", "max_abs_err")


def _frac(mask: np.ndarray, of: int) -> float:
    return float(np.count_nonzero(mask)) / of if of else float("nan")


def nan_rays(hits: Hits) -> np.ndarray:
    """(N,) bool: rays whose outputs hold a value the contract forbids (NaN, inf u/v, inf t on hit)."""
    t = np.asarray(hits.t)
    bad = np.isnan(t) | ~np.isfinite(hits.u) | ~np.isfinite(hits.v)
    bad |= (hits.prim >= 0) & ~np.isfinite(t)
    return bad


def reference_barycentrics(scene: Scene, rays: RayBatch, t: np.ndarray, prim: np.ndarray) -> np.ndarray:
    """(K, 3) float64 barycentrics (b0, b1, b2) of the points o + t d on triangles ``prim``.

    Solved in float64 by least squares on the triangle's plane, so the point need not lie
    exactly on it. Degenerate (zero-area) triangles give NaN rows (callers treat them as edges:
    a zero-area triangle is all edge).
    """
    p = rays.origins.astype(np.float64) + t.astype(np.float64)[:, None] * rays.directions.astype(np.float64)
    return _barycentrics(scene, p, prim)[0]


def _barycentrics(scene: Scene, p: np.ndarray, prim: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares barycentrics (K, 3) of points ``p`` on triangles ``prim`` and their distance
    (K,) to the triangle's plane; NaN rows for degenerate triangles."""
    if len(prim) == 0:
        return np.zeros((0, 3)), np.zeros(0)
    tri = scene.vertices[scene.faces[prim]].astype(np.float64)
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    w = p - tri[:, 0]
    d11 = np.einsum("ij,ij->i", e1, e1)
    d12 = np.einsum("ij,ij->i", e1, e2)
    d22 = np.einsum("ij,ij->i", e2, e2)
    w1 = np.einsum("ij,ij->i", w, e1)
    w2 = np.einsum("ij,ij->i", w, e2)
    den = d11 * d22 - d12 * d12
    with np.errstate(divide="ignore", invalid="ignore"):
        b1 = (d22 * w1 - d12 * w2) / den
        b2 = (d11 * w2 - d12 * w1) / den
    b1 = np.where(den > 0, b1, np.nan)
    b2 = np.where(den > 0, b2, np.nan)
    resid = w - b1[:, None] * e1 - b2[:, None] * e2
    return np.stack([1.0 - b1 - b2, b1, b2], axis=1), np.linalg.norm(resid, axis=1)


def _shared_boundary_distance(scene: Scene, p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance (K,) from points ``p`` to the boundary triangles ``a`` and ``b`` share: their
    common edge (two shared vertices), their common vertex (one), inf where they share none.
    Vertices are shared when their coordinates are equal, so duplicated vertices count too."""
    ta = scene.vertices[scene.faces[a]].astype(np.float64)
    tb = scene.vertices[scene.faces[b]].astype(np.float64)
    same = np.all(ta[:, :, None, :] == tb[:, None, :, :], axis=3).any(axis=2)  # (K, 3): a's vertex shared
    n_shared = same.sum(axis=1)
    order = np.argsort(~same, axis=1, kind="stable")  # shared vertices first
    rows = np.arange(len(a))
    v0, v1 = ta[rows, order[:, 0]], ta[rows, order[:, 1]]
    e = v1 - v0
    ee = np.einsum("ij,ij->i", e, e)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.clip(np.einsum("ij,ij->i", p - v0, e) / ee, 0.0, 1.0)
    s = np.where((n_shared >= 2) & (ee > 0), s, 0.0)  # one shared vertex: the distance to it
    dist = np.linalg.norm(p - (v0 + s[:, None] * e), axis=1)
    return np.where(n_shared > 0, dist, np.inf)


def ray_agreement(scene: Scene, rays: RayBatch, ref: Hits, hits: Hits, *, tie_rtol: float = TIE_RTOL,
                  edge_eps: float = EDGE_EPS) -> dict:
    """Agreement of ``hits`` with the reference ``ref`` on the same ``rays`` (see module docstring).

    Returns a dict with the keys of ``RAY_KEYS``: n_rays (int); hit_mismatch, false_miss,
    false_hit, false_miss_edge, leak, closest_mismatch (fractions of all rays); prim_mismatch,
    prim_tie (fractions of the rays both hit); t_rel_p50/p99/max (relative t error over the rays
    both hit, NaN if none); nan_count (int, rays with forbidden non-finite outputs in ``hits``).
    """
    n = len(rays)
    if len(ref) != n or len(hits) != n:
        raise ValueError(f"ray_agreement: {n} rays but ref has {len(ref)} and hits {len(hits)} entries")
    bad = nan_rays(hits)
    ref_hit = ref.prim >= 0
    hit = (hits.prim >= 0) & ~bad  # a NaN "hit" is no usable hit
    false_miss = ref_hit & ~hit
    false_hit = ~ref_hit & hit
    both = ref_hit & hit
    n_both = int(np.count_nonzero(both))

    t_ref = np.asarray(ref.t, np.float64)
    t = np.asarray(hits.t, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        dt = np.abs(t - t_ref)
        rel = np.where(dt == 0, 0.0, dt / np.abs(t_ref))
    diff_prim = both & (ref.prim != hits.prim)
    with np.errstate(invalid="ignore"):
        tie = diff_prim & (dt <= tie_rtol * np.abs(t_ref))
    # Different t, but is the reference point on the test's triangle too (a shared vertex)?
    cand = np.flatnonzero(diff_prim & ~tie & (hits.prim < scene.n_triangles))
    if len(cand):
        d64 = rays.directions[cand].astype(np.float64)
        p = rays.origins[cand].astype(np.float64) + t_ref[cand, None] * d64
        b, dist = _barycentrics(scene, p, hits.prim[cand])
        scale = tie_rtol * np.abs(t_ref[cand]) * np.linalg.norm(d64, axis=1)
        with np.errstate(invalid="ignore"):
            on = (np.min(b, axis=1) >= -edge_eps) & (dist <= scale)
        # Or does the ray pass through the edge or vertex the two triangles share? At grazing
        # incidence the two planes' t differ although the ray crosses their common boundary.
        rest = ~on & (ref.prim[cand] < scene.n_triangles)  # cand: both hit, the test's prim valid
        if np.any(rest):
            near = _shared_boundary_distance(scene, p[rest], ref.prim[cand[rest]], hits.prim[cand[rest]])
            on[np.flatnonzero(rest)[near <= scale[rest]]] = True
        tie[cand[on]] = True

    edge = np.zeros(n, bool)
    idx = np.flatnonzero(false_miss)
    if len(idx):
        valid = (ref.prim[idx] < scene.n_triangles)
        b = np.full((len(idx), 3), np.nan)
        if np.any(valid):
            b[valid] = reference_barycentrics(scene, rays.subset(idx[valid]), t_ref[idx[valid]],
                                              ref.prim[idx[valid]])
        # NaN (degenerate triangle) compares False, so it counts as an edge miss.
        edge[idx] = ~(np.min(b, axis=1) > edge_eps)

    wrong = diff_prim & ~tie  # another triangle at another point
    with np.errstate(invalid="ignore"):
        through = wrong & (t > t_ref)

    rel_both = rel[both]
    # inverted_cdf: an observed value, never an interpolation (0 and inf would interpolate to NaN).
    pct = (np.percentile(rel_both, [50, 99], method="inverted_cdf") if n_both
           else np.array([np.nan, np.nan]))
    return {
        "n_rays": int(n),
        "hit_mismatch": _frac(false_miss | false_hit, n),
        "false_miss": _frac(false_miss, n),
        "false_hit": _frac(false_hit, n),
        "false_miss_edge": _frac(edge, n),
        "leak": _frac(false_miss | through, n),
        "closest_mismatch": _frac(false_miss | false_hit | wrong, n),
        "prim_mismatch": _frac(wrong, n_both),
        "prim_tie": _frac(tie, n_both),
        "t_rel_p50": float(pct[0]),
        "t_rel_p99": float(pct[1]),
        "t_rel_max": float(rel_both.max()) if n_both else float("nan"),
        "nan_count": int(np.count_nonzero(bad)),
    }


def occlusion_agreement(ref_occ: np.ndarray, occ: np.ndarray) -> dict:
    """Shadow-ray agreement, fractions of all shadow rays (NaN when there are none).

    occ_false_block: the reference passes, the test blocks (acne, spurious shadow);
    occ_false_pass: the reference blocks, the test passes (light leaks through).
    """
    ref_occ = np.asarray(ref_occ, bool).reshape(-1)
    occ = np.asarray(occ, bool).reshape(-1)
    if ref_occ.shape != occ.shape:
        raise ValueError(f"occlusion_agreement: ref has {ref_occ.size} shadow rays, test {occ.size}")
    n = ref_occ.size
    return {
        "occ_mismatch": _frac(ref_occ != occ, n),
        "occ_false_block": _frac(~ref_occ & occ, n),
        "occ_false_pass": _frac(ref_occ & ~occ, n),
    }


def linear_to_srgb(image: np.ndarray) -> np.ndarray:
    """Linear radiance -> display sRGB in [0, 1], float32 (clamped; NaN shown as 0)."""
    x = np.clip(np.nan_to_num(np.asarray(image, np.float64), nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)
    return np.ascontiguousarray(s, np.float32)


def psnr(a: np.ndarray, b: np.ndarray, peak: float = 1.0) -> float:
    """PSNR in dB of two same-shape images with values in [0, peak]; inf when identical."""
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return float("inf") if mse == 0.0 else float(10.0 * np.log10(peak * peak / mse))


def image_agreement(ref_img: np.ndarray, img: np.ndarray, ppd: float = FLIP_PPD) -> tuple[dict, np.ndarray]:
    """Compare two renders; returns (metrics dict with ``IMAGE_KEYS``, FLIP map (H, W) float32).

    ref_img, img : (H, W, 3) float linear radiance (``harness.pipeline.Render.image``).
    psnr, flip_* are taken on the clamped sRGB display image; max_abs_err on the linear radiance.
    """
    ref_img = np.asarray(ref_img)
    img = np.asarray(img)
    if ref_img.shape != img.shape or ref_img.ndim != 3 or ref_img.shape[2] != 3:
        raise ValueError(f"image_agreement: expected two (H, W, 3) images of one shape, got "
                         f"{ref_img.shape} and {img.shape}")
    import flip_evaluator as flip

    ref_s = linear_to_srgb(ref_img)
    img_s = linear_to_srgb(img)
    fmap, mean, _ = flip.evaluate(ref_s, img_s, "LDR", inputsRGB=True, applyMagma=False,
                                  computeMeanError=True, parameters={"ppd": float(ppd)})
    fmap = np.ascontiguousarray(np.asarray(fmap, np.float32).reshape(ref_img.shape[:2]))
    q1, med, q3 = np.percentile(fmap, [25, 50, 75])
    with np.errstate(invalid="ignore"):
        diff = np.abs(np.asarray(ref_img, np.float64) - np.asarray(img, np.float64))
    return {
        "psnr": psnr(ref_s, img_s),
        "flip_mean": float(np.mean(fmap)),
        "flip_q1": float(q1),
        "flip_median": float(med),
        "flip_q3": float(q3),
        "max_abs_err": float(np.max(diff)) if diff.size else 0.0,
    }, fmap


def save_flip_map(path: str | Path, flip_map: np.ndarray) -> Path:
    """Write a FLIP map ((H, W) values in [0, 1]) as an 8-bit PNG with the magma colour map."""
    from matplotlib import colormaps
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    m = np.clip(np.nan_to_num(np.asarray(flip_map, np.float64).reshape(np.shape(flip_map)[:2])), 0.0, 1.0)
    rgb = colormaps["magma"](m)[..., :3]
    Image.fromarray(np.round(rgb * 255.0).astype(np.uint8)).save(path)
    return path
