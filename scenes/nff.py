"""NFF (Eric Haines' Neutral File Format, the Standard Procedural Databases' scenes) -> `Scene`.

Supported entities and how each maps onto the scene model:

- ``v`` viewpoint block (``from``, ``at``, ``up``, ``angle``, ``hither``, ``resolution``): the
  camera. NFF's ``angle`` is "defined as from the center of top pixel row to bottom pixel row
  and left column to right column": it spans ray *centres*, not the image's edges, so the camera
  gets ``fov_spans="centres"`` and every resolution (the file's, or the one a suite asks for)
  shoots its first and last rows' rays exactly ±angle/2 off the view direction. SPD's test
  procedure renders 512x512 pixels with rays at the pixel corners, i.e. 513x513 rays spanning
  the angle: that is a 513x513 render here. A non-square resolution keeps ``angle`` between the
  top and bottom rows, with square pixels. Read as edge to edge, the angle would put the
  outermost rays half a pixel inside ±angle/2, so no resolution would shoot the procedure's rays.
  ``hither`` is the distance of the near plane, perpendicular to the view direction: it becomes
  `Camera.near`, the eye rays' tmin, so geometry in front of it is not seen (shadow rays are
  not affected). Absent keys: angle 45, hither 0, resolution 512x512.
- ``b`` background: ignored (the pipeline renders misses black).
- ``l x y z [r g b]`` point lights. NFF lights do not fall off with distance, raybench's do
  (1/r**2). To keep NFF's intent, the exposure is split equally: light k gets intensity
  ``colour_k * pi * r_k**2 / n`` with r_k its distance to the geometry's bounding-box centre, so
  each of the n lights delivers irradiance pi/n there and a white surface lit by all of them at
  normal incidence renders as 1.0 * albedo (as the default light does, see `scenes.defaults`).
- ``f r g b Kd Ks shine T ior`` fill: albedo = clamp(rgb * Kd, 0, 1) for what follows; the other
  terms (specular, transmission) have no place in a Lambert-only model. Before any ``f``: 0.8 grey.
- ``p n`` polygons and ``pp n`` polygon patches (vertex normals ignored: shading uses the
  geometric normal). Convex polygons are fan-triangulated; concave ones (gears' 144-vertex gear
  faces, where a fan is wrong) get a fan from an added centroid vertex when they are star-shaped
  around it (gear outlines are), else they are ear-clipped, in their dominant-axis projection.
- ``s x y z r`` spheres are tessellated on load as UV spheres of `SPHERE_LON` x `SPHERE_LAT`
  (16 x 8 -> 224 triangles each).
- ``c`` cones/cylinders (base point + radius, apex point + radius) are tessellated as open
  frusta of `CONE_SEGMENTS` (16) segments, as NFF defines them (no end caps).
- ``#`` starts a comment line. Any other keyword is a one-line `UserError` listing these.
"""
from __future__ import annotations

import numpy as np

from scenes import defaults
from scenes.errors import UserError
from scenes.model import Camera, PointLight, Scene
from scenes.validate import validate_mesh

SPHERE_LON = 16
SPHERE_LAT = 8
CONE_SEGMENTS = 16
KEYWORDS = ("v", "b", "l", "f", "p", "pp", "s", "c")
_VIEW_KEYS = {"from": 3, "at": 3, "up": 3, "angle": 1, "hither": 1, "resolution": 2}


class _Tokens:
    """Whitespace tokens of the file with comment lines removed, and a cursor."""

    def __init__(self, text: str, label: str):
        self.label = label
        self.tok = [t for line in text.splitlines() if not line.lstrip().startswith("#")
                    for t in line.split()]
        self.i = 0

    def more(self) -> bool:
        return self.i < len(self.tok)

    def peek(self) -> str | None:
        return self.tok[self.i] if self.i < len(self.tok) else None

    def word(self) -> str:
        t = self.tok[self.i]
        self.i += 1
        return t

    def take(self, n: int, what: str) -> list[str]:
        if self.i + n > len(self.tok):
            raise UserError(f"{self.label}: file ends inside {what} (expected {n} more numbers). "
                            f"The file is truncated; regenerate it.")
        out = self.tok[self.i:self.i + n]
        self.i += n
        return out

    def numbers(self, n: int, what: str) -> list[float]:
        vals = self.take(n, what)
        try:
            return [float(v) for v in vals]
        except ValueError:
            raise UserError(f"{self.label}: expected {n} numbers for {what}, got "
                            f"{' '.join(vals)[:60]!r}. Check the NFF syntax.") from None

    def count(self, what: str) -> int:
        (val,) = self.take(1, what)
        try:
            n = int(val)
        except ValueError:
            n = -1
        if n < 3:
            raise UserError(f"{self.label}: {what} needs a vertex count >= 3, got {val!r}.")
        return n

    def next_is_number(self) -> bool:
        t = self.peek()
        if t is None:
            return False
        try:
            float(t)
        except ValueError:
            return False
        return True


