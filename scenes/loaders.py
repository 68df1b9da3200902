"""Mesh files in, a complete `Scene` out: OBJ, PLY, STL, OFF, GLB/GLTF and NFF, optionally gzipped.

Choices and reasons:

- OBJ is read by our own small parser (`read_obj`), not trimesh: trimesh 5.x resolves negative
  (relative) face indices against the file's final vertex list instead of the vertices read so
  far (trimesh issue #2364), which wrecks ``cornell_box.obj``. The parser follows the OBJ spec:
  ``v`` (an optional ``w`` is ignored), ``f`` with positive or negative indices in the ``i``,
  ``i/t``, ``i//n`` and ``i/t/n`` forms, polygons fan-triangulated, ``usemtl`` + ``mtllib`` diffuse
  ``Kd`` as per-triangle albedo when the .mtl file exists beside the OBJ (otherwise, or for a
  material the .mtl lacks, the default 0.8 grey). Everything else (``vt``, ``vn``, ``o``, ``g``,
  ``s``, ``l``, ...) is ignored: the scene model has no use for it.
- PLY, STL, OFF, GLB/GLTF go through trimesh with ``process=False`` so that vertices are neither
  merged nor dropped (a benchmark must see the file's triangles, degenerate ones included). A
  multi-geometry file (trimesh ``Scene``) is concatenated into one soup with each node's world
  transform applied. Face or vertex colours (sRGB-decoded) or a glTF PBR ``baseColorFactor``
  become the albedo; files without colours get 0.8 grey.
- NFF (Standard Procedural Databases) is read by `scenes.nff` and keeps its own view and lights.
- ``.gz`` on any of these is decompressed in memory first (``bunny.ply.gz``, ``mesh.obj.gz``), in
  chunks and only up to a cap (``scenes.validate.DEFAULT_MAX_DECOMPRESSED_BYTES``, raised with
  ``max_decompressed_bytes``): a small file that inflates past it is refused before it fills the
  memory. Only regular files are read (a FIFO or a device is refused).
- A header that disagrees with its body is refused, never trusted: an ASCII PLY's element counts
  and an OFF's vertex/face counts must match the rows that follow (trimesh reads the counts and
  silently drops or invents rows otherwise), a GLB's declared length must be the file's, a binary
  STL's triangle count its size (trimesh checks a binary PLY's length itself).
- Every other file gets the default camera framing the mesh and the default exposed key light
  (`scenes.defaults`), ambient 0.05, so a bare mesh file is a complete scene.
- Validation raises a one-line `UserError` naming the file, the problem and the fix: missing file,
  unknown format, unreadable/corrupt file, no triangles, NaN or infinite coordinates, face index
  out of range (`scenes.validate`). Degenerate (zero-area) triangles are kept and only counted
  (`Scene.degenerate_count`): they are a hard case for renderers, not a user mistake.
- The float64 coordinates a file holds are handed to the `Scene`, which rounds them to float32
  and counts the triangles rounding degenerates (`Scene.degenerate_f32`); camera and light are
  placed from the rounded vertices, as before that count existed.
"""
from __future__ import annotations

import gzip
import io
import zlib
from pathlib import Path

import numpy as np

from scenes import defaults
from scenes.errors import UserError
from scenes.model import Scene
from scenes.validate import DEFAULT_MAX_DECOMPRESSED_BYTES, check_regular_file, validate_mesh

__all__ = ["load_mesh", "mesh_scene", "mesh_format", "is_mesh_path", "read_obj", "scene_name",
           "validate_mesh"]

TRIMESH_FORMATS = ("ply", "stl", "off", "glb", "gltf")
FORMATS = ("obj",) + TRIMESH_FORMATS + ("nff",)
SUPPORTED_EXTENSIONS = tuple(f".{f}" for f in FORMATS) + tuple(f".{f}.gz" for f in FORMATS)


