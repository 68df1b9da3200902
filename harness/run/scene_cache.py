"""The per-scene cache of a store: keyed by what the scene is made of, stored without pickle.

A run builds each scene once (a decimated mesh is slow to make) and every later cell of that
scene reads it from ``<store>/cache/<key>/scene/``. Stores are shared (CI artefacts, cluster
workers, a colleague's results), so nothing in the cache may run code or stand in for another
mesh:

- **Format.** One ``.npy`` per array (``vertices``, ``faces``, ``albedo``), read with
  ``allow_pickle=False`` (memory-mapped when large, so a big mesh is paged in rather than
  copied), and ``meta.json`` for the rest (name, camera, lights, ambient, the float32
  precision count). A file that does not parse, has the wrong dtype or shape, or fails the
  Scene's own checks is a cache miss: the scene is built again and the entry replaced. Pickle
  was the format before and was dropped: unpickling a planted ``scene.pkl`` runs its code.
- **Key.** ``content_key`` hashes the scene's recipe key (the suite's entry, the rays) with what
  the scene is made of: for a mesh file its size, mtime and SHA-256 (and those of the
  ``.mtl`` / glTF buffers it names), for a generator the code that makes it (the ``scenes``
  package's sources and the versions of numpy, trimesh and fast-simplification). A mesh
  replaced under the same path, or a generator changed by a commit, gets a new key, hence a new
  scene and new reference data. Hashing a large mesh is done once per (path, size, mtime_ns)
  and remembered in ``<cache>/raybench/file-hashes.json`` (``$RAYBENCH_CACHE``,
  ``$XDG_CACHE_HOME`` or ``~/.cache``) by size, mtime, ctime and inode: a rewrite that restores
  the size and mtime (``cp -p``, ``touch -r``) still changes the ctime, which no user call can
  set back, so it is hashed again.
- The cell ids keep the recipe key (``ScenePlan.ident``): a baseline or ``--resume`` names a
  cell by what the suite asked for, and the cache by what was traced.
"""
from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
import tempfile
import threading
from pathlib import Path
from typing import Any, Callable

import numpy as np

from harness.errors import UserError
from harness.store import safe_io

FORMAT = 1
SCENE_DIR = "scene"
META = "meta.json"
ARRAYS = {"vertices": ("float32", 2), "faces": ("int32", 2), "albedo": ("float32", 2)}
MMAP_BYTES = 64 << 20  # arrays larger than this are memory-mapped rather than read
MAX_META_BYTES = 1 << 20
_HASH_CHUNK = 1 << 20
_memo_lock = threading.Lock()


# --------------------------------------------------------------------------- keys


def user_cache_dir() -> Path:
    """``$RAYBENCH_CACHE``, else ``$XDG_CACHE_HOME/raybench``, else ``~/.cache/raybench``."""
    base = os.environ.get("RAYBENCH_CACHE")
    if base:
        return Path(base)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "raybench"


def _memo_path() -> Path:
    return user_cache_dir() / "file-hashes.json"