def _fan(n: int) -> np.ndarray:
    """(n - 2, 3) fan triangles of a convex n-gon, local indices."""
    j = np.arange(1, n - 1)
    return np.stack([np.zeros_like(j), j, j + 1], axis=1)


def _convex(polys: np.ndarray) -> np.ndarray:
    """(P,) bool: is each planar polygon of (P, n, 3) convex? Every corner turns the same way as
    the polygon's Newell normal (collinear corners allowed)."""
    nxt = np.roll(polys, -1, axis=1)
    normal = np.cross(polys, nxt).sum(axis=1)  # Newell normal, (P, 3)
    e = nxt - polys
    turn = np.cross(e, np.roll(e, -1, axis=1))  # (P, n, 3)
    return np.all(np.einsum("pnk,pk->pn", turn, normal) >= 0, axis=1)


def _triangulate(poly: np.ndarray) -> list[tuple[int, int, int]]:
    """Triangles of one planar polygon (k, 3), local indices; index k means the vertex centroid.

    Convex: fan from vertex 0 (k - 2 triangles). Star-shaped around the centroid: fan from the
    centroid (k triangles). Otherwise ear clipping (k - 2 triangles).
    """
    k = len(poly)
    if k == 3:
        return [(0, 1, 2)]
    # Newell normal -> drop its dominant axis for a 2-D projection.
    nxt = np.roll(poly, -1, axis=0)
    normal = np.array([np.sum((poly[:, 1] - nxt[:, 1]) * (poly[:, 2] + nxt[:, 2])),
                       np.sum((poly[:, 2] - nxt[:, 2]) * (poly[:, 0] + nxt[:, 0])),
                       np.sum((poly[:, 0] - nxt[:, 0]) * (poly[:, 1] + nxt[:, 1]))])
    axis = int(np.argmax(np.abs(normal)))
    p2 = np.delete(poly, axis, axis=1)
    e = np.roll(p2, -1, axis=0) - p2
    turn = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    area2 = float(np.sum(p2[:, 0] * np.roll(p2, -1, axis=0)[:, 1]
                         - np.roll(p2, -1, axis=0)[:, 0] * p2[:, 1]))
    sign = 1.0 if area2 >= 0 else -1.0
    if np.all(turn * sign >= 0):
        return [(0, j, j + 1) for j in range(1, k - 1)]
    # Star-shaped around the vertex centroid (gear outlines are): a fan from an added centre
    # vertex, index k, is exact and vectorised. Otherwise ear clipping.
    c2 = p2.mean(axis=0)
    q, qn = p2 - c2, np.roll(p2, -1, axis=0) - c2
    if np.all((q[:, 0] * qn[:, 1] - q[:, 1] * qn[:, 0]) * sign > 0):
        return [(k, j, (j + 1) % k) for j in range(k)]
    return _ear_clip(p2 * np.array([1.0, sign]))