def mesh_format(path: str | Path) -> tuple[str, bool]:
    """(format, gzipped) from the file name, e.g. ``bunny.ply.gz`` -> ("ply", True).

    Raises UserError for an extension that is not supported, listing the supported ones.
    """
    p = Path(path)
    suffixes = [s.lower() for s in p.suffixes]
    gz = bool(suffixes) and suffixes[-1] == ".gz"
    if gz:
        suffixes = suffixes[:-1]
    fmt = suffixes[-1][1:] if suffixes else ""
    if fmt not in FORMATS:
        shown = "".join(p.suffixes) or "(none)"
        raise UserError(f"{p}: unknown mesh format '{shown}' (supported: "
                        f"{', '.join(SUPPORTED_EXTENSIONS)}). Convert the file or rename it "
                        f"with the right extension.")
    return fmt, gz


def is_mesh_path(spec: str) -> bool:
    """True when ``spec`` names a file with a supported mesh extension (it need not exist)."""
    try:
        mesh_format(spec)
    except UserError:
        return False
    return True


def _read_bytes(path: Path, gz: bool, max_decompressed_bytes: int | None = None) -> bytes:
    """The file's bytes (inflated for ``gz``, at most ``max_decompressed_bytes`` of them)."""
    check_regular_file(path)
    if not gz:
        return path.read_bytes()
    cap = DEFAULT_MAX_DECOMPRESSED_BYTES if max_decompressed_bytes is None else int(max_decompressed_bytes)
    try:
        with gzip.open(path, "rb") as fh:  # reads in chunks: never more than cap + 1 bytes in memory
            data = fh.read(cap + 1)
    except (OSError, EOFError, zlib.error) as exc:
        raise UserError(f"{path}: not a valid gzip file ({exc}). Re-download or re-compress "
                        f"it, or drop the .gz extension if it is not compressed.") from None
    if len(data) > cap:
        raise UserError(f"{path}: inflates to more than {cap / 2**20:,.0f} MiB (the cap on a compressed "
                        f"mesh; {path.stat().st_size / 2**20:,.1f} MiB on disk). If the mesh is that large, "
                        "raise the cap with --max-decompressed-mb.")
    return data


# --------------------------------------------------------------------------------------- OBJ
def _read_mtl(path: Path) -> dict[str, np.ndarray]:
    """Material name -> Kd (3,) from an .mtl file; {} when it does not exist."""
    if not path.is_file():
        return {}
    out: dict[str, np.ndarray] = {}
    current = None
    for line in path.read_text(errors="replace").splitlines():
        tok = line.split()
        if not tok:
            continue
        if tok[0] == "newmtl" and len(tok) > 1:
            current = " ".join(tok[1:])
        elif tok[0] == "Kd" and current is not None and len(tok) >= 4:
            try:
                out[current] = np.clip([float(t) for t in tok[1:4]], 0.0, 1.0)
            except ValueError:
                raise UserError(f"{path}: bad Kd line {line.strip()!r} in material {current!r}. "
                                f"Expected three numbers.") from None
    return out


