"""What is specific to ``opencl`` and ``opencl-kd``: device selection, the NVIDIA ICD fix-up,
the traversal stack guard, counters compiled only on request, the program cache, and agreement
with a numpy brute force (the contract rules themselves live in tests/conformance)."""
from __future__ import annotations

import os
import subprocess
import sys

import time

import numpy as np
import pytest

cl = pytest.importorskip("pyopencl")

import renderers._opencl as ocl  # noqa: E402
from harness.contract import RayBatch  # noqa: E402
from harness.errors import UserError  # noqa: E402
from renderers._kdtree import build_kdtree  # noqa: E402
from renderers.opencl import OpenCL  # noqa: E402
from renderers.opencl_kd import MAX_STACK, OpenCLKd, stack_size_for  # noqa: E402
from scenes.model import Camera, Scene  # noqa: E402
from tests.conformance.checks import assert_hits_bitwise_equal  # noqa: E402

pytestmark = pytest.mark.skipif(not ocl.all_devices(), reason="no OpenCL platform (pip install pocl-binary-distribution)")


def make_scene(vertices, faces) -> Scene:
    return Scene("t", np.asarray(vertices, np.float32), np.asarray(faces, np.int32),
                 np.full(3, 0.8, np.float32), Camera(np.array([0.0, 0.0, 5.0]), np.zeros(3)))


def soup(m: int, seed: int = 12345) -> Scene:
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-1, 1, (m, 1, 3))
    v = (centres + rng.normal(0, 0.2, (m, 3, 3))).reshape(-1, 3)
    return make_scene(v, np.arange(3 * m).reshape(m, 3))


def numpy_closest(scene: Scene, rays: RayBatch):
    """Float32 Möller–Trumbore over all (ray, triangle) pairs, same operation order as the kernels;
    returns (t, prim) with the lowest index winning ties."""
    tri = scene.vertices[scene.faces].astype(np.float32)
    p0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    o = rays.origins[:, None, :]
    d = rays.directions[:, None, :]
    with np.errstate(all="ignore"):
        px = d[..., 1] * e2[:, 2] - d[..., 2] * e2[:, 1]
        py = d[..., 2] * e2[:, 0] - d[..., 0] * e2[:, 2]
        pz = d[..., 0] * e2[:, 1] - d[..., 1] * e2[:, 0]
        det = e1[:, 0] * px + e1[:, 1] * py + e1[:, 2] * pz
        inv = np.float32(1.0) / det
        tx, ty, tz = o[..., 0] - p0[:, 0], o[..., 1] - p0[:, 1], o[..., 2] - p0[:, 2]
        u = (tx * px + ty * py + tz * pz) * inv
        qx = ty * e1[:, 2] - tz * e1[:, 1]
        qy = tz * e1[:, 0] - tx * e1[:, 2]
        qz = tx * e1[:, 1] - ty * e1[:, 0]
        v = (d[..., 0] * qx + d[..., 1] * qy + d[..., 2] * qz) * inv
        t = (e2[:, 0] * qx + e2[:, 1] * qy + e2[:, 2] * qz) * inv
        ok = ((det != 0) & (u >= 0) & (u <= 1) & (v >= 0) & (u + v <= 1)
              & (t >= rays.tmin[:, None]) & (t <= rays.tmax[:, None]))
    t = np.where(ok, t, np.inf)
    prim = np.argmin(t, axis=1).astype(np.int32)
    best = t[np.arange(len(t)), prim]
    prim[~np.isfinite(best)] = -1
    return best, prim


