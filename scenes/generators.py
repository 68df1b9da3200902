"""Procedural scenes: deterministic, seedable, each a complete `Scene` (camera + lights).

Generators and their sizes:

- ``cornell``: the paper's Cornell box in the classic Cornell measurements (millimetres, the same
  coordinates as ``cornell_box.obj``): floor, ceiling and back wall white, left wall red (x = 556),
  right wall green (x = 0), the short and the tall block rotated as in the original, the front
  open. 30 triangles, per-triangle albedo. The ceiling light is a point light 1 mm below the
  ceiling's centre of the light quad; the camera is the original one (eye (278, 273, -800),
  39.3 degree fov) looking in through the open front. The blocks' bottom faces are left out (they
  lie on the floor, invisible, and would only add coplanar duplicates).
- ``sphere``: a UV sphere, for analytic tests; ``blob``: the same UV sphere with a smooth seeded
  radial displacement (a sum of random plane waves). Both hit a requested ``triangles`` count
  within 2 % (a UV sphere of n_lon x n_lat has exactly ``2 * n_lon * (n_lat - 1)`` triangles;
  the pair closest to the request, with n_lon ~ 2 n_lat, is chosen).
- ``tetra``: SPD's Sierpinski tetrahedron in the cube [-1, 1]^3 with SPD's view and light. Size
  factor ``sf`` gives 4^sf triangles: 4^(sf-1) tetrahedra of 4 faces each, exactly as SPD's
  ``tetra -s 6`` writes 4,096 polygons. ``triangles=N`` picks the sf whose count is nearest to N
  (so only powers of 4 are reachable).
- ``mount``: SPD-style fractal mountain: a (2^sf + 1)^2 height field on [-1, 1]^2 made by seeded
  midpoint displacement (diamond-square, amplitude x0.45 per level), each cell split into two
  triangles, so 2 * 4^sf triangles, with SPD's ``mount`` view and light. SPD's four glass spheres
  are not included. ``triangles=N`` picks the nearest sf.
- ``soup``: ``triangles`` random triangles with centres uniform in [-1, 1]^3 and Gaussian corner
  offsets, scaled so that a ray crossing the box meets about ``depth`` triangles on average
  (default 2, so most rays through the box hit something but many triangles are also occluded).
  Its camera looks at the box head-on from +z with the box's middle plane filling the image, so
  about 78 % of primary rays hit (3,000 triangles, 128x128, measured with the oracle).

Every generator takes ``seed`` (ignored by the ones that involve no randomness: cornell, sphere,
tetra), ``width`` and ``height`` (image size, default 512x512).
"""
from __future__ import annotations

import math

import numpy as np

from scenes.errors import UserError
from scenes import defaults
from scenes.model import Camera, PointLight, Scene

# ------------------------------------------------------------------------------ UV sphere
MIN_SPHERE_TRIANGLES = 6
BLOB_CHUNK = 1 << 20  # vertices displaced per pass


def uv_sphere(n_lon: int, n_lat: int, radius: float = 1.0, centre=(0.0, 0.0, 0.0)):
    """UV sphere: (vertices (2 + n_lon*(n_lat-1), 3) float64, faces (2*n_lon*(n_lat-1), 3) int32).

    n_lon >= 3 meridians, n_lat >= 2 latitude bands; poles are single vertices with triangle fans.
    The faces are written in place, band by band through broadcasting, as int32 (the Scene's
    type): a list of per-band arrays joined at the end, in int64, held three copies of 24 bytes
    a triangle at once, 7 GB at 10^8 triangles.
    """
    if n_lon < 3 or n_lat < 2:
        raise ValueError(f"uv_sphere: need n_lon >= 3 and n_lat >= 2, got {n_lon}, {n_lat}")
    n_verts = 2 + n_lon * (n_lat - 1)
    if n_verts >= 2**31:
        raise ValueError(f"uv_sphere: {n_verts} vertices do not fit int32 indices")
    theta = np.pi * np.arange(1, n_lat) / n_lat  # polar angle of the rings
    phi = 2 * np.pi * np.arange(n_lon) / n_lon
    verts = np.empty((n_verts, 3), np.float64)
    verts[0] = (0.0, 1.0, 0.0)
    verts[-1] = (0.0, -1.0, 0.0)
    ring = verts[1:-1].reshape(n_lat - 1, n_lon, 3)
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring[..., 0] = st * np.cos(phi)
    ring[..., 1] = ct
    ring[..., 2] = st * np.sin(phi)
    verts *= radius
    verts += np.asarray(centre, dtype=np.float64)
    j = np.arange(n_lon, dtype=np.int32)
    jn = (j + 1) % n_lon
    south = n_verts - 1
    faces = np.empty((2 * n_lon * (n_lat - 1), 3), np.int32)
    faces[:n_lon] = np.stack([np.zeros_like(j), 1 + jn, 1 + j], axis=1)  # north cap
    if n_lat > 2:
        a = (1 + np.arange(n_lat - 2, dtype=np.int32) * n_lon)[:, None]  # (bands, 1) first vertex of a ring
        b = a + n_lon
        body = faces[n_lon:n_lon + 2 * n_lon * (n_lat - 2)].reshape(n_lat - 2, 2, n_lon, 3)
        body[:, 0, :, 0], body[:, 0, :, 1], body[:, 0, :, 2] = a + j, a + jn, b + jn
        body[:, 1, :, 0], body[:, 1, :, 1], body[:, 1, :, 2] = a + j, b + jn, b + j
    last = 1 + (n_lat - 2) * n_lon
    faces[-n_lon:] = np.stack([last + j, last + jn, np.full_like(j, south)], axis=1)  # south cap
    return verts, faces