def _read_memo() -> dict:
    try:
        memo = json.loads(_memo_path().read_text())
        return memo if isinstance(memo, dict) else {}
    except (OSError, ValueError):
        return {}


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file, remembered by (resolved path, size, mtime, ctime, inode) across processes."""
    p = Path(path).resolve()
    st = p.stat()
    key = str(p)
    with _memo_lock:
        seen = _read_memo().get(key)
    stamp = {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "ctime_ns": st.st_ctime_ns, "inode": st.st_ino}
    if isinstance(seen, dict) and all(seen.get(k) == v for k, v in stamp.items()) \
            and isinstance(seen.get("sha256"), str):
        return seen["sha256"]
    h = hashlib.sha256()
    with open(p, "rb") as fh:
        for chunk in iter(lambda: fh.read(_HASH_CHUNK), b""):
            h.update(chunk)
    digest = h.hexdigest()
    with _memo_lock:
        memo = _read_memo()
        memo[key] = dict(stamp, sha256=digest)
        try:
            folder = _memo_path().parent
            folder.mkdir(parents=True, exist_ok=True)
            safe_io.write_json(_memo_path(), memo, indent=None)
        except (OSError, UserError):  # a read-only home: hash again next time
            pass
    return digest


def sidecar_files(path: str | Path) -> list[Path]:
    """Files a mesh reads besides itself: an OBJ's ``mtllib`` materials, a glTF's buffers and
    images (existing ones only; a missing one changes nothing the loader sees)."""
    p = Path(path)
    name = p.name.lower()
    out: list[Path] = []
    try:
        if name.endswith(".obj"):
            for line in p.read_text(errors="replace").splitlines():
                if line.startswith("mtllib"):
                    out += [p.parent / tok for tok in [line[6:].strip()] + line.split()[1:]]
        elif name.endswith(".gltf"):
            doc = json.loads(p.read_text(errors="replace"))
            for kind in ("buffers", "images"):
                for item in doc.get(kind, []) if isinstance(doc, dict) else []:
                    uri = item.get("uri") if isinstance(item, dict) else None
                    if isinstance(uri, str) and not uri.startswith("data:") and "://" not in uri:
                        out.append(p.parent / uri)
    except (OSError, ValueError):
        return []
    return sorted({q for q in out if q.is_file()})


def file_fingerprint(path: str | Path) -> dict:
    """Size, mtime and content hash of a mesh file and of the files it names."""
    p = Path(path)
    out = {}
    for f in [p, *sidecar_files(p)]:
        st = f.stat()
        out[str(f.resolve())] = {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "sha256": file_sha256(f)}
    return out


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """Hash of what makes a scene from a recipe: the ``scenes`` package's sources and the
    versions of the libraries its loaders and decimation call."""
    from importlib import metadata

    import scenes

    h = hashlib.sha256()
    for f in sorted(Path(scenes.__file__).parent.glob("*.py")):
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    for dist in ("numpy", "trimesh", "fast-simplification"):
        try:
            h.update(f"{dist}={metadata.version(dist)}\0".encode())
        except metadata.PackageNotFoundError:
            h.update(f"{dist}=none\0".encode())
    return h.hexdigest()[:16]


def content_key(ident: str, build: dict[str, Any]) -> str:
    """The cache key of a scene: its recipe key ``ident`` + what it is made of (module docstring).

    build : the ``scenes.library.build_scene`` arguments (``file`` resolved, when a file).
    """
    made_of: dict[str, Any] = {"code": code_version()}
    file = build.get("file")
    if file is not None and Path(file).is_file():
        made_of["files"] = file_fingerprint(file)
    blob = json.dumps({"ident": ident, "made_of": made_of}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


# --------------------------------------------------------------------------- storing a scene


def _camera_dict(cam) -> dict:
    return {"eye": cam.eye.tolist(), "look_at": cam.look_at.tolist(), "up": cam.up.tolist(),
            "fov_deg": cam.fov_deg, "width": cam.width, "height": cam.height,
            "fov_spans": cam.fov_spans, "near": cam.near}


def save_scene(folder: str | Path, scene) -> Path:
    """Write ``scene`` as ``folder`` (a directory of .npy files and meta.json), atomically: the
    entry is made in a fresh temporary folder beside it and renamed into place."""
    folder = Path(folder)
    parent = folder.parent
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=safe_io.TEMP_MARK, dir=parent))
    try:
        os.chmod(tmp, 0o777 & ~safe_io.umask())
        arrays = {}
        for name, (dtype, _) in ARRAYS.items():
            arr = np.ascontiguousarray(getattr(scene, name), dtype=dtype)
            safe_io.save_npy(tmp / f"{name}.npy", arr)
            arrays[name] = {"dtype": dtype, "shape": list(arr.shape)}
        meta = {"format": FORMAT, "name": scene.name, "camera": _camera_dict(scene.camera),
                "lights": [{"position": lt.position.tolist(), "intensity": lt.intensity.tolist()}
                           for lt in scene.lights],
                "ambient": np.asarray(scene.ambient, np.float64).tolist(),
                "degenerate_f32": int(scene.degenerate_f32), "arrays": arrays}
        safe_io.write_json(tmp / META, meta)
        _swap_in(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


def _swap_in(new: Path, folder: Path) -> None:
    """Rename ``new`` to ``folder``, moving an existing entry (a stale or broken one) aside first."""
    if folder.is_symlink() or folder.is_file():
        folder.unlink()  # only the link itself goes; what it points at is not ours and stays
    if folder.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".old", dir=folder.parent))
        os.rmdir(old)
        try:
            os.rename(folder, old)
        except FileNotFoundError:  # another writer moved it first
            pass
        else:
            shutil.rmtree(old, ignore_errors=True)
    try:
        os.rename(new, folder)
    except OSError:  # another writer put its (equal) entry in place meanwhile: keep that one
        shutil.rmtree(new, ignore_errors=True)


def _load_array(path: Path, dtype: str, shape: list) -> np.ndarray:
    mmap = "r" if path.stat().st_size > MMAP_BYTES else None
    arr = np.load(path, allow_pickle=False, mmap_mode=mmap)
    if not isinstance(arr, np.ndarray) or arr.dtype != np.dtype(dtype) or list(arr.shape) != list(shape):
        raise ValueError(f"{path.name}: expected {dtype} {shape}")
    return arr


def load_scene(folder: str | Path):
    """The Scene stored in ``folder``, or None when there is none or it does not read as one
    (never an exception: a broken entry is rebuilt, whatever is wrong with it)."""
    from scenes.model import Camera, PointLight, Scene

    folder = Path(folder)
    meta_path = folder / META
    try:
        if folder.is_symlink() or not meta_path.is_file() or meta_path.stat().st_size > MAX_META_BYTES:
            return None
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            return None
        arrays = {}
        for name, (dtype, ndim) in ARRAYS.items():
            info = meta["arrays"][name]
            if info["dtype"] != dtype or len(info["shape"]) != ndim:
                return None
            arrays[name] = _load_array(folder / f"{name}.npy", dtype, info["shape"])
        cam = meta["camera"]
        camera = Camera(eye=cam["eye"], look_at=cam["look_at"], up=cam["up"], fov_deg=float(cam["fov_deg"]),
                        width=int(cam["width"]), height=int(cam["height"]), fov_spans=str(cam["fov_spans"]),
                        near=float(cam["near"]))
        lights = tuple(PointLight(position=lt["position"], intensity=lt["intensity"]) for lt in meta["lights"])
        return Scene(name=str(meta["name"]), vertices=arrays["vertices"], faces=arrays["faces"],
                     albedo=arrays["albedo"], camera=camera, lights=lights,
                     ambient=np.asarray(meta["ambient"], np.float32), degenerate_f32=int(meta["degenerate_f32"]))
    except Exception:  # anything wrong with a cache entry means: build the scene again
        return None


def get_scene(folder: str | Path, build: Callable[[], Any]):
    """The scene cached in ``folder``, else ``build()``'s, cached there for the next cells.
    ``folder``'s parent must exist (the caller makes it inside the store: ``safe_io.ensure_dir``)."""
    folder = Path(folder)
    scene = load_scene(folder)
    if scene is not None:
        return scene
    scene = build()
    save_scene(folder, scene)
    return scene