def hard_rays(scene: Scene, tree, n: int, seed: int = 7) -> RayBatch:
    """Random rays plus zero / -0.0 direction components and origins on the tree's split planes."""
    rng = np.random.default_rng(seed)
    o = rng.uniform(-1.5, 1.5, (n, 3)).astype(np.float32)
    d = rng.normal(size=(n, 3)).astype(np.float32)
    q = n // 6
    d[:q, 0] = 0.0
    d[q:2 * q, 1] = -0.0
    d[2 * q:3 * q, :2] = 0.0
    interior = np.flatnonzero((tree.nodes[:, 1] & 3) != 3)
    if len(interior):
        pick = interior[rng.integers(0, len(interior), 2 * q)]
        axis = (tree.nodes[pick, 1] & 3).astype(int)
        split = tree.nodes[pick, 0].view(np.float32)
        rows = np.arange(3 * q, 5 * q)
        o[rows, axis] = split                      # origin exactly on a split plane ...
        d[rows[:q], axis[:q]] = 0.0                # ... half of them lying in it
    return RayBatch.make(o, d)


# --------------------------------------------------------------------------- devices


def test_device_cpu_selects_a_cpu_device():
    r = OpenCL(device="cpu")
    info = r.build(soup(4))
    assert "CPU" in info.extra["device_type"]
    assert info.extra["compute_units"] >= 1 and info.extra["driver_version"]


def test_device_unknown_substring_lists_the_devices_found():
    r = OpenCLKd(device="no-such-device-xyz")
    with pytest.raises(UserError) as exc:
        r.build(soup(4))
    msg = str(exc.value)
    assert "'no-such-device-xyz'" in msg and "found:" in msg
    p, d = ocl.all_devices()[0]
    assert d.name.strip() in msg


def test_probe_names_the_device_or_why_not():
    ok = ocl.probe_device("cpu")
    assert ok.available and ok.detail
    bad = ocl.probe_device("no-such-device-xyz")
    assert not bad.available and "no-such-device-xyz" in bad.reason


# --------------------------------------------------------------------------- ICD fix-up


def test_icd_fixup_writes_nvidia_icd_and_keeps_registered_ones(tmp_path):
    lib = tmp_path / "lib" / ocl.NVIDIA_LIB
    lib.parent.mkdir()
    lib.write_bytes(b"")
    vendors = tmp_path / "vendors"
    vendors.mkdir()
    (vendors / "intel.icd").write_text("libintelocl.so\n")
    env = {"OCL_ICD_VENDORS": str(vendors)}
    note = ocl.setup_nvidia_icd(env=env, lib_path=str(lib), folder=tmp_path / "cache")
    assert note == f"wrote {tmp_path / 'cache' / 'nvidia.icd'} naming {lib}"
    assert env["OCL_ICD_VENDORS"] == str(tmp_path / "cache")
    icds = ocl.registered_icds([env["OCL_ICD_VENDORS"]])
    assert sorted(icds.values()) == sorted([str(lib), "libintelocl.so"])
    # A child process inheriting the variable reuses the folder and still says so.
    again = ocl.setup_nvidia_icd(env=dict(env), lib_path=str(lib), folder=tmp_path / "other")
    assert again == f"using {tmp_path / 'cache' / 'nvidia.icd'} naming {lib}"
    assert not (tmp_path / "other").exists()
    # Writing twice (another process) leaves the same set of files.
    ocl.setup_nvidia_icd(env={"OCL_ICD_VENDORS": str(vendors)}, lib_path=str(lib), folder=tmp_path / "cache")
    assert sorted(p.name for p in (tmp_path / "cache").glob("*.icd")) == ["kept0-intel.icd", "nvidia.icd"]


def test_icd_fixup_does_nothing_when_nvidia_is_registered(tmp_path):
    vendors = tmp_path / "vendors"
    vendors.mkdir()
    (vendors / "nvidia.icd").write_text("libnvidia-opencl.so.1\n")
    env = {"OCL_ICD_VENDORS": str(vendors)}
    assert ocl.setup_nvidia_icd(env=env, lib_path="/x/libnvidia-opencl.so.1", folder=tmp_path / "c") is None
    assert env == {"OCL_ICD_VENDORS": str(vendors)} and not (tmp_path / "c").exists()