def _ear_clip(p2: np.ndarray) -> list[tuple[int, int, int]]:
    """Ear clipping of a counter-clockwise simple polygon (k, 2); O(k^2) numpy steps, k is small."""
    idx = np.arange(len(p2))
    out = []
    while len(idx) > 3:
        pts = p2[idx]
        prev, nxt = np.roll(pts, 1, axis=0), np.roll(pts, -1, axis=0)
        convex = ((pts[:, 0] - prev[:, 0]) * (nxt[:, 1] - prev[:, 1])
                  - (pts[:, 1] - prev[:, 1]) * (nxt[:, 0] - prev[:, 0])) > 0
        found = False
        for j in np.flatnonzero(convex):
            a, b, c = prev[j], pts[j], nxt[j]
            others = np.delete(pts, [(j - 1) % len(idx), j, (j + 1) % len(idx)], axis=0)

            def side(p, q):
                return (q[0] - p[0]) * (others[:, 1] - p[1]) - (q[1] - p[1]) * (others[:, 0] - p[0])

            inside = (side(a, b) >= 0) & (side(b, c) >= 0) & (side(c, a) >= 0)
            if not inside.any():
                m = len(idx)
                out.append((int(idx[(j - 1) % m]), int(idx[j]), int(idx[(j + 1) % m])))
                idx = np.delete(idx, j)
                found = True
                break
        if not found:
            # No ear left: the polygon self-intersects or is degenerate. Finish with a fan so
            # every input vertex stays in the mesh (such polygons are malformed input anyway).
            break
    out.extend((int(idx[0]), int(idx[j]), int(idx[j + 1])) for j in range(1, len(idx) - 1))
    return out


def _cone(base, r0, apex, r1, segments=CONE_SEGMENTS):
    """Open frustum side from (base, r0) to (apex, r1): (vertices, faces)."""
    base = np.asarray(base, float)
    apex = np.asarray(apex, float)
    axis = apex - base
    length = np.linalg.norm(axis)
    if length == 0:
        raise ValueError("cone with coincident base and apex")
    axis = axis / length
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    w = np.cross(axis, u)
    ang = 2 * np.pi * np.arange(segments) / segments
    ring = np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * w
    verts = np.concatenate([base + abs(r0) * ring, apex + abs(r1) * ring])
    j = np.arange(segments)
    jn = (j + 1) % segments
    faces = np.concatenate([np.stack([j, jn, segments + jn], 1),
                            np.stack([j, segments + jn, segments + j], 1)])
    return verts, faces