def read_obj(text: str, label: str = "<obj>", base_dir: Path | None = None):
    """Parse OBJ text.

    Returns (vertices (n, 3) float64, faces (m, 3) int64 0-based, albedo (m, 3) float64 or None).
    Negative indices are relative to the vertices read so far (OBJ spec), which is what trimesh
    gets wrong. ``base_dir`` is where ``mtllib`` files are looked up.
    """
    verts: list[list[float]] = []
    tris: list[tuple[int, int, int]] = []
    tri_mtl: list[int] = []
    mtl_names: list[str] = []
    mtl_index: dict[str, int] = {}
    materials: dict[str, np.ndarray] = {}
    current = -1  # index into mtl_names, -1 = default albedo
    for lineno, line in enumerate(text.splitlines(), 1):
        tok = line.split()
        if not tok or tok[0].startswith("#"):
            continue
        key = tok[0]
        if key == "v":
            try:
                verts.append([float(tok[1]), float(tok[2]), float(tok[3])])
            except (ValueError, IndexError):
                raise UserError(f"{label}:{lineno}: bad vertex line {line.strip()[:60]!r}. Expected "
                                f"'v x y z'.") from None
        elif key == "f":
            nv = len(verts)
            idx = []
            for t in tok[1:]:
                head = t.split("/", 1)[0]
                try:
                    i = int(head)
                except ValueError:
                    raise UserError(f"{label}:{lineno}: bad face index {t!r}. Expected an integer "
                                    f"vertex index (v, v/t, v//n or v/t/n).") from None
                if i == 0:
                    raise UserError(f"{label}:{lineno}: face index 0 is invalid (OBJ indices start "
                                    f"at 1; negative ones count back from the last vertex).")
                # OBJ: positive is 1-based absolute, negative is relative to the vertices so far.
                idx.append(i - 1 if i > 0 else nv + i)
            if len(idx) < 3:
                raise UserError(f"{label}:{lineno}: face with {len(idx)} vertices. A face needs at "
                                f"least 3.")
            for k in range(1, len(idx) - 1):
                tris.append((idx[0], idx[k], idx[k + 1]))
                tri_mtl.append(current)
        elif key == "usemtl":
            name = " ".join(tok[1:])
            if name not in mtl_index:
                mtl_index[name] = len(mtl_names)
                mtl_names.append(name)
            current = mtl_index[name]
        elif key == "mtllib" and base_dir is not None:
            # File names may contain spaces; try the whole rest of the line first.
            rest = line.strip()[len("mtllib"):].strip()
            for cand in [rest] + tok[1:]:
                got = _read_mtl(base_dir / cand)
                if got:
                    materials.update(got)
                    break
    vertices = np.array(verts, dtype=np.float64).reshape(-1, 3)
    faces = np.array(tris, dtype=np.int64).reshape(-1, 3)
    albedo = None
    if materials and any(name in materials for name in mtl_names):
        table = np.array([materials.get(n, defaults.DEFAULT_ALBEDO) for n in mtl_names]
                         + [defaults.DEFAULT_ALBEDO], dtype=np.float64)
        albedo = table[np.asarray(tri_mtl, dtype=np.int64)]  # -1 picks the default (last) row
    return vertices, faces, albedo


# ----------------------------------------------------------------------------------- trimesh
def _trimesh_geometry(data: bytes, fmt: str, path: Path):
    """(vertices, faces, albedo or None) for the trimesh formats, world transforms applied."""
    import trimesh

    _sniff(data, fmt, path)
    resolver = trimesh.resolvers.FilePathResolver(str(path.parent))
    try:
        loaded = trimesh.load(io.BytesIO(data), file_type=fmt, process=False, resolver=resolver)
    except Exception as exc:  # trimesh parsers raise anything (IndexError, ValueError, KeyError...)
        msg = " ".join(str(exc).split())[:120]
        raise UserError(f"{path}: cannot read as {fmt.upper()} ({type(exc).__name__}: {msg}). The "
                        f"file is corrupt or truncated; re-export or re-download it.") from None
    parts = []
    if isinstance(loaded, trimesh.Trimesh):
        parts.append((loaded, np.eye(4)))
    elif isinstance(loaded, trimesh.Scene):
        for node in loaded.graph.nodes_geometry:
            transform, geom_name = loaded.graph[node]
            geom = loaded.geometry[geom_name]
            if isinstance(geom, trimesh.Trimesh):
                parts.append((geom, np.asarray(transform, dtype=np.float64)))
    if not parts:
        got = type(loaded).__name__
        raise UserError(f"{path}: the mesh has no triangles (trimesh read a {got}). Check "
                        f"that the file is a surface mesh, not a point cloud or an empty export.")
    vs, fs, cols = [], [], []
    offset = 0
    any_colour = False
    for mesh, transform in parts:
        v = np.asarray(mesh.vertices, dtype=np.float64).reshape(-1, 3)
        v = v @ transform[:3, :3].T + transform[:3, 3]
        f = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
        colour = _mesh_colour(mesh)
        any_colour |= colour is not None
        cols.append(np.broadcast_to(colour if colour is not None else defaults.DEFAULT_ALBEDO,
                                    (len(f), 3)))
        vs.append(v)
        fs.append(f + offset)
        offset += len(v)
    albedo = np.concatenate(cols) if any_colour else None
    return np.concatenate(vs), np.concatenate(fs), albedo