def test_icd_fixup_can_be_turned_off(tmp_path):
    env = {"RAYBENCH_OPENCL_ICD_FIXUP": "0"}
    assert ocl.setup_nvidia_icd(env=env, lib_path="/x/libnvidia-opencl.so.1", folder=tmp_path) is None
    assert "OCL_ICD_VENDORS" not in env


def test_icd_fixup_runs_at_import_and_keeps_pocl_visible(tmp_path):
    """The whole import-time path in a fresh process: a stand-in (empty) NVIDIA library is
    registered before pyopencl's first platform query, said on stderr, and the bundled PoCL
    stays visible (the loader skips the library it cannot load)."""
    lib = tmp_path / ocl.NVIDIA_LIB
    lib.write_bytes(b"")
    env = {k: v for k, v in os.environ.items() if k != "OCL_ICD_VENDORS"}
    env.update(RAYBENCH_NVIDIA_OPENCL_LIB=str(lib), XDG_CACHE_HOME=str(tmp_path / "cache"))
    code = ("import os, renderers._opencl as o; print(o.ICD_NOTE); print(os.environ['OCL_ICD_VENDORS']); "
            "print(len(o.all_devices()))")
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    note, vendors, n_devices = proc.stdout.split("\n")[:3]
    folder = tmp_path / "cache" / "raybench" / "opencl-vendors"
    assert note == f"wrote {folder / 'nvidia.icd'} naming {lib}" and vendors == str(folder)
    assert f"raybench opencl: {note}" in proc.stderr
    assert int(n_devices) == len(ocl.all_devices())


def test_find_nvidia_lib_reads_ldconfig_then_folders(tmp_path):
    lib = tmp_path / ocl.NVIDIA_LIB
    assert ocl.find_nvidia_opencl_lib(search_dirs=[str(tmp_path)], ldconfig_output="") is None
    lib.write_bytes(b"")
    assert ocl.find_nvidia_opencl_lib(search_dirs=[str(tmp_path)], ldconfig_output="") == str(lib)
    ld = f"\tlibnvidia-opencl.so.1 (libc6,x86-64) => {lib}\n"
    assert ocl.find_nvidia_opencl_lib(search_dirs=[], ldconfig_output=ld) == str(lib)


# --------------------------------------------------------------------------- stack guard


class HandTree:
    """A FlatKdTree-like object built by hand (the layout of renderers/_kdtree.py)."""

    def __init__(self, nodes, tri_index, lo, hi, max_depth):
        self.nodes = np.asarray(nodes, np.uint32).reshape(-1, 2)
        self.tri_index = np.asarray(tri_index, np.int32)
        self.lo = np.asarray(lo, np.float32)
        self.hi = np.asarray(hi, np.float32)
        self.max_depth = max_depth
        leaf = (self.nodes[:, 1] & 3) == 3
        self.n_leaves = int(leaf.sum())
        self.n_empty_leaves = int((leaf & ((self.nodes[:, 1] >> 2) == 0)).sum())
        self.tri_refs = len(self.tri_index)
        self.mean_leaf_tris = self.tri_refs / max(self.n_leaves, 1)
        self.nbytes = self.nodes.nbytes + self.tri_index.nbytes


def interior(axis, split, above):
    return (int(np.float32(split).view(np.uint32)), axis | (above << 2))


def leaf(first, count):
    return (first, 3 | (count << 2))


def chain_tree(claimed_depth):
    """Three nested x splits whose below child is interior: a +x ray pushes three far children.
    The only triangle lies beyond x = 0.75 (node 6)."""
    nodes = [interior(0, 0.75, 6), interior(0, 0.5, 5), interior(0, 0.25, 4),
             leaf(0, 0), leaf(0, 0), leaf(0, 0), leaf(0, 1)]
    return HandTree(nodes, [0], [-1, -1, -1], [1, 1, 1], claimed_depth)


