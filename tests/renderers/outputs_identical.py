"""Every renderer's answers, bit for bit, against another commit's: a refactoring check.

    python tests/renderers/outputs_identical.py --against REV [--out DIR] [--meshes DIR]
    python tests/renderers/outputs_identical.py dump FILE.npz          # this tree's answers
    python tests/renderers/outputs_identical.py compare BASE.npz HEAD.npz

``--against REV`` puts REV in a detached ``git worktree`` (kept under ``--out``, so a second run
reuses it and its numba cache), writes REV's answers with this very script run on REV's code
(REV's tree first on ``PYTHONPATH``, as the paired gate's base side runs), then this tree's
(this tree first),
and compares them: every array as raw bytes, so a changed last bit, a -0.0 for a +0.0 or a NaN
payload shows. Exit 0 when every array is identical, 1 otherwise (the first differing rays of
each array are printed).

What is compared, per renderer variant (``VARIANTS``: every registered renderer, each in the
modes a refactoring of the packet and kernel code can reach) and per scene (real meshes from
``--meshes``, and every hard case of ``scenes.hardcases``):
- camera rays as an image (``RayBatch.width`` set: kd-cpu's and bvh-cpu's tile packets), at a
  size whose tiles are clipped at the right and bottom edges, and at a size of whole 8×4 tiles
  (the OpenCL tree kernels take their tile order only then);
- the same rays as a flat batch (no width: single rays or consecutive packets);
- the same rays with counters (nodes, triangles, boxes), where the renderer counts;
- shadow rays (made once from the oracle's camera hits, so both sides trace the same rays),
  through ``occluded`` (any-hit packets) and ``intersect``;
- a hard case's own rays through ``intersect`` (with counters where counted) and ``occluded``.
Only the public contract is used (registry, ``RayBatch``, ``harness.pipeline``), so the script
runs unchanged on older commits.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
MESHES = ("dragon_res4.ply.gz", "bunny_res2.ply")
WIDTH, HEIGHT = 130, 98  # not multiples of the 4x4 tiles: the last tiles are clipped
TILED = 128, 96  # multiples of the OpenCL kernels' 8x4 tiles
# (renderer, params): the default mode and every mode with a kernel of its own
VARIANTS = [
    ("oracle", {}),
    ("naive", {}), ("naive", {"robust": True}),
    ("kd-cpu", {}), ("kd-cpu", {"split": "median"}), ("kd-cpu", {"robust": True}),
    ("kd-cpu", {"packets": False}), ("kd-cpu", {"split": "median", "robust": True}),
    ("bvh-cpu", {}), ("bvh-cpu", {"robust": True}), ("bvh-cpu", {"packets": False}),
    ("bvh-cpu", {"width": 4}), ("bvh-cpu", {"width": 8}), ("bvh-cpu", {"width": 4, "robust": True}),
    ("bvh-cpu", {"width": 8, "robust": True}),
    ("opencl", {}), ("opencl", {"robust": True}),
    ("opencl-kd", {}), ("opencl-kd", {"packets": "off"}), ("opencl-kd", {"robust": True}),
    ("opencl-bvh", {}), ("opencl-bvh", {"robust": True}),
    ("opencl-cwbvh", {}), ("opencl-cwbvh", {"robust": True}),
    ("embree", {}), ("mitsuba", {}),
]


def _label(name: str, params: dict) -> str:
    return name + ("(" + ",".join(f"{k}={v}" for k, v in params.items()) + ")" if params else "")


def _scenes(meshes: Path):
    """(label, scene, camera rays or None, tiled camera rays or None, case rays or None) for
    the meshes found and every hard case."""
    from harness import pipeline
    from harness.contract import RayBatch
    from scenes import hardcases
    from scenes.loaders import load_mesh

    for m in MESHES:
        path = meshes / m
        if not path.exists():
            print(f"outputs: {path} is absent; that mesh is not compared", file=sys.stderr)
            continue
        scene = load_mesh(path)
        yield (m.split(".")[0], scene, pipeline.primary_rays(scene.camera.with_resolution(WIDTH, HEIGHT)),
               pipeline.primary_rays(scene.camera.with_resolution(*TILED)), None)
    for name in hardcases.HARD_CASES:
        case = hardcases.get_case(name)
        yield f"hardcase:{name}", case.scene, None, None, RayBatch(*case.rays)


def _hits(out: dict, key: str, hits) -> None:
    for field in ("t", "prim", "u", "v", "nodes", "tris", "boxes"):
        a = getattr(hits, field, None)
        if a is not None:
            out[f"{key}|{field}"] = np.ascontiguousarray(a)


def dump(path: Path, meshes: Path, only: list[str] | None = None) -> None:
    """Write every variant's answers on every scene to ``path`` (npz, keys
    ``variant|scene|rays|field``)."""
    from harness import pipeline, registry
    from harness.contract import RayBatch

    out: dict[str, np.ndarray] = {}
    scenes = list(_scenes(meshes))
    oracle = registry.create("oracle")
    shadows = {}
    for label, scene, cam, _, _ in scenes:
        if cam is not None:
            oracle.build(scene)
            shadows[label] = pipeline.shadow_rays(scene, cam, oracle.intersect(cam)).batch
    oracle.close()
    for name, params in VARIANTS:
        if only and name not in only:
            continue
        avail = registry.probe(name)
        if not avail.available:
            print(f"outputs: {name}: {avail.describe()}; not compared", file=sys.stderr)
            continue
        r = registry.create(name, params)
        counts = type(r).capabilities_for(r.params).counters
        v = _label(name, params)
        for label, scene, cam, tiled, case in scenes:
            r.build(scene)
            if cam is not None:
                flat = RayBatch(cam.origins, cam.directions, cam.tmin, cam.tmax)
                _hits(out, f"{v}|{label}|camera", r.intersect(cam))
                _hits(out, f"{v}|{label}|tiled", r.intersect(tiled))
                _hits(out, f"{v}|{label}|flat", r.intersect(flat))
                if counts:
                    _hits(out, f"{v}|{label}|counters", r.intersect(cam, counters=True))
                    _hits(out, f"{v}|{label}|tiled-counters", r.intersect(tiled, counters=True))
                sh = shadows[label]
                out[f"{v}|{label}|shadow|occluded"] = np.asarray(r.occluded(sh))
                _hits(out, f"{v}|{label}|shadow", r.intersect(sh))
            else:
                _hits(out, f"{v}|{label}|rays", r.intersect(case))
                if counts:
                    _hits(out, f"{v}|{label}|counters", r.intersect(case, counters=True))
                out[f"{v}|{label}|rays|occluded"] = np.asarray(r.occluded(case))
        r.close()
        print(f"outputs: {v} done", file=sys.stderr, flush=True)
    np.savez(path, **out)


def compare(base_path: Path, head_path: Path) -> int:
    """Print every array that differs (first rays that differ); 0 when all are identical."""
    base, head = np.load(base_path), np.load(head_path)
    bad = 0
    for key in sorted(set(base.files) - set(head.files)):
        print(f"only in base: {key}")
        bad += 1
    for key in sorted(set(head.files) - set(base.files)):
        print(f"only in head: {key}")
        bad += 1
    same = 0
    for key in sorted(set(base.files) & set(head.files)):
        a, b = base[key], head[key]
        if a.shape != b.shape or a.dtype != b.dtype:
            print(f"{key}: {a.dtype}{a.shape} vs {b.dtype}{b.shape}")
            bad += 1
            continue
        diff = np.flatnonzero((a.view(np.uint8).reshape(len(a), -1) != b.view(np.uint8).reshape(len(b), -1)).any(axis=1)) \
            if len(a) else np.zeros(0, np.int64)
        if len(diff):
            i = diff[:3]
            print(f"{key}: {len(diff)} of {len(a)} differ (first: rays {i.tolist()}: {a[i].tolist()} vs {b[i].tolist()})")
            bad += 1
        else:
            same += 1
    variants = {k.split("|")[0] for k in base.files}
    print(f"outputs: {same} arrays identical, {bad} differ or are missing ({len(variants)} renderer variants)")
    return 1 if bad else 0


def _worktree(rev: str, out: Path) -> Path:
    tree = out / "tree"
    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--verify", f"{rev}^{{commit}}"],
                         capture_output=True, text=True, check=True).stdout.strip()
    if tree.exists():
        subprocess.run(["git", "-C", str(tree), "checkout", "--detach", "--quiet", sha], check=True)
    else:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "--quiet", str(tree), sha], check=True)
    return tree


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", metavar="REV", help="compare this tree's answers with REV's")
    ap.add_argument("--out", type=Path, default=Path("/tmp/raybench-outputs"), help="work folder")
    ap.add_argument("--meshes", type=Path, default=Path(os.environ.get("RAYBENCH_MESHES", ROOT.parent / "shared" / "meshes")))
    ap.add_argument("--renderer", action="append", help="only this renderer (repeatable)")
    ap.add_argument("cmd", nargs="*", help="dump FILE | compare BASE HEAD")
    a = ap.parse_args(argv)
    if a.cmd[:1] == ["dump"] and len(a.cmd) == 2:
        dump(Path(a.cmd[1]), a.meshes, a.renderer)
        return 0
    if a.cmd[:1] == ["compare"] and len(a.cmd) == 3:
        return compare(Path(a.cmd[1]), Path(a.cmd[2]))
    if not a.against or a.cmd:
        ap.error("give --against REV, or dump FILE, or compare BASE HEAD")
    a.out.mkdir(parents=True, exist_ok=True)
    tree = _worktree(a.against, a.out)
    extra = [x for r in a.renderer or [] for x in ("--renderer", r)]
    base_env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=str(a.out / "numba-base"))
    script = [sys.executable, str(Path(__file__).resolve()), "--meshes", str(a.meshes), *extra, "dump"]
    subprocess.run([*script, str(a.out / "base.npz")], cwd=tree, env=base_env, check=True)
    # this tree first on the path too: a script's own folder, not the working directory, is
    # put there, and an installed raybench may point at another checkout
    head_env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p))
    subprocess.run([*script, str(a.out / "head.npz")], cwd=ROOT, env=head_env, check=True)
    return compare(a.out / "base.npz", a.out / "head.npz")


if __name__ == "__main__":
    sys.exit(main())