def _sniff(data: bytes, fmt: str, path: Path) -> None:
    """Reject wrong content and headers that disagree with their body before trimesh (which, on
    binary junk, fails with confusing errors such as a missing text-encoding module, and which
    trusts a text header's counts: it drops the rows past them or reads too few)."""
    problem = None
    if fmt == "off":
        head = data.lstrip()[:8].split(maxsplit=1)
        if not head or not head[0].endswith(b"OFF"):
            problem = "no 'OFF' header line"
        else:
            problem = _off_counts_problem(data)
    elif fmt == "stl" and not data.lstrip()[:5].lower() == b"solid":
        n = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
        if len(data) != 84 + 50 * n:
            problem = ("neither ASCII ('solid ...') nor a binary STL of consistent size" if n < 0 else
                       f"its header declares {n} triangles ({84 + 50 * n} bytes), the file has {len(data)} bytes")
    elif fmt == "ply":
        problem = _ply_counts_problem(data)
    elif fmt == "glb":
        if data[:4] != b"glTF" or len(data) < 12:
            problem = "no 'glTF' magic at the start"
        elif int.from_bytes(data[8:12], "little") != len(data):
            problem = (f"its header declares {int.from_bytes(data[8:12], 'little')} bytes, the file has "
                       f"{len(data)}")
    if problem:
        raise UserError(f"{path}: cannot read as {fmt.upper()} ({problem}). The file is corrupt or "
                        f"not {fmt.upper()}; re-export or re-download it.")


def _data_rows(body: bytes, comment: bytes | None = None) -> int:
    """Non-blank lines of ``body`` (``comment``-prefixed ones excluded)."""
    rows = 0
    for line in body.splitlines():
        line = line.strip()
        if line and not (comment and line.startswith(comment)):
            rows += 1
    return rows


def _ply_counts_problem(data: bytes) -> str | None:
    """For an ASCII PLY, whether its elements' counts match the rows of its body (one row per
    element; a binary PLY's length is checked by trimesh against the same counts)."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        return "no 'ply' ... 'end_header' header"
    header = data[:end].decode("ascii", errors="replace").splitlines()
    fmt = next((ln.split()[1] for ln in header if ln.startswith("format") and len(ln.split()) > 1), None)
    if fmt is None:
        return "no 'format' line in the header"
    counts = []
    for ln in header:
        tok = ln.split()
        if tok[:1] == ["element"]:
            if len(tok) != 3 or not tok[2].isdigit():
                return f"bad element line {ln.strip()[:60]!r} (expected 'element NAME COUNT')"
            counts.append((tok[1], int(tok[2])))
    if fmt != "ascii":
        return None
    nl = data.find(b"\n", end)
    rows = _data_rows(data[nl + 1:] if nl >= 0 else b"")
    declared = sum(n for _, n in counts)
    if rows != declared:
        what = ", ".join(f"{name} {n}" for name, n in counts)
        return f"its header declares elements {what} ({declared} rows), the body has {rows} rows"
    return None


def _off_counts_problem(data: bytes) -> str | None:
    """Whether an OFF's 'vertices faces edges' counts match the rows that follow them."""
    lines = [ln.strip() for ln in data.splitlines()]
    lines = [ln for ln in lines if ln and not ln.startswith(b"#")]
    first = lines[0].split()
    counts, rest = (first[1:], lines[1:]) if len(first) > 1 else (lines[1].split() if len(lines) > 1 else [],
                                                                   lines[2:])
    if len(counts) < 2 or not all(c.isdigit() for c in counts[:2]):
        return "no 'vertices faces edges' counts after the 'OFF' line"
    nv, nf = int(counts[0]), int(counts[1])
    if len(rest) != nv + nf:
        return (f"its header declares {nv} vertices and {nf} faces ({nv + nf} rows), the body has "
                f"{len(rest)} rows")
    return None


def _srgb_to_linear(c: np.ndarray) -> np.ndarray:
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _mesh_colour(mesh) -> np.ndarray | None:
    """Albedo from the file's colours, (m, 3) or (3,) in [0, 1], or None when it has none.

    Per-face or per-vertex 8-bit colours (PLY, OFF) are display colours, so they are sRGB-decoded
    (a 50 % grey face renders back as 50 % grey under unit exposure); per-vertex colours are
    averaged per face (by trimesh). A glTF PBR ``baseColorFactor`` is linear by the glTF spec.
    """
    visual = getattr(mesh, "visual", None)
    kind = getattr(visual, "kind", None)
    if kind in ("face", "vertex"):
        rgb = np.asarray(visual.face_colors, dtype=np.float64)[:, :3] / 255.0
        return np.clip(_srgb_to_linear(rgb), 0.0, 1.0)
    factor = getattr(getattr(visual, "material", None), "baseColorFactor", None)
    if factor is None:
        return None
    factor = np.asarray(factor).reshape(-1)[:3]
    rgb = factor / 255.0 if np.issubdtype(factor.dtype, np.integer) else factor.astype(np.float64)
    return np.clip(rgb, 0.0, 1.0)