def chain_scene():
    return make_scene([[0.9, -1, -1], [0.9, 1, -1], [0.9, 0, 1]], [[0, 1, 2]])


def test_stack_size_is_depth_plus_one_and_capped():
    assert stack_size_for(0) == 1 and stack_size_for(MAX_STACK - 1) == MAX_STACK
    with pytest.raises(UserError, match="Lower max_depth"):
        stack_size_for(MAX_STACK)


def test_tree_deeper_than_the_kernel_is_refused_before_launch():
    r = OpenCLKd(device="cpu")
    with pytest.raises(UserError, match=f"{MAX_STACK + 6} levels deep"):
        r._build_from_tree(chain_scene(), chain_tree(MAX_STACK + 6))
    with pytest.raises(RuntimeError, match="before build"):
        r.intersect(RayBatch.make([[-1, 0, 0]], [[1, 0, 0]]))


def test_hand_built_tree_finds_the_hit_behind_three_pushes():
    r = OpenCLKd(device="cpu")
    r._build_from_tree(chain_scene(), chain_tree(3))
    hits = r.intersect(RayBatch.make([[-0.9, 0, 0]], [[1, 0, 0]]), counters=True)
    assert hits.prim[0] == 0 and np.isclose(hits.t[0], 1.8)
    assert hits.nodes[0] == 7 and hits.tris[0] == 1


def test_tree_lying_about_its_depth_is_an_error_not_an_overflow():
    r = OpenCLKd(device="cpu")
    r._build_from_tree(chain_scene(), chain_tree(1))  # STACK_SIZE 2 < the 3 pushes needed
    rays = RayBatch.make([[-0.9, 0, 0]], [[1, 0, 0]])
    # the plain traversal (counting program, any hit) pushes all three far children
    with pytest.raises(RuntimeError, match="stack overflow"):
        r.intersect(rays, counters=True)
    with pytest.raises(RuntimeError, match="stack overflow"):
        r.occluded(rays)
    # closest hit without counters goes past the two empty ones (KD_EMPTY): one push
    assert r.intersect(rays).prim[0] == 0


# --------------------------------------------------------------------------- agreement


@pytest.mark.parametrize("make", [lambda: OpenCL(device="cpu"),
                                  lambda: OpenCLKd(device="cpu", split="median"),
                                  lambda: OpenCLKd(device="cpu", split="sah")],
                         ids=["opencl", "opencl-kd-median", "opencl-kd-sah"])
def test_agrees_with_numpy_brute_force_on_random_soup(make):
    scene = soup(300)
    tree = build_kdtree(scene.vertices, scene.faces, split="median")
    rays = hard_rays(scene, tree, 3000)
    t_ref, prim_ref = numpy_closest(scene, rays)
    r = make()
    r.build(scene)
    hits = r.intersect(rays)
    assert not np.isnan(hits.t).any() and not np.isnan(hits.u).any() and not np.isnan(hits.v).any()
    bad = np.flatnonzero(hits.prim != prim_ref)
    assert len(bad) == 0, f"{len(bad)} rays differ from numpy (first: ray {bad[0]}, " \
        f"prim {hits.prim[bad[0]]} vs {prim_ref[bad[0]]}, t {hits.t[bad[0]]} vs {t_ref[bad[0]]})"
    assert np.array_equal(hits.t, t_ref)
    occ_rays = RayBatch(rays.origins, rays.directions, rays.tmin,
                        np.where(np.isfinite(t_ref), t_ref * np.float32(0.999), np.float32(1.0)).astype(np.float32))
    occ = r.occluded(occ_rays)
    assert np.array_equal(occ, numpy_closest(scene, occ_rays)[1] >= 0)
    # Finite intervals, some starting behind the origin: the interval logic must not assume tmin = 0.
    rng = np.random.default_rng(3)
    tmin = rng.uniform(-2, 1, len(rays)).astype(np.float32)
    cut = RayBatch(rays.origins, rays.directions, tmin, (tmin + rng.uniform(0, 3, len(rays))).astype(np.float32))
    t_cut, prim_cut = numpy_closest(scene, cut)
    assert np.array_equal(r.intersect(cut).prim, prim_cut)
    assert np.array_equal(r.occluded(cut), prim_cut >= 0)