def parse_nff(text: str, label: str = "<nff>", name: str = "nff") -> Scene:
    """Parse NFF text into a Scene (see the module docstring for the mapping)."""
    from scenes.generators import uv_sphere

    tk = _Tokens(text, label)
    view: dict[str, list[float]] = {}
    lights_raw: list[tuple[list[float], list[float]]] = []
    albedo = np.array(defaults.DEFAULT_ALBEDO, dtype=np.float64)
    poly_tokens: list[str] = []  # all p/pp vertex coordinates, converted in one go
    polys: list[tuple[int, int]] = []  # (first vertex, count) into poly_tokens / 3
    poly_albedo: list[np.ndarray] = []
    extra: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (verts, faces, albedo) spheres/cones
    nverts = 0
    while tk.more():
        key = tk.word()
        if key == "v":
            while tk.peek() in _VIEW_KEYS:
                k = tk.word()
                view[k] = tk.numbers(_VIEW_KEYS[k], f"the view's '{k}'")
        elif key in _VIEW_KEYS:  # some writers omit the 'v' line before the view keywords
            view[key] = tk.numbers(_VIEW_KEYS[key], f"the view's '{key}'")
        elif key == "b":
            tk.numbers(3, "background 'b'")
        elif key == "l":
            pos = tk.numbers(3, "light 'l'")
            colour = tk.numbers(3, "light colour") if tk.next_is_number() else [1.0, 1.0, 1.0]
            lights_raw.append((pos, colour))
        elif key == "f":
            vals = tk.numbers(8, "fill 'f' (r g b Kd Ks shine T ior)")
            albedo = np.clip(np.array(vals[:3]) * vals[3], 0.0, 1.0)
        elif key in ("p", "pp"):
            n = tk.count(f"polygon '{key}'")
            per = 3 if key == "p" else 6
            vals = tk.take(n * per, f"polygon '{key}' with {n} vertices")
            if per == 6:  # drop the vertex normals
                vals = [vals[6 * j + c] for j in range(n) for c in range(3)]
            poly_tokens.extend(vals)
            polys.append((nverts, n))
            poly_albedo.append(albedo)
            nverts += n
        elif key == "s":
            x, y, z, r = tk.numbers(4, "sphere 's'")
            v, f = uv_sphere(SPHERE_LON, SPHERE_LAT, radius=abs(r), centre=(x, y, z))
            extra.append((v, f, albedo))
        elif key == "c":
            b = tk.numbers(4, "cone 'c' base")
            a = tk.numbers(4, "cone 'c' apex")
            try:
                v, f = _cone(b[:3], b[3], a[:3], a[3])
            except ValueError:
                raise UserError(f"{label}: a cone has its base and apex at the same point "
                                f"{b[:3]}. Fix the cone or remove it.") from None
            extra.append((v, f, albedo))
        else:
            raise UserError(f"{label}: unknown NFF keyword {key!r} (token {tk.i}; supported: "
                            f"{', '.join(KEYWORDS)}). Check the file is NFF.")

    try:
        pverts = np.array(poly_tokens, dtype=np.float64).reshape(-1, 3)
    except ValueError:
        raise UserError(f"{label}: a polygon vertex is not a number. Check the NFF syntax.") from None
    faces_l, alb_l = [], []
    centres: list[np.ndarray] = []
    starts = np.array([st for st, _ in polys], dtype=np.int64)
    counts = np.array([n for _, n in polys], dtype=np.int64)
    convex = np.ones(len(polys), dtype=bool)
    for n in np.unique(counts[counts > 3]):  # batch the convexity test per vertex count
        sel = np.flatnonzero(counts == n)
        convex[sel] = _convex(pverts[starts[sel, None] + np.arange(n)])
    for (start, n), alb, is_convex in zip(polys, poly_albedo, convex):
        if is_convex:
            tris = start + _fan(n)
        else:
            local = np.array(_triangulate(pverts[start:start + n]), dtype=np.int64)
            tris = start + local
            if (local == n).any():  # centroid fan: append the centre vertex
                centres.append(pverts[start:start + n].mean(axis=0))
                tris[local == n] = len(pverts) + len(centres) - 1
        faces_l.append(tris)
        alb_l.append(np.broadcast_to(alb, (len(tris), 3)))
    vertices = [pverts, np.array(centres, dtype=np.float64).reshape(-1, 3)]
    offset = len(pverts) + len(centres)
    for v, f, alb in extra:
        vertices.append(v)
        faces_l.append(f + offset)
        alb_l.append(np.broadcast_to(alb, (len(f), 3)))
        offset += len(v)
    vertices = np.concatenate(vertices)
    faces = np.concatenate(faces_l) if faces_l else np.zeros((0, 3), np.int64)
    albedos = np.concatenate(alb_l) if alb_l else np.zeros((0, 3))

    source = vertices  # float64: the Scene rounds it and counts what rounding degenerates
    with np.errstate(over="ignore", invalid="ignore"):
        vertices = vertices.astype(np.float32)
    validate_mesh(label, vertices, faces)

    used = vertices[np.unique(faces.reshape(-1))].astype(np.float64)
    if {"from", "at"} <= view.keys():
        res = view.get("resolution", [defaults.DEFAULT_WIDTH, defaults.DEFAULT_HEIGHT])
        try:
            camera = Camera(eye=view["from"], look_at=view["at"], up=view.get("up", [0, 1, 0]),
                            fov_deg=view.get("angle", [defaults.DEFAULT_FOV_DEG])[0],
                            width=int(res[0]), height=int(res[1]), fov_spans="centres",
                            near=view.get("hither", [0.0])[0])
        except ValueError as exc:
            raise UserError(f"{label}: invalid view block ({exc}). Fix the 'v' block.") from None
    else:
        camera = defaults.default_camera(used)
    if lights_raw:
        centre = 0.5 * (used.min(axis=0) + used.max(axis=0))
        n = len(lights_raw)
        lights = tuple(
            PointLight(position=pos, intensity=np.clip(colour, 0, None)
                       * defaults.exposure_intensity(pos, centre) / n)
            for pos, colour in lights_raw)
    else:
        lights = defaults.default_lights(used, camera)
    return Scene(name=name, vertices=source, faces=faces, albedo=albedos, camera=camera,
                 lights=lights, ambient=np.array(defaults.DEFAULT_AMBIENT))
