"""kd-cpu packet traversal (``packets=True``, the default) against its single-ray path
(``packets=False``): the answers must be equal bit for bit — t, prim, u, v, and the ``occluded``
booleans of the any-hit packets — on coherent camera rays and shadow rays, on incoherent random
rays (closest-hit packets whose lanes disagree fall back to single rays, any-hit packets keep
them), on rays that start on split planes or lie in them, with tmin / tmax cuts, zero direction
components and partial packets, and on every hard case of ``scenes.hardcases``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from harness.contract import RayBatch
from harness.pipeline import primary_rays, shadow_rays
from renderers._kdtree import LEAF
from renderers._lanes import PACKET, TILE, packet_lanes
from renderers.kd_cpu import KdCpu
from scenes import hardcases
from harness.testing.checks import assert_hits_bitwise_equal
from scenes.library import from_spec
from scenes.model import Camera, Scene

DRAGON = Path(__file__).resolve().parents[3] / "shared" / "meshes" / "dragon_res3.ply.gz"


def pair(scene, **params):
    out = []
    for packets in (True, False):
        r = KdCpu(packets=packets, **params)
        r.build(scene)
        out.append(r)
    return out


def assert_bitwise_equal(rays, packet, single, label=""):
    """Closest hits equal bit for bit, and ``occluded`` (any-hit packets of consecutive rays)
    gives the single-ray answer for every ray."""
    a = packet.intersect(rays)
    assert_hits_bitwise_equal(a, single.intersect(rays), f"{label}: packets vs single rays")
    assert_occluded_equal(rays, packet, single, label)
    return a


def assert_occluded_equal(rays, packet, single, label=""):
    got, want = packet.occluded(rays), single.occluded(rays)
    bad = np.flatnonzero(got != want)
    assert bad.size == 0, (f"{label}: occluded() with packets differs from single rays on "
                           f"{bad.size} of {len(rays)} rays (first: ray {bad[0]}, packets say "
                           f"{got[bad[0]]})")
    return got


def _as_image(rays: RayBatch) -> RayBatch:
    """The same rays as an image 4 pixels wide (one row when the count is not a multiple of 4),
    so ``intersect`` traces them in packets: it does so only for batches with an image width."""
    n = len(rays)
    return RayBatch(rays.origins, rays.directions, rays.tmin, rays.tmax, width=4 if n % 4 == 0 else n)


@pytest.fixture(scope="module")
def blob():
    return from_spec("blob:20000")


def test_kd_packets_equal_single_rays_on_camera_rays(blob):
    packet, single = pair(blob)
    rays = primary_rays(blob.camera.with_resolution(96, 96))
    hits = assert_bitwise_equal(rays, packet, single, "blob camera")
    assert 0.05 < hits.hit.mean() < 0.95  # the test sees hits and misses


@pytest.mark.skipif(not DRAGON.exists(), reason=f"{DRAGON} not present (real meshes are optional)")
def test_kd_packets_equal_single_rays_on_dragon():
    scene = from_spec(str(DRAGON))
    packet, single = pair(scene)
    assert_bitwise_equal(primary_rays(scene.camera.with_resolution(128, 128)), packet, single, "dragon")


@pytest.mark.parametrize("spec", ["soup:5000", "mount:triangles=20000", "cornell"])
def test_kd_any_hit_packets_equal_single_rays_on_shadow_rays(spec):
    """The rays any-hit packets are for: shadow rays from the camera's hit points to the
    lights, consecutive in pixel order; some of them must be blocked and some not."""
    scene = from_spec(spec)
    packet, single = pair(scene)
    rays = primary_rays(scene.camera.with_resolution(96, 96))
    shadows = shadow_rays(scene, rays, single.intersect(rays)).batch
    occ = assert_occluded_equal(shadows, packet, single, f"{spec} shadow rays")
    assert 0.01 < occ.mean() < 0.99


@pytest.mark.parametrize("params", [dict(split="sah", empty_bonus=0.2), dict(split="median", max_depth=14)])
def test_kd_packets_skip_empty_leaves_with_the_same_answers(params):
    """Packets do not enter empty leaves (the single-ray path does): on trees where most
    leaves are empty — SAH with a low empty bonus, a deep median tree — camera rays, shadow rays
    and random rays through the box get the single-ray answers bit for bit."""
    scene = from_spec("mount:triangles=6000")
    packet, single = pair(scene, **params)
    tree = packet._tree
    leaf = (tree.nodes[:, 1] & 3) == LEAF
    assert (leaf & ((tree.nodes[:, 1] >> 2) == 0)).sum() > 0.3 * leaf.sum()
    rays = primary_rays(scene.camera.with_resolution(64, 64))
    hits = assert_bitwise_equal(rays, packet, single, f"{params} camera")
    assert 0.05 < hits.hit.mean()
    shadows = shadow_rays(scene, rays, hits).batch
    occ = assert_occluded_equal(shadows, packet, single, f"{params} shadow rays")
    assert 0.01 < occ.mean() < 0.99
    rng = np.random.default_rng(5)
    lo, hi = scene.vertices.min(0), scene.vertices.max(0)
    o = rng.uniform(lo, hi, (4096, 3))
    assert_bitwise_equal(_as_image(RayBatch.make(o, rng.normal(size=(4096, 3)))), packet, single,
                         f"{params} random")


@pytest.mark.skipif(not DRAGON.exists(), reason=f"{DRAGON} not present (real meshes are optional)")
def test_kd_any_hit_packets_equal_single_rays_on_dragon_shadow_rays():
    scene = from_spec(str(DRAGON))
    packet, single = pair(scene)
    rays = primary_rays(scene.camera.with_resolution(128, 128))
    shadows = shadow_rays(scene, rays, single.intersect(rays)).batch
    occ = assert_occluded_equal(shadows, packet, single, "dragon shadow rays")
    assert occ.any() and not occ.all()


@pytest.mark.parametrize("w,h", [(30, 22), (3, 7), (1, 5), (17, 1), (4, 4), (64, 8)])
def test_kd_packets_equal_single_rays_in_tiles_with_ragged_edges(blob, w, h):
    """Camera rays carry their image width, so packets are 4×4 tiles; images whose sides are no
    multiple of 4 have partial tiles at the right and bottom edges (and a 1- or 3-pixel-wide image
    has nothing but partial tiles). The same rays without the width hint go one ray at a time."""
    packet, single = pair(blob)
    rays = primary_rays(blob.camera.with_resolution(w, h))
    assert rays.width == w
    assert_bitwise_equal(rays, packet, single, f"tiles {w}x{h}")
    flat = RayBatch(rays.origins, rays.directions, rays.tmin, rays.tmax)
    assert_bitwise_equal(flat, packet, single, f"linear {w}x{h}")


@pytest.mark.parametrize("n,width", [(30 * 22, 30), (21, 3), (5, 1), (17, 17), (1000, 0), (16, 0)])
def test_kd_packet_lanes_cover_every_ray_once_in_compact_tiles(n, width):
    """The lane map itself: every ray in exactly one lane; with a width, a packet's rays lie in
    one TILE×TILE block of the image (what makes them coherent), without one they are PACKET
    consecutive rays."""
    assert TILE * TILE == PACKET
    height = n // width if width else 0
    tiles_x = (width + TILE - 1) // TILE
    n_packets = tiles_x * ((height + TILE - 1) // TILE) if width else (n + PACKET - 1) // PACKET
    lane = np.empty(PACKET, np.int64)
    seen = []
    for q in range(n_packets):
        packet_lanes(q, n, width, tiles_x, height, lane)
        rays = lane[lane >= 0]
        assert rays.size, f"packet {q} is empty"
        if width:
            rows, cols = rays // width, rays % width
            assert rows.max() - rows.min() < TILE and cols.max() - cols.min() < TILE
            assert rows.min() % TILE == 0 and cols.min() % TILE == 0
        else:
            assert np.array_equal(rays, np.arange(q * PACKET, min(n, (q + 1) * PACKET)))
        seen.append(rays)
    seen = np.concatenate(seen)
    assert np.array_equal(np.sort(seen), np.arange(n))


def random_rays(n, lo, hi, seed):
    rng = np.random.default_rng(seed)
    o = rng.uniform(lo - 0.3 * (hi - lo), hi + 0.3 * (hi - lo), (n, 3))
    d = rng.normal(size=(n, 3))
    d[::5, 0] = 0.0
    d[::7, 1] = -0.0
    d[::11, 2] = 0.0
    tmin = np.where(rng.random(n) < 0.2, rng.random(n), 0.0)
    tmax = np.where(rng.random(n) < 0.3, rng.random(n) * 3.0, np.inf)
    return RayBatch.make(o, d, tmin, tmax)


def test_kd_packets_equal_single_rays_on_incoherent_rays(blob):
    packet, single = pair(blob)
    lo, hi = blob.bounds()
    # 1001: the last packet is partial
    rays = random_rays(1001, lo, hi, 3)
    assert_bitwise_equal(rays, packet, single, "random")
    # incoherent rays that claim an image layout (7 × 143): tiles of unrelated rays
    tiled = RayBatch(rays.origins, rays.directions, rays.tmin, rays.tmax, width=7)
    assert_bitwise_equal(tiled, packet, single, "random, tiled")
    # coherent packets with a per-lane tmin / tmax cut: lanes leave the packet at different nodes
    rays = primary_rays(blob.camera.with_resolution(64, 64))
    rng = np.random.default_rng(5)
    cut = RayBatch.make(rays.origins, rays.directions, rng.random(len(rays)) * 2.0,
                        np.where(rng.random(len(rays)) < 0.5, rng.random(len(rays)) * 4.0 + 2.0, np.inf))
    assert_bitwise_equal(_as_image(cut), packet, single, "tmin/tmax cuts")


def test_kd_packets_equal_single_rays_on_split_planes(blob):
    """Origins exactly on split planes (some lanes of a packet, or all) and rays lying in them:
    the cases where the packet hands its rays back to the single-ray path."""
    packet, single = pair(blob)
    tree = packet._tree
    interior = np.flatnonzero((tree.nodes[:, 1] & 3) != LEAF)[:64]
    axes = tree.nodes[interior, 1] & 3
    splits = tree.nodes[interior, 0].view(np.float32)
    lo, hi = blob.bounds()
    rng = np.random.default_rng(11)
    n = len(interior) * PACKET
    o = rng.uniform(lo, hi, (n, 3)).astype(np.float32)
    d = rng.normal(size=(n, 3)).astype(np.float32)
    for i, (a, s) in enumerate(zip(axes, splits)):
        rows = slice(i * PACKET, (i + 1) * PACKET)
        if i % 3 == 0:
            o[rows, a] = s              # whole packet on the plane
        elif i % 3 == 1:
            o[i * PACKET, a] = s        # one lane on the plane
        else:
            o[rows, a] = s              # in the plane
            d[rows, a] = 0.0 if i % 2 else -0.0
    # Width 4: each 4×4 tile is 16 consecutive rays, the packets laid out above.
    assert_bitwise_equal(_as_image(RayBatch.make(o, d)), packet, single, "split planes")


@pytest.mark.parametrize("name", sorted(hardcases.HARD_CASES))
def test_kd_packets_equal_single_rays_on_hard_cases(name):
    case = hardcases.HARD_CASES[name]()
    packet, single = pair(case.scene)
    rays = RayBatch(*(np.array(a, copy=True) for a in case.rays))
    assert_bitwise_equal(_as_image(rays), packet, single, name)


def test_kd_packets_off_for_counters_and_robust(blob):
    """Counters and robust mode take the single-ray kernels; their hits match the packet's."""
    packet, single = pair(blob)
    rays = primary_rays(blob.camera.with_resolution(48, 48))
    a = packet.intersect(rays)
    c = packet.intersect(rays, counters=True)
    s = single.intersect(rays, counters=True)
    assert np.array_equal(a.prim, c.prim) and np.array_equal(a.t, c.t)
    assert np.array_equal(c.nodes, s.nodes) and np.array_equal(c.tris, s.tris)
    assert c.nodes[a.hit].min() >= 1 and c.tris[a.hit].min() >= 1
    # Robust mode with packets=True takes the single-ray robust kernel: bit for bit what
    # packets=False gives, and the same triangles as the (non-robust) packet path, whose t it
    # matches to float32 rounding (the watertight test computes t by another formula).
    robust, robust_single = KdCpu(robust=True), KdCpu(robust=True, packets=False)
    robust.build(blob)
    robust_single.build(blob)
    r = robust.intersect(rays)
    assert_hits_bitwise_equal(r, robust_single.intersect(rays), "robust: packets=True vs packets=False")
    np.testing.assert_array_equal(r.prim, a.prim)
    assert a.hit.mean() > 0.3
    np.testing.assert_allclose(r.t[a.hit], a.t[a.hit], rtol=1e-5)