# --------------------------------------------------------------------------- counters, cache


def test_counters_are_compiled_in_only_on_request():
    scene = soup(50)
    r = OpenCLKd(device="cpu")
    r.build(scene)
    rays = hard_rays(scene, build_kdtree(scene.vertices, scene.faces), 200)
    plain = r.intersect(rays)
    assert plain.nodes is None and plain.tris is None
    counted = r.intersect(rays, counters=True)
    assert np.array_equal(counted.prim, plain.prim)
    assert counted.nodes.min() >= 0 and counted.nodes.max() >= 1 and counted.tris.sum() > 0
    p_plain, _, _ = r._program_for(False)
    p_count, _, _ = r._program_for(True)
    # Two extra kernel arguments (nodes_out, tris_out) exist only with -D COUNTERS.
    assert ocl.get_kernel(p_count, "intersect_kd").num_args == ocl.get_kernel(p_plain, "intersect_kd").num_args + 2


def test_program_is_built_once_per_context_and_reused():
    scene = soup(20)
    first = OpenCL(device="cpu").build(scene)   # may or may not be cached by earlier tests
    before = ocl.program_cache_size()
    second = OpenCL(device="cpu").build(scene)
    assert second.compile_s == 0.0 and second.extra["program_cached"] is True
    assert ocl.program_cache_size() == before
    assert first.extra["device"] == second.extra["device"]


def test_results_independent_of_batch_split_and_no_nan_on_empty_inputs():
    scene = soup(100)
    r = OpenCLKd(device="cpu")
    r.build(scene)
    rays = hard_rays(scene, build_kdtree(scene.vertices, scene.faces), 500)
    whole = r.intersect(rays)
    parts = [r.intersect(rays.subset(slice(i, i + 37))) for i in range(0, 500, 37)]
    assert np.array_equal(np.concatenate([p.prim for p in parts]), whole.prim)
    assert len(r.intersect(rays.subset(slice(0, 0)))) == 0


def test_explicit_work_group_size_gives_the_same_hits():
    scene = soup(80)
    rays = hard_rays(scene, build_kdtree(scene.vertices, scene.faces), 333)  # not a multiple of 48
    a, b = OpenCLKd(device="cpu"), OpenCLKd(device="cpu", work_group_size=48)
    a.build(scene)
    b.build(scene)
    assert np.array_equal(a.intersect(rays).prim, b.intersect(rays).prim)


@pytest.mark.parametrize("w,h,tiled", [(64, 32, True), (16, 12, True), (30, 22, False), (8, 3, False)])
def test_kd_tiles_trace_every_ray_once_with_the_same_hits(w, h, tiled):
    """Camera rays are traced 8×4 pixel tiles per 32 work-items when both sides allow it (else
    in order): hits, barycentrics and counters equal the untiled kernel's ray for ray; with a
    wrong work-item -> ray map, rays would be traced twice and others never (their outputs left
    as whatever the buffer held)."""
    from harness.pipeline import primary_rays
    from scenes.library import from_spec

    scene = from_spec("blob:3000")
    rays = primary_rays(scene.camera.with_resolution(w, h))
    # the one-ray kernel (the GPU's); on a CPU device the default is the packet kernel
    a, b = OpenCLKd(device="cpu", packets="off"), OpenCLKd(device="cpu", packets="off", tiles=False)
    a.build(scene)
    b.build(scene)
    assert (a._tile_width(rays) == w) is tiled and b._tile_width(rays) == 0
    for counters in (False, True):
        x, y = a.intersect(rays, counters=counters), b.intersect(rays, counters=counters)
        for f in ("t", "prim", "u", "v") + (("nodes", "tris") if counters else ()):
            assert np.array_equal(getattr(x, f), getattr(y, f)), f
    assert 0.05 < x.hit.mean() < 0.95