def uv_grid_for(triangles: int) -> tuple[int, int]:
    """(n_lon, n_lat) whose UV sphere count 2*n_lon*(n_lat-1) is nearest ``triangles``.

    Among counts within 0.5 % of the request the most even grid (n_lon ~ 2 n_lat) wins.
    """
    best = None
    for n_lat in range(2, int(math.sqrt(triangles)) + 3):
        n_lon = max(3, round(triangles / (2 * (n_lat - 1))))
        count = 2 * n_lon * (n_lat - 1)
        err = abs(count - triangles) / triangles
        key = (max(err, 0.005), abs(math.log(n_lon / (2.0 * n_lat))))
        if best is None or key < best[0]:
            best = (key, n_lon, n_lat)
    return best[1], best[2]


def _check_triangles(gen: str, triangles, minimum: int) -> int:
    if isinstance(triangles, bool) or not isinstance(triangles, (int, np.integer)):
        raise UserError(f"{gen}: triangles must be an integer, got {triangles!r}.")
    if triangles < minimum:
        raise UserError(f"{gen}: triangles={triangles} is too small (minimum {minimum}).")
    return int(triangles)


def _mesh_scene(name, vertices, faces, width, height, albedo=defaults.DEFAULT_ALBEDO):
    camera = defaults.default_camera(vertices, width, height)
    return Scene(name=name, vertices=vertices, faces=faces, albedo=np.asarray(albedo),
                 camera=camera, lights=defaults.default_lights(vertices, camera),
                 ambient=np.array(defaults.DEFAULT_AMBIENT))


def sphere(triangles: int = 1280, radius: float = 1.0, seed: int = 0, width: int = 512,
           height: int = 512) -> Scene:
    """Plain UV sphere of ``radius`` at the origin, ``triangles`` within 2 %. ``seed`` unused."""
    triangles = _check_triangles("sphere", triangles, MIN_SPHERE_TRIANGLES)
    n_lon, n_lat = uv_grid_for(triangles)
    v, f = uv_sphere(n_lon, n_lat, radius=radius)
    return _mesh_scene(f"sphere-{len(f)}", v, f, width, height)