def test_kd_packets_equal_t_across_leaves_keeps_lowest_prim():
    """Triangle 1 (x <= 0) and triangle 0 (x >= 0) share the edge x = 0, which is the median
    split: each is referenced by its own leaf only. A packet coming from x < 0 meets triangle 1
    first and triangle 0 in the far leaf at the very same t (1.0, exact): the far entry must not
    be pruned (t_hit == t_split) and the tie must go to the lower id, as in the oracle."""
    v = np.array([[0, -1, 0], [2, -1, 0], [0, 1, 0], [-2, -1, 0]], np.float32)
    f = np.array([[0, 1, 2], [3, 0, 2]], np.int32)
    scene = Scene(name="shared-edge", vertices=v, faces=f, albedo=np.full(3, 0.8, np.float32),
                  camera=Camera(eye=[0.0, 0.0, 10.0], look_at=[0.0, 0.0, 0.0]))
    packet, single = pair(scene, split="median", max_depth=1)
    assert list(packet._tree.tri_index) == [1, 0]  # below leaf: triangle 1, above leaf: 0
    y = np.linspace(-0.5, 0.5, 2 * PACKET)
    o = np.stack([np.full_like(y, -1.0), y, np.full_like(y, 5.0)], 1)
    d = np.tile([1.0, 0.0, -5.0], (len(y), 1))
    hits = assert_bitwise_equal(RayBatch.make(o, d), packet, single, "shared edge")
    assert np.all(hits.t == 1.0) and np.all(hits.prim == 0)