def test_kd_packets_are_on_for_cpu_devices_and_match_the_one_ray_kernel_bit_for_bit():
    """The CPU packet kernel (-D PACKETS, 16 rays a work-item in float16) against the one-ray
    kernel: coherent camera rays in 4×4 tiles (ragged edges too) and, forced on, without the
    width hint, incoherent random rays with zero direction components and origins on or in split
    planes (packets that fall back lane by lane), and tmin / tmax cuts. Auto packs camera rays
    only: a batch without an image width need not be coherent."""
    from harness.pipeline import primary_rays
    from scenes.library import from_spec

    scene = from_spec("blob:5000")
    auto, on, off = (OpenCLKd(device="cpu", packets=p) for p in ("auto", "on", "off"))
    for r in (auto, on, off):
        r.build(scene)
    img = primary_rays(scene.camera.with_resolution(8, 8))
    bare = RayBatch(img.origins, img.directions, img.tmin, img.tmax)
    assert auto._use_packets(False, img) and not auto._use_packets(False, bare)
    assert not auto._use_packets(True, img) and not off._use_packets(False, img) and on._use_packets(False, bare)
    for w, h in ((64, 48), (30, 22), (3, 7)):
        rays = primary_rays(scene.camera.with_resolution(w, h))
        flat = RayBatch(rays.origins, rays.directions, rays.tmin, rays.tmax)
        ref = off.intersect(rays)
        assert_hits_bitwise_equal(auto.intersect(rays), ref, f"tiles {w}x{h}")
        assert_hits_bitwise_equal(on.intersect(flat), ref, f"linear {w}x{h}")
    assert 0.05 < ref.hit.mean() < 0.95
    hard = hard_rays(scene, build_kdtree(scene.vertices, scene.faces), 1001)
    assert_hits_bitwise_equal(on.intersect(hard), off.intersect(hard), "hard rays")
    rng = np.random.default_rng(3)
    rays = primary_rays(scene.camera.with_resolution(40, 40))
    cut = RayBatch.make(rays.origins, rays.directions, rng.random(len(rays)) * 2.0,
                        np.where(rng.random(len(rays)) < 0.5, rng.random(len(rays)) * 4.0 + 2.0, np.inf))
    assert_hits_bitwise_equal(on.intersect(cut), off.intersect(cut), "tmin/tmax cuts")


def test_last_timing_splits_upload_kernel_download():
    scene = soup(30)
    r = OpenCL(device="cpu")
    r.build(scene)
    r.intersect(RayBatch.make(np.zeros((10, 3)), np.ones((10, 3))))
    lt = r.last_timing
    assert lt["rays"] == 10
    assert all(lt[k] >= 0 for k in ("upload_s", "kernel_s", "download_s"))
    assert lt["total_s"] >= lt["upload_s"] + lt["download_s"]


@pytest.mark.parametrize("make", [lambda: OpenCL(device="cpu"), lambda: OpenCLKd(device="cpu")])
def test_device_seconds_is_the_kernel_event_time_of_that_call(make):
    r = make()
    r.build(soup(30))
    rays = RayBatch.make(np.zeros((64, 3)), np.ones((64, 3)))
    t0 = time.perf_counter()
    resident = r.intersect_prepared(r.prepare(rays, "primary"))
    wall = time.perf_counter() - t0
    sec = r.device_seconds(resident)
    assert sec == r.last_timing["kernel_s"] and 0 < sec <= wall
    assert r.device_seconds(r.occluded_prepared(r.prepare(rays.subset(slice(0, 0)), "shadow"))) == 0.0