def blob(triangles: int = 10000, seed: int = 0, amplitude: float = 0.4, waves: int = 10,
         width: int = 512, height: int = 512) -> Scene:
    """Unit UV sphere displaced radially by a smooth seeded field: r = 1 + amplitude * n(dir).

    n is a sum of ``waves`` plane waves sin(f * (w . dir) + phase) with random unit w, frequency
    f in [1.5, 6) and weight 1/f, normalised to [-1, 1], so the surface stays star-shaped (no
    self-intersections) for amplitude < 1.
    """
    triangles = _check_triangles("blob", triangles, MIN_SPHERE_TRIANGLES)
    if not 0.0 <= amplitude < 1.0:
        raise UserError(f"blob: amplitude={amplitude} must be in [0, 1) so the surface does not "
                        f"fold through the centre.")
    n_lon, n_lat = uv_grid_for(triangles)
    v, f = uv_sphere(n_lon, n_lat)
    rng = np.random.default_rng(seed)
    w = rng.normal(size=(waves, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    freq = rng.uniform(1.5, 6.0, size=waves)
    phase = rng.uniform(0.0, 2 * np.pi, size=waves)
    weight = 1.0 / freq
    # in place and in chunks: the (vertices, waves) temporaries of one pass were 160 bytes a
    # vertex, 8 GB at 10^8 triangles
    for i in range(0, len(v), BLOB_CHUNK):
        part = v[i:i + BLOB_CHUNK]
        field = np.sin((part @ w.T) * freq + phase) @ weight / weight.sum()
        part *= (1.0 + amplitude * field)[:, None]
    return _mesh_scene(f"blob-{len(f)}", v, f, width, height)


# The box's middle plane (z = 0, half-size 1) fills ~95 % of a 45 degree view.
SOUP_EYE = (0.0, 0.0, 1.0 / (0.95 * math.tan(math.radians(22.5))))


def soup(triangles: int = 10000, seed: int = 0, depth: float = 2.0, width: int = 512,
         height: int = 512) -> Scene:
    """``triangles`` random triangles in [-1, 1]^3 (see module docstring for the sizing)."""
    triangles = _check_triangles("soup", triangles, 1)
    if not depth > 0:
        raise UserError(f"soup: depth={depth} must be > 0 (mean triangles met by a ray).")
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-1.0, 1.0, size=(triangles, 1, 3))
    offsets = rng.normal(size=(triangles, 3, 3))
    offsets -= offsets.mean(axis=1, keepdims=True)
    e1, e2 = offsets[:, 1] - offsets[:, 0], offsets[:, 2] - offsets[:, 0]
    mean_area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1).mean()
    # A randomly oriented triangle of area a projects to a/2 on average; the box's cross-section
    # is 4, so a ray through it meets N * a / 8 triangles: choose a = 8 * depth / N.
    target_area = 8.0 * depth / triangles
    scale = math.sqrt(target_area / mean_area)
    tri = centres + scale * offsets
    v = tri.reshape(-1, 3)
    f = np.arange(3 * triangles, dtype=np.int64).reshape(-1, 3)
    # Head-on camera close enough that even edge pixels cross part of the box (the default
    # camera frames the box's bounding sphere and leaves most pixels empty: ~25 % hit).
    camera = Camera(eye=SOUP_EYE, look_at=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), fov_deg=45.0,
                    width=width, height=height)
    return Scene(name=f"soup-{triangles}", vertices=v, faces=f,
                 albedo=np.array(defaults.DEFAULT_ALBEDO), camera=camera,
                 lights=defaults.default_lights(v, camera), ambient=np.array(defaults.DEFAULT_AMBIENT))


# ------------------------------------------------------------------------------ SPD scenes
def _nearest_sf(gen: str, sf, triangles, base: int, default: int, max_sf: int) -> int:
    """Size factor from ``sf`` or from the ``triangles`` count nearest base * 4**sf."""
    if sf is not None and triangles is not None:
        raise UserError(f"{gen}: give sf or triangles, not both (sf={sf}, triangles={triangles}).")
    if triangles is not None:
        triangles = _check_triangles(gen, triangles, 1)
        sf = min(range(1, max_sf + 1), key=lambda s: abs(base * 4 ** s - triangles))
    elif sf is None:
        sf = default
    if isinstance(sf, bool) or not isinstance(sf, (int, np.integer)) or not 1 <= sf <= max_sf:
        raise UserError(f"{gen}: sf={sf!r} must be an integer in 1..{max_sf} "
                        f"({base * 4} .. {base * 4 ** max_sf} triangles).")
    return int(sf)


