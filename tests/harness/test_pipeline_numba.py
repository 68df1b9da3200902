"""The compiled ``shadow_rays`` and ``shade`` against the array formulation they replaced.

``ref_*`` below are the numpy implementations of harness/pipeline.py as they were before the
kernels were compiled, kept verbatim as the reference but for one change: within a light, the
rays of an image come in its 4×4-tile order (``ref_tile_order``), as ``ShadowRays`` documents.
Agreement is bit for bit on every output: which shadow rays exist and their order (light by
light, then tile or ray order), ray and light indices, origins, directions, tmax, cos θ, r², and
the shaded image (per pixel the ambient term first, then the light terms in shadow-ray order, as
``np.add.at`` adds them).

Scenes: the Cornell box, blobs (misses around them), the dragon when ../shared/meshes has it,
several lights (in front of and behind surfaces), every hard case (degenerate triangles,
zero-direction rays, scenes at 1e7 and scaled by 1e-6), float32 (kd-cpu) and float64 (oracle)
hits, all-miss and empty batches, no lights, and ``offset="epsilon"``.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from harness import pipeline
from harness.contract import Hits, RayBatch
from renderers.kd_cpu import KdCpu
from renderers.oracle import Oracle
from scenes import hardcases, library
from scenes.model import Camera, PointLight

DRAGON = Path(__file__).resolve().parents[3] / "shared" / "meshes" / "dragon_res2.ply.gz"


# --------------------------------------------------------------------------- reference (numpy)


def ref_geometric_normals(scene, prim):
    tri = scene.vertices[scene.faces[prim]].astype(np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def ref_offset_origins(p, n, method="scale-aware", scale=None):
    p64 = np.asarray(p, np.float64)
    n64 = np.asarray(n, np.float64)
    if method == "epsilon":
        return (np.asarray(p, np.float32) + np.float32(pipeline.EPSILON) * np.asarray(n, np.float32)).astype(np.float32)
    if method != "scale-aware":
        raise ValueError(f"offset method: expected one of {pipeline.OFFSET_METHODS}, got {method!r}")
    mag = np.abs(p64).max(axis=1) if len(p64) else np.zeros(0)
    if scale is not None:
        mag = np.maximum(mag, np.asarray(scale, np.float64))
    delta = np.float64(2.0 ** -15) * np.maximum(mag, np.float64(np.finfo(np.float32).tiny))
    return (p64 + delta[:, None] * n64).astype(np.float32)


def ref_tile_width(rays):
    """The image width of the shadow rays' 4×4-tile order, 0 where ``rays`` are no such image."""
    w = rays.width
    return w if w > 0 and w % 4 == 0 and (len(rays) // w) % 4 == 0 else 0


def ref_tile_order(idx, w):
    """``idx`` (pixels of a ``w`` wide image) sorted by their position in its 4×4-tile order."""
    y, x = idx // w, idx % w
    pos = ((y // 4) * (w // 4) + x // 4) * 16 + (y % 4) * 4 + x % 4
    return idx[np.argsort(pos, kind="stable")]


def ref_shadow_rays(scene, rays, hits, offset="scale-aware"):
    idx = np.flatnonzero(hits.prim >= 0)
    if ref_tile_width(rays):  # the one change to the array formulation: the order within a light
        idx = ref_tile_order(idx, ref_tile_width(rays))
    o = rays.origins[idx].astype(np.float64)
    d = rays.directions[idx].astype(np.float64)
    p = o + hits.t[idx].astype(np.float64)[:, None] * d
    n = ref_geometric_normals(scene, hits.prim[idx])
    tri = scene.vertices[scene.faces[hits.prim[idx]]].astype(np.float64)
    p -= np.einsum("ij,ij->i", p - tri[:, 0], n)[:, None] * n
    n = np.where((np.einsum("ij,ij->i", n, d) > 0)[:, None], -n, n)
    scale = np.abs(tri).max(axis=(1, 2)) if len(tri) else np.zeros(0)
    origin = ref_offset_origins(p, n, offset, scale=scale)
    parts = []
    for li, light in enumerate(scene.lights):
        surf = light.position[None, :] - p
        dist2 = np.einsum("ij,ij->i", surf, surf)
        cos = np.einsum("ij,ij->i", surf, n) / np.sqrt(np.where(dist2 > 0, dist2, 1.0))
        to_l = light.position[None, :] - origin.astype(np.float64)
        dist = np.sqrt(np.einsum("ij,ij->i", to_l, to_l))
        ldir = np.divide(to_l, dist[:, None], out=np.zeros_like(to_l), where=dist[:, None] > 0)
        keep = (cos > 0) & (dist > 0) & (dist2 > 0)
        parts.append((idx[keep], np.full(int(keep.sum()), li), origin[keep], ldir[keep], dist[keep],
                      cos[keep], dist2[keep]))
    if not parts:
        empty = np.zeros((0, 3), np.float32)
        return pipeline.ShadowRays(RayBatch(empty, empty.copy(), np.zeros(0, np.float32), np.zeros(0, np.float32)),
                                   np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
    cat = lambda k: np.concatenate([pt[k] for pt in parts])  # noqa: E731
    dist = cat(4)
    batch = RayBatch(np.ascontiguousarray(cat(2), np.float32), np.ascontiguousarray(cat(3), np.float32),
                     np.zeros(len(dist), np.float32),
                     np.ascontiguousarray(dist * pipeline.SHADOW_TMAX_SCALE, np.float32))
    return pipeline.ShadowRays(batch, cat(0).astype(np.int64), cat(1).astype(np.int64), cat(5), cat(6),
                               ref_tile_width(rays))


def ref_shade(scene, hits, shadows, occluded):
    n = len(hits)
    out = np.zeros((n, 3), np.float64)
    hit = hits.prim >= 0
    albedo = scene.albedo[hits.prim[hit]].astype(np.float64)
    out[hit] = albedo * scene.ambient.astype(np.float64)
    if len(shadows):
        lit = ~np.asarray(occluded, bool)
        intensity = np.array([lt.intensity for lt in scene.lights], np.float64)[shadows.light_index]
        contrib = intensity * (shadows.cos_theta / (np.pi * shadows.dist2))[:, None] * lit[:, None]
        contrib *= scene.albedo[hits.prim[shadows.ray_index]].astype(np.float64)
        np.add.at(out, shadows.ray_index, contrib)
    return out.astype(np.float32)


# --------------------------------------------------------------------------- comparison


def _first_diff(a, b):
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        return f"shape {a.shape} vs {b.shape}"
    if a.dtype != b.dtype:
        return f"dtype {a.dtype} vs {b.dtype}"
    # bitwise: NaN == NaN and -0.0 != 0.0
    bad = (a != b) & ~(np.isnan(a) & np.isnan(b)) if a.dtype.kind == "f" else a != b
    if a.dtype.kind == "f":
        bad |= np.signbit(a) != np.signbit(b)
    if not bad.any():
        return None
    i = np.argwhere(bad)[0]
    return f"{int(bad.sum())} entries differ (first at {tuple(int(x) for x in i)}: {a[tuple(i)]!r} vs {b[tuple(i)]!r})"


def assert_shadows_equal(got, ref, label):
    fields = {"ray_index": (got.ray_index, ref.ray_index), "light_index": (got.light_index, ref.light_index),
              "origins": (got.batch.origins, ref.batch.origins),
              "directions": (got.batch.directions, ref.batch.directions),
              "tmin": (got.batch.tmin, ref.batch.tmin), "tmax": (got.batch.tmax, ref.batch.tmax),
              "cos_theta": (got.cos_theta, ref.cos_theta), "dist2": (got.dist2, ref.dist2)}
    diffs = {k: d for k, (a, b) in fields.items() if (d := _first_diff(a, b))}
    assert not diffs, f"{label}: compiled shadow_rays differs from the numpy reference: {diffs}"


def check_against_reference(scene, rays, hits, offset="scale-aware", occluded=None):
    """Compiled vs reference shadow rays and image; returns the shadow rays."""
    got = pipeline.shadow_rays(scene, rays, hits, offset)
    ref = ref_shadow_rays(scene, rays, hits, offset)
    assert_shadows_equal(got, ref, f"{scene.name} ({offset})")
    if occluded is None:  # a seeded mix of blocked and unblocked shadow rays
        occluded = np.random.default_rng(12345).random(len(ref)) < 0.3
    img, ref_img = pipeline.shade(scene, hits, got, occluded), ref_shade(scene, hits, ref, occluded)
    assert (d := _first_diff(img, ref_img)) is None, f"{scene.name} ({offset}): shade differs: {d}"
    return got


def _kd_hits(scene, rays=None):
    r = KdCpu()
    r.build(scene)
    rays = pipeline.primary_rays(scene.camera) if rays is None else rays
    return r, rays, r.intersect(rays)


def _with_lights(scene, positions, intensity=(50.0, 40.0, 30.0)):
    return scene.replace(lights=tuple(PointLight(p, np.asarray(intensity) * (1 + i))
                                      for i, p in enumerate(positions)))


# --------------------------------------------------------------------------- tests


@pytest.mark.parametrize("offset", pipeline.OFFSET_METHODS)
def test_cornell_matches_reference_with_renderer_occlusion(offset):
    scene = library.build_scene(generator="cornell", width=160, height=120)
    r, rays, hits = _kd_hits(scene)
    sh = pipeline.shadow_rays(scene, rays, hits, offset)
    occ = r.occluded(sh.batch)
    assert 0 < occ.mean() < 1
    check_against_reference(scene, rays, hits, offset, occluded=occ)


@pytest.mark.parametrize("offset", pipeline.OFFSET_METHODS)
def test_blob_with_misses_matches_reference(offset):
    scene = library.build_scene(generator="blob", triangles=5000, width=96, height=80)
    _, rays, hits = _kd_hits(scene)
    assert 0 < hits.hit.mean() < 1  # misses around the blob
    check_against_reference(scene, rays, hits, offset)


@pytest.mark.parametrize("side", [16, 128])
def test_cornell_matches_reference_with_per_hit_and_per_triangle_frames(side):
    # The kernel takes each triangle's frame from a table when 16 T <= N (128² rays, 30
    # triangles) and computes it per hit otherwise (16²): both must give the reference's bits.
    scene = library.build_scene(generator="cornell", width=side, height=side)
    assert (16 * scene.n_triangles <= side * side) == (side == 128)
    _, rays, hits = _kd_hits(scene)
    for offset in pipeline.OFFSET_METHODS:
        check_against_reference(scene, rays, hits, offset)


def test_several_lights_in_front_and_behind_match_reference():
    # Lights around the blob: each lights part of it, so per light a different subset of hits
    # gets a ray, and pixels get zero to four light terms added in light order.
    scene = _with_lights(library.build_scene(generator="blob", triangles=4000, width=64, height=64),
                         [(3.0, 0.5, 2.0), (-3.0, 1.0, 0.0), (0.0, -4.0, -1.0), (0.2, 0.1, 5.0)])
    _, rays, hits = _kd_hits(scene)
    sh = check_against_reference(scene, rays, hits)
    counts = np.bincount(sh.light_index, minlength=4)
    assert np.all(counts > 0) and np.all(counts < hits.hit.sum())
    assert np.all(np.diff(sh.light_index) >= 0)
    check_against_reference(scene, rays, hits, "epsilon")


def test_cornell_with_three_lights_matches_reference():
    base = library.build_scene(generator="cornell", width=64, height=48)
    lp = base.lights[0].position
    scene = _with_lights(base, [lp, (100.0, 300.0, 200.0), (500.0, 50.0, 500.0)])
    _, rays, hits = _kd_hits(scene)
    check_against_reference(scene, rays, hits)


@pytest.mark.parametrize("case", list(hardcases.HARD_CASES))
def test_hard_cases_match_reference_for_float32_and_float64_hits(case):
    hc = hardcases.get_case(case)
    rays = RayBatch(*hc.rays)
    scene = hc.scene
    for renderer in (KdCpu(), Oracle()):
        renderer.build(scene)
        hits = renderer.intersect(rays)
        for offset in pipeline.OFFSET_METHODS:
            check_against_reference(scene.replace(name=f"{case}/{renderer.name}"), rays, hits, offset)


def test_all_misses_give_no_shadow_rays_and_a_black_image():
    scene = library.build_scene(generator="blob", triangles=2000, width=32, height=32)
    scene = scene.replace(camera=Camera(eye=(0, 0, 5), look_at=(0, 0, 10), width=32, height=32))
    _, rays, hits = _kd_hits(scene)
    assert not hits.hit.any()
    sh = check_against_reference(scene, rays, hits)
    assert len(sh) == 0 and sh.batch.origins.shape == (0, 3)
    assert not pipeline.shade(scene, hits, sh, np.zeros(0, bool)).any()


def test_empty_batch_and_no_lights():
    scene = library.build_scene(generator="blob", triangles=2000, width=16, height=16)
    rays = RayBatch.make(np.zeros((0, 3)), np.zeros((0, 3)))
    for hits in (Hits.misses(0), Hits.misses(0, np.float64)):
        sh = check_against_reference(scene, rays, hits)
        assert len(sh) == 0 and pipeline.shade(scene, hits, sh, np.zeros(0, bool)).shape == (0, 3)
    dark = scene.replace(lights=())
    _, rays, hits = _kd_hits(dark)
    sh = check_against_reference(dark, rays, hits)
    assert len(sh) == 0
    # no lights: ambient only, bit for bit the reference
    assert pipeline.shade(dark, hits, sh, np.zeros(0, bool)).any()


def test_shade_adds_shadow_rays_given_in_any_order_as_np_add_at_does():
    scene = _with_lights(library.build_scene(generator="blob", triangles=3000, width=48, height=48),
                         [(3.0, 0.5, 2.0), (0.2, 0.1, 5.0), (-1.0, 3.0, 3.0)])
    _, rays, hits = _kd_hits(scene)
    sh = pipeline.shadow_rays(scene, rays, hits)
    occ = np.random.default_rng(12345).random(len(sh)) < 0.4
    rng = np.random.default_rng(7)
    assert sh.tiles == 48
    orders = {"as made (tile order)": np.arange(len(sh)),
              "ray order": np.lexsort((sh.ray_index, sh.light_index)),
              "lights reversed": np.argsort(-sh.light_index, kind="stable"),
              "shuffled": rng.permutation(len(sh)),  # thousands of runs: the one-chunk path
              "reversed": np.arange(len(sh))[::-1]}
    for label, order in orders.items():
        for tiles in (sh.tiles, 0):  # the order hint only speeds the search up: same sums either way
            sub = pipeline.ShadowRays(sh.batch.subset(order), sh.ray_index[order], sh.light_index[order],
                                      sh.cos_theta[order], sh.dist2[order], tiles)
            got, ref = pipeline.shade(scene, hits, sub, occ[order]), ref_shade(scene, hits, sub, occ[order])
            assert (d := _first_diff(got, ref)) is None, f"{label}, tiles {tiles}: {d}"


@pytest.mark.parametrize(("width", "height", "tiles"), [(48, 48, 48), (64, 20, 64), (50, 48, 0), (48, 50, 0)])
def test_shadow_rays_of_an_image_come_in_its_tile_order(width, height, tiles):
    scene = library.build_scene(generator="blob", triangles=3000, width=width, height=height)
    _, rays, hits = _kd_hits(scene)
    sh = pipeline.shadow_rays(scene, rays, hits)
    assert sh.tiles == tiles == pipeline.tile_width(rays)
    pos = pipeline.tile_position(sh.ray_index, sh.tiles)
    assert len(sh) and (np.diff(pos) > 0).all()  # one light: strictly increasing positions
    if tiles:  # tile_position is a permutation of the pixels, 16 consecutive positions per tile
        every = pipeline.tile_position(np.arange(width * height), tiles)
        assert sorted(every) == list(range(width * height))
        y, x = np.divmod(np.argsort(every)[:16], width)
        assert set(y) == {0, 1, 2, 3} and set(x) == {0, 1, 2, 3}
    unordered = RayBatch(rays.origins, rays.directions, rays.tmin, rays.tmax)  # no image width
    assert pipeline.shadow_rays(scene, unordered, hits).tiles == 0


def test_shade_rejects_a_tile_order_that_does_not_fit_the_hits():
    scene = library.build_scene(generator="blob", triangles=2000, width=16, height=16)
    _, rays, hits = _kd_hits(scene)
    sh = pipeline.shadow_rays(scene, rays, hits)
    bad = pipeline.ShadowRays(sh.batch, sh.ray_index, sh.light_index, sh.cos_theta, sh.dist2, 24)
    with pytest.raises(ValueError, match="tile order of a 24 pixel wide image"):
        pipeline.shade(scene, hits, bad, np.zeros(len(sh), bool))


def test_shade_rejects_mismatched_inputs():
    scene = library.build_scene(generator="blob", triangles=2000, width=16, height=16)
    _, rays, hits = _kd_hits(scene)
    sh = pipeline.shadow_rays(scene, rays, hits)
    with pytest.raises(ValueError, match=f"occluded has {len(sh) - 1} entries for {len(sh)} shadow rays"):
        pipeline.shade(scene, hits, sh, np.zeros(len(sh) - 1, bool))
    bad = pipeline.ShadowRays(sh.batch, sh.ray_index + len(hits), sh.light_index, sh.cos_theta, sh.dist2)
    with pytest.raises(ValueError, match="shadow ray 0 refers to primary ray"):
        pipeline.shade(scene, hits, bad, np.zeros(len(sh), bool))
    with pytest.raises(ValueError, match="offset method: expected one of"):
        pipeline.shadow_rays(scene, rays, hits, "bogus")


def test_render_records_its_phase_times_and_matches_the_reference_image():
    scene = library.build_scene(generator="cornell", width=64, height=64)
    r, rays, hits = _kd_hits(scene)
    out = pipeline.render(scene, r)
    assert set(out.timings) == {"intersect_s", "shadow_rays_s", "occluded_s", "shade_s"}
    assert all(isinstance(v, float) and v >= 0 for v in out.timings.values())
    ref_sh = ref_shadow_rays(scene, rays, hits)
    ref_img = ref_shade(scene, hits, ref_sh, r.occluded(ref_sh.batch)).reshape(64, 64, 3)
    assert (d := _first_diff(out.image, ref_img)) is None, d


@pytest.mark.slow
@pytest.mark.skipif(not DRAGON.exists(), reason=f"{DRAGON} not present")
def test_dragon_at_512_matches_reference():
    scene = library.build_scene(file=str(DRAGON), width=512, height=512)
    r, rays, hits = _kd_hits(scene)
    sh = pipeline.shadow_rays(scene, rays, hits)
    check_against_reference(scene, rays, hits, occluded=r.occluded(sh.batch))
    check_against_reference(scene, rays, hits, "epsilon")


@pytest.mark.slow
def test_first_call_on_an_empty_batch_compiles_and_caches(tmp_path):
    """In a fresh process with an empty numba cache, the first calls, on K = 0 shadow rays,
    compile the kernels and write them to the cache; a second process loads them from there and
    shades the Cornell box (kd-cpu hits made here) as the reference does."""
    scene = library.build_scene(generator="cornell", width=24, height=24)
    _, rays, hits = _kd_hits(scene)
    np.savez(tmp_path / "hits.npz", t=hits.t, prim=hits.prim, u=hits.u, v=hits.v)
    script = tmp_path / "first.py"
    script.write_text(
        "import sys, numpy as np\n"
        "from harness import pipeline\n"
        "from harness.contract import Hits, RayBatch\n"
        "from scenes import library\n"
        "scene = library.build_scene(generator='cornell', width=24, height=24)\n"
        "if sys.argv[1] == 'empty':\n"
        "    rays, hits = RayBatch.make(np.zeros((0, 3)), np.zeros((0, 3))), Hits.misses(0)\n"
        "else:\n"
        "    rays, h = pipeline.primary_rays(scene.camera), np.load(sys.argv[2])\n"
        "    hits = Hits(h['t'], h['prim'], h['u'], h['v'])\n"
        "sh = pipeline.shadow_rays(scene, rays, hits)\n"
        "occ = np.random.default_rng(12345).random(len(sh)) < 0.3\n"
        "img = pipeline.shade(scene, hits, sh, occ)\n"
        "np.savez(sys.argv[-1], img=img, ray_index=sh.ray_index, origins=sh.batch.origins)\n")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    empty = tmp_path / "empty.npz"
    subprocess.run([sys.executable, str(script), "empty", str(empty)], env=env, check=True, timeout=600)
    assert np.load(empty)["img"].shape == (0, 3) and len(np.load(empty)["ray_index"]) == 0
    cached = {q.name.split("-")[0] for q in (tmp_path / "cache").rglob("*.nbi")}
    assert {"pipeline._shadow_slots", "pipeline._shadow_compact", "pipeline._shade_kernel"} <= cached, cached
    out = tmp_path / "out.npz"
    subprocess.run([sys.executable, str(script), "hits", str(tmp_path / "hits.npz"), str(out)], env=env,
                   check=True, timeout=600)
    got = np.load(out)
    sh = ref_shadow_rays(scene, rays, hits)
    ref = ref_shade(scene, hits, sh, np.random.default_rng(12345).random(len(sh)) < 0.3)
    assert len(sh) > 0
    for name, a, b in (("image", got["img"], ref), ("ray_index", got["ray_index"], sh.ray_index),
                       ("origins", got["origins"], sh.batch.origins)):
        assert (d := _first_diff(a, b)) is None, f"{name}: {d}"