def test_kd_negative_zero_direction_from_the_root_box_slab_hits():
    """Regression: d = -0.0 with the origin on the root box's lo slab made (hi - o) * (1/-0)
    = -inf and emptied the ray interval, so opencl-kd missed (hard case axis_aligned: 20 %)."""
    v = np.array([[0, 0, 1], [1, 0, 1], [0, 1, 1], [0, 0, 2], [1, 0, 2], [0, 1, 2]], np.float32)
    f = np.array([[0, 1, 2], [3, 4, 5]], np.int32)
    scene = Scene("slab", v, f, (0.5, 0.5, 0.5), Camera(eye=(0.2, 0.2, -3), look_at=(0.2, 0.2, 1)))
    r = OpenCLKd(device="cpu")
    r.build(scene)
    # origins on the box's lo slabs x = 0 and y = 0, directions with -0.0 components
    o = np.array([[0.0, 0.2, 0.0], [0.2, 0.0, 0.0], [0.0, 0.0, 0.0]], np.float32)
    d = np.array([[-0.0, -0.0, 1.0], [-0.0, -0.0, 1.0], [-0.0, 0.0, 1.0]], np.float32)
    hits = r.intersect(RayBatch.make(o, d))
    np.testing.assert_array_equal(hits.prim, [0, 0, 0])
    np.testing.assert_allclose(hits.t, [1.0, 1.0, 1.0])
    assert r.occluded(RayBatch.make(o, d)).all()


@pytest.mark.parametrize("params", [dict(split="sah", empty_bonus=0.2), dict(split="median", max_depth=14)])
def test_kd_agrees_with_kd_cpu_on_trees_of_mostly_empty_leaves(params):
    """Closest-hit rays go past empty leaves (kd-cpu's packets, opencl-kd's kernels), the counting
    programs and opencl-kd's any-hit rays enter them: on trees where most leaves are empty,
    opencl-kd's one-ray and packet kernels give kd-cpu's hits bit for bit, its counting program
    kd-cpu's node and triangle counts, and both give the same occlusion answers on shadow rays,
    in fast and robust mode."""
    from harness.pipeline import primary_rays, shadow_rays
    from renderers._kdtree import LEAF
    from renderers.kd_cpu import KdCpu
    from scenes.library import from_spec

    scene = from_spec("mount:triangles=6000")
    ref = KdCpu(**params)
    ref.build(scene)
    leaf = (ref._tree.nodes[:, 1] & 3) == LEAF
    assert (leaf & ((ref._tree.nodes[:, 1] >> 2) == 0)).sum() > 0.3 * leaf.sum()
    one, pk = OpenCLKd(device="cpu", packets="off", **params), OpenCLKd(device="cpu", packets="on", **params)
    for r in (one, pk):
        r.build(scene)
    rays = primary_rays(scene.camera.with_resolution(48, 48))
    want = ref.intersect(rays)
    assert 0.05 < want.hit.mean()
    for label, r in (("one-ray", one), ("packets", pk)):
        assert_hits_bitwise_equal(r.intersect(rays), want, f"{params} {label}")
    counted, want_c = one.intersect(rays, counters=True), ref.intersect(rays, counters=True)
    assert np.array_equal(counted.nodes, want_c.nodes) and np.array_equal(counted.tris, want_c.tris)
    shadows = shadow_rays(scene, rays, want).batch
    occ = ref.occluded(shadows)
    assert 0.01 < occ.mean() < 0.99
    assert np.array_equal(np.asarray(one.occluded(shadows)), occ)
    rk, ro = KdCpu(robust=True, **params), OpenCLKd(device="cpu", robust=True, **params)
    rk.build(scene)
    ro.build(scene)
    assert_hits_bitwise_equal(ro.intersect(rays), rk.intersect(rays), f"{params} robust")
    assert np.array_equal(np.asarray(ro.occluded(shadows)), np.asarray(rk.occluded(shadows)))