def _spd_lights(positions, vertices):
    """NFF-style lights (see scenes.nff): equal exposure split at the geometry's centre."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    centre = 0.5 * (lo + hi)
    n = len(positions)
    return tuple(PointLight(position=p, intensity=defaults.exposure_intensity(p, centre) / n)
                 for p in positions)


# SPD tetra's view and light (from `tetra -s 6` output, independent of the size factor).
TETRA_VIEW = dict(eye=(1.02285, -3.17715, -2.17451), look_at=(-0.004103, -0.004103, 0.216539),
                  up=(-0.816497, -0.816497, 0.816497), fov_deg=45.0)
TETRA_LIGHTS = ((2.0, -18.0, -5.0),)
TETRA_CORNERS = ((1.0, 1.0, 1.0), (-1.0, -1.0, 1.0), (1.0, -1.0, -1.0), (-1.0, 1.0, -1.0))
_TETRA_FACES = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]])


def tetra(sf: int | None = None, triangles: int | None = None, seed: int = 0, width: int = 512,
          height: int = 512) -> Scene:
    """SPD Sierpinski tetrahedron, 4**sf triangles (default sf=4: 256). ``seed`` unused."""
    sf = _nearest_sf("tetra", sf, triangles, base=1, default=4, max_sf=10)
    corners = np.array([TETRA_CORNERS], dtype=np.float64)  # (n_tetra, 4, 3)
    for _ in range(sf - 1):
        # Each tetrahedron becomes 4 half-size ones, one at each corner.
        mid = 0.5 * (corners[:, :, None, :] + corners[:, None, :, :])  # (n, 4, 4, 3)
        corners = mid.reshape(-1, 4, 3)
    n = len(corners)
    v = corners.reshape(-1, 3)
    f = (np.arange(n)[:, None, None] * 4 + _TETRA_FACES[None]).reshape(-1, 3)
    cam = Camera(width=width, height=height, **TETRA_VIEW)
    return Scene(name=f"tetra-sf{sf}", vertices=v, faces=f, albedo=np.array([1.0, 0.2, 0.2]),
                 camera=cam, lights=_spd_lights(TETRA_LIGHTS, v),
                 ambient=np.array(defaults.DEFAULT_AMBIENT))


MOUNT_VIEW = dict(eye=(-1.6, 1.6, 1.7), look_at=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0), fov_deg=45.0)
MOUNT_LIGHTS = ((-100.0, -100.0, 100.0),)


def mount(sf: int | None = None, triangles: int | None = None, seed: int = 0,
          roughness: float = 0.45, width: int = 512, height: int = 512) -> Scene:
    """Fractal mountain, 2 * 4**sf triangles (default sf=6: 8,192) on [-1, 1]^2, z up.

    roughness : amplitude factor per subdivision level (0.5 = self-similar slopes; the default
        0.45 keeps SPD mount's height range, about -0.4 .. 0.7, with slightly smoother detail).
    """
    sf = _nearest_sf("mount", sf, triangles, base=2, default=6, max_sf=10)
    if not 0.0 < roughness < 1.0:
        raise UserError(f"mount: roughness={roughness} must be in (0, 1).")
    rng = np.random.default_rng(seed)
    n = 2 ** sf + 1
    h = np.zeros((n, n))
    s = n - 1
    amp = 0.6
    first = True
    while s > 1:
        hs = s // 2
        corners = (h[0:n - 1:s, 0:n - 1:s] + h[s::s, 0:n - 1:s]
                   + h[0:n - 1:s, s::s] + h[s::s, s::s]) / 4.0
        noise = rng.uniform(-1.0, 1.0, size=corners.shape)
        if first:  # the first centre is lifted so the field is a mountain, not a random plain
            noise = 1.0 + 0.5 * np.abs(noise)
            first = False
        h[hs::s, hs::s] = corners + amp * noise
        ii, jj = np.meshgrid(np.arange(0, n, hs), np.arange(0, n, hs), indexing="ij")
        odd = (ii // hs + jj // hs) % 2 == 1  # edge midpoints of this level's squares
        pi, pj = ii[odd], jj[odd]
        total = np.zeros(len(pi))
        count = np.zeros(len(pi))
        for di, dj in ((-hs, 0), (hs, 0), (0, -hs), (0, hs)):
            qi, qj = pi + di, pj + dj
            ok = (qi >= 0) & (qi < n) & (qj >= 0) & (qj < n)
            total[ok] += h[qi[ok], qj[ok]]
            count[ok] += 1
        h[pi, pj] = total / count + amp * rng.uniform(-1.0, 1.0, size=len(pi))
        amp *= roughness
        s = hs
    xs = np.linspace(-1.0, 1.0, n)
    gx, gy = np.meshgrid(xs, xs, indexing="ij")
    v = np.stack([gx, gy, h], axis=-1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).reshape(-1)
    b, c, d = a + n, a + n + 1, a + 1
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    cam = Camera(width=width, height=height, **MOUNT_VIEW)
    return Scene(name=f"mount-sf{sf}", vertices=v, faces=f, albedo=np.array(defaults.DEFAULT_ALBEDO),
                 camera=cam, lights=_spd_lights(MOUNT_LIGHTS, v),
                 ambient=np.array(defaults.DEFAULT_AMBIENT))


# ------------------------------------------------------------------------------ Cornell box
CORNELL_WHITE = (0.725, 0.71, 0.68)
CORNELL_RED = (0.63, 0.065, 0.05)
CORNELL_GREEN = (0.14, 0.45, 0.091)
# Quads in the classic Cornell measurements (as cornell_box.obj), each split into 2 triangles.
_CORNELL_QUADS = [
    # floor, ceiling, back wall (white)
    ("white", [(552.8, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 559.2), (549.6, 0.0, 559.2)]),
    ("white", [(556.0, 548.8, 0.0), (556.0, 548.8, 559.2), (0.0, 548.8, 559.2), (0.0, 548.8, 0.0)]),
    ("white", [(549.6, 0.0, 559.2), (0.0, 0.0, 559.2), (0.0, 548.8, 559.2), (556.0, 548.8, 559.2)]),
    # right wall as seen from the camera (green, x = 0) and left wall (red, x ~ 556)
    ("green", [(0.0, 0.0, 559.2), (0.0, 0.0, 0.0), (0.0, 548.8, 0.0), (0.0, 548.8, 559.2)]),
    ("red", [(552.8, 0.0, 0.0), (549.6, 0.0, 559.2), (556.0, 548.8, 559.2), (556.0, 548.8, 0.0)]),
    # short block
    ("white", [(130.0, 165.0, 65.0), (82.0, 165.0, 225.0), (240.0, 165.0, 272.0), (290.0, 165.0, 114.0)]),
    ("white", [(290.0, 0.0, 114.0), (290.0, 165.0, 114.0), (240.0, 165.0, 272.0), (240.0, 0.0, 272.0)]),
    ("white", [(130.0, 0.0, 65.0), (130.0, 165.0, 65.0), (290.0, 165.0, 114.0), (290.0, 0.0, 114.0)]),
    ("white", [(82.0, 0.0, 225.0), (82.0, 165.0, 225.0), (130.0, 165.0, 65.0), (130.0, 0.0, 65.0)]),
    ("white", [(240.0, 0.0, 272.0), (240.0, 165.0, 272.0), (82.0, 165.0, 225.0), (82.0, 0.0, 225.0)]),
    # tall block
    ("white", [(423.0, 330.0, 247.0), (265.0, 330.0, 296.0), (314.0, 330.0, 456.0), (472.0, 330.0, 406.0)]),
    ("white", [(423.0, 0.0, 247.0), (423.0, 330.0, 247.0), (472.0, 330.0, 406.0), (472.0, 0.0, 406.0)]),
    ("white", [(472.0, 0.0, 406.0), (472.0, 330.0, 406.0), (314.0, 330.0, 456.0), (314.0, 0.0, 456.0)]),
    ("white", [(314.0, 0.0, 456.0), (314.0, 330.0, 456.0), (265.0, 330.0, 296.0), (265.0, 0.0, 296.0)]),
    ("white", [(265.0, 0.0, 296.0), (265.0, 330.0, 296.0), (423.0, 330.0, 247.0), (423.0, 0.0, 247.0)]),
]
CORNELL_CAMERA = dict(eye=(278.0, 273.0, -800.0), look_at=(278.0, 273.0, 0.0), up=(0.0, 1.0, 0.0),
                      fov_deg=2.0 * math.degrees(math.atan(0.0125 / 0.035)))  # 25 mm film, 35 mm lens
# Centre of the original area light (343..213 x 227..332), 1 mm below the ceiling at y = 548.8.
CORNELL_LIGHT = (278.0, 547.8, 279.5)
CORNELL_TRIANGLES = 2 * len(_CORNELL_QUADS)  # two per quad


def cornell(seed: int = 0, width: int = 512, height: int = 512) -> Scene:
    """The classic Cornell box (see module docstring). ``seed`` unused."""
    colours = {"white": CORNELL_WHITE, "red": CORNELL_RED, "green": CORNELL_GREEN}
    verts, faces, albedo = [], [], []
    for colour, quad in _CORNELL_QUADS:
        base = len(verts)
        verts.extend(quad)
        faces.extend([(base, base + 1, base + 2), (base, base + 2, base + 3)])
        albedo.extend([colours[colour]] * 2)
    v = np.array(verts, dtype=np.float64)
    # Exposure: the floor right below the light renders at 1.0 * albedo (see scenes.defaults).
    light = PointLight(position=CORNELL_LIGHT,
                       intensity=defaults.exposure_intensity(CORNELL_LIGHT, (278.0, 0.0, 279.5)))
    return Scene(name="cornell", vertices=v, faces=np.array(faces), albedo=np.array(albedo),
                 camera=Camera(width=width, height=height, **CORNELL_CAMERA), lights=(light,),
                 ambient=np.array(defaults.DEFAULT_AMBIENT))