# ---------------------------------------------------------------------------------- public
def scene_name(path: str | Path) -> str:
    """``/x/dragon_res2.ply.gz`` -> ``dragon_res2``."""
    name = Path(path).name
    for suffix in reversed(Path(name).suffixes):
        if suffix.lower() in (".gz",) + tuple(f".{f}" for f in FORMATS):
            name = name[: -len(suffix)]
        else:
            break
    return name or Path(path).name


def load_mesh(path: str | Path, width: int | None = None, height: int | None = None,
              name: str | None = None, max_decompressed_bytes: int | None = None) -> Scene:
    """Load a mesh or NFF file as a complete Scene.

    path : OBJ/PLY/STL/OFF/GLB/GLTF/NFF file, optionally ``.gz``.
    width, height : image size; default 512x512 (NFF: the file's ``resolution``).
    name : scene name; default the file name without extensions.
    max_decompressed_bytes : cap on what a ``.gz`` file may inflate to (default
        ``scenes.validate.DEFAULT_MAX_DECOMPRESSED_BYTES``).
    Meshes get the default camera and key light (`scenes.defaults`); NFF keeps its own.
    """
    path = Path(path)
    fmt, gz = mesh_format(path)
    data = _read_bytes(path, gz, max_decompressed_bytes)
    label = str(path)
    name = name or scene_name(path)
    if fmt == "nff":
        from scenes import nff

        scene = nff.parse_nff(data.decode("utf-8", errors="replace"), label=label, name=name)
        if width is not None or height is not None:
            scene = scene.replace(camera=scene.camera.with_resolution(
                width or scene.camera.width, height or scene.camera.height))
        return scene
    if fmt == "obj":
        if b"\x00" in data[:4096]:
            raise UserError(f"{path}: binary data in an OBJ file (OBJ is text). The file is corrupt "
                            f"or not an OBJ; re-export it.")
        vertices, faces, albedo = read_obj(data.decode("utf-8", errors="replace"), label=label,
                                           base_dir=path.parent)
    else:
        vertices, faces, albedo = _trimesh_geometry(data, fmt, path)
    # Validate what the renderers will see: a finite float64 beyond 3.4e38 is inf in float32.
    source = np.asarray(vertices, dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        vertices = source.astype(np.float32)
    validate_mesh(label, vertices, faces)
    return mesh_scene(name, source, faces, albedo, width=width, height=height)


def mesh_scene(name: str, vertices, faces, albedo=None, width: int | None = None,
               height: int | None = None) -> Scene:
    """Wrap a validated triangle soup with the default camera, light, albedo and ambient.

    vertices : (n, 3) float32, or float64 (the Scene then counts the triangles float32
    rounding degenerates, ``Scene.degenerate_f32``); the camera frames the float32 vertices.
    """
    vertices = np.asarray(vertices)
    faces = np.asarray(faces)
    with np.errstate(over="ignore", invalid="ignore"):
        rounded = vertices.astype(np.float32)
    used = rounded[np.unique(faces.reshape(-1))]  # frame what is drawn, not stray vertices
    camera = defaults.default_camera(used, width or defaults.DEFAULT_WIDTH,
                                     height or defaults.DEFAULT_HEIGHT)
    return Scene(name=name, vertices=vertices if vertices.dtype.itemsize > 4 else rounded,
                 faces=faces.astype(np.int32),
                 albedo=albedo if albedo is not None else np.array(defaults.DEFAULT_ALBEDO),
                 camera=camera, lights=defaults.default_lights(used, camera),
                 ambient=np.array(defaults.DEFAULT_AMBIENT))
