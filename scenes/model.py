"""The scene model: only what a ray-tracing benchmark needs.

A scene is one triangle soup (float32 vertices, int32 faces), one diffuse albedo per triangle,
a pinhole camera, point lights and an ambient term. Nothing else: no textures, no BSDFs, no
instancing. Several meshes are concatenated into the one soup (per-triangle albedo keeps their
colours), because every acceleration structure under test indexes triangles globally anyway.

Shading (owned by ``harness.pipeline``, never by a renderer) is Lambert + ambient + hard shadows,
so two renderers can differ only in intersection.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np


def _vec3(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected 3 finite numbers, got {value!r}")
    arr.setflags(write=False)
    return arr


FOV_SPANS = ("edges", "centres")


@dataclass(frozen=True)
class Camera:
    """Pinhole camera.

    eye, look_at, up : (3,) float64, world units
    fov_deg : vertical field of view in degrees
    width, height : image size in pixels
    fov_spans : what ``fov_deg`` spans, one of `FOV_SPANS`. ``"edges"`` (the default, as in
        pbrt and Mitsuba): the top edge of the image to its bottom edge, rays through pixel
        centres inside it. ``"centres"`` (NFF's ``angle``): the centre of the top pixel row to the
        centre of the bottom row, so the outermost rays lie exactly at ±fov/2, whatever the
        resolution; with a single row, the first and last column centres (NFF's "left column to
        right column"). Square pixels in both cases.
    near : distance of the near ("hither") plane from the eye along the view direction, world
        units, >= 0; camera rays start on it (their tmin), so geometry in front of it is not seen.

    Why a field rather than converting NFF's angle to an edge-to-edge one when the file is read:
    the edge-to-edge equivalent depends on the resolution, and a suite changes the resolution
    after loading (`with_resolution`), which would silently keep the converted angle of the
    file's own resolution. The default values leave every other scene's rays bit for bit as
    before.
    """

    eye: np.ndarray
    look_at: np.ndarray
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    fov_deg: float = 45.0
    width: int = 512
    height: int = 512
    fov_spans: str = "edges"
    near: float = 0.0

    def __post_init__(self):
        for name in ("eye", "look_at", "up"):
            object.__setattr__(self, name, _vec3(f"Camera.{name}", getattr(self, name)))
        if not (0.0 < float(self.fov_deg) < 180.0):
            raise ValueError(f"Camera.fov_deg: expected 0 < fov < 180, got {self.fov_deg}")
        if int(self.width) < 1 or int(self.height) < 1:
            raise ValueError(f"Camera: expected width, height >= 1, got {self.width}x{self.height}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "fov_deg", float(self.fov_deg))
        if self.fov_spans not in FOV_SPANS:
            raise ValueError(f"Camera.fov_spans: expected one of {', '.join(FOV_SPANS)}, "
                             f"got {self.fov_spans!r}")
        if not (np.isfinite(float(self.near)) and float(self.near) >= 0.0):
            raise ValueError(f"Camera.near: expected a finite distance >= 0, got {self.near}")
        object.__setattr__(self, "near", float(self.near))
        fwd = self.look_at - self.eye
        if np.linalg.norm(fwd) == 0 or np.linalg.norm(np.cross(fwd, self.up)) == 0:
            raise ValueError("Camera: eye, look_at and up must not be collinear")

    def with_resolution(self, width: int, height: int) -> "Camera":
        return dataclasses.replace(self, width=width, height=height)

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Orthonormal (right, true_up, forward), float64."""
        fwd = self.look_at - self.eye
        fwd = fwd / np.linalg.norm(fwd)
        right = np.cross(fwd, self.up)
        right /= np.linalg.norm(right)
        true_up = np.cross(right, fwd)
        return right, true_up, fwd


@dataclass(frozen=True)
class PointLight:
    """Isotropic point light. Irradiance at distance r is intensity / r**2 (per RGB channel)."""

    position: np.ndarray
    intensity: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "position", _vec3("PointLight.position", self.position))
        inten = np.broadcast_to(np.asarray(self.intensity, dtype=np.float64), (3,)).copy()
        if not np.all(np.isfinite(inten)) or np.any(inten < 0):
            raise ValueError(f"PointLight.intensity: expected finite >= 0, got {self.intensity!r}")
        inten.setflags(write=False)
        object.__setattr__(self, "intensity", inten)


@dataclass(frozen=True)
class Scene:
    """Triangles + albedo + camera + lights + ambient.

    vertices : (n, 3) float32, world units
    faces : (m, 3) int32, indices into vertices
    albedo : (m, 3) float32 in [0, 1], diffuse reflectance per triangle
    lights : tuple of PointLight
    ambient : (3,) float32, ambient radiance factor (pixel += albedo * ambient)
    degenerate_f32 : triangles with a non-zero area in the float64 vertices the scene was made
        from and a zero one in its float32 vertices (``scenes.validate.degenerate_in_float32``).
        Counted here whenever ``vertices`` arrive wider than float32, so a loader or generator
        that hands its float64 vertices over gets the count for free; otherwise the value given
        (0: the float32 vertices are the source and nothing was lost).
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    albedo: np.ndarray
    camera: Camera
    lights: tuple[PointLight, ...] = ()
    ambient: np.ndarray = field(default_factory=lambda: np.full(3, 0.05, np.float32))
    degenerate_f32: int = 0

    def __post_init__(self):
        source = np.asarray(self.vertices)
        with np.errstate(over="ignore", invalid="ignore"):
            v = np.ascontiguousarray(source, dtype=np.float32)
        f = np.ascontiguousarray(self.faces, dtype=np.int32)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"Scene.vertices: expected (n, 3), got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"Scene.faces: expected (m, 3), got {f.shape}")
        alb = np.asarray(self.albedo, dtype=np.float32)
        if alb.shape == (3,):
            alb = np.broadcast_to(alb, (len(f), 3))
        alb = np.ascontiguousarray(alb, dtype=np.float32)
        if alb.shape != (len(f), 3):
            raise ValueError(f"Scene.albedo: expected (3,) or ({len(f)}, 3), got {alb.shape}")
        amb = np.ascontiguousarray(np.broadcast_to(np.asarray(self.ambient, np.float32), (3,)))
        lost = int(self.degenerate_f32)
        if source.dtype.kind == "f" and source.dtype.itemsize > 4 and len(f) and len(v) \
                and 0 <= int(f.min()) and int(f.max()) < len(v):
            from scenes.validate import degenerate_in_float32

            lost = degenerate_in_float32(source, f)
        object.__setattr__(self, "degenerate_f32", lost)
        for arr in (v, f, alb, amb):
            arr.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(self, "albedo", alb)
        object.__setattr__(self, "ambient", amb)
        object.__setattr__(self, "lights", tuple(self.lights))

    @property
    def n_triangles(self) -> int:
        return int(self.faces.shape[0])

    def triangles(self) -> np.ndarray:
        """(m, 3, 3) float32 corner positions, triangle-major."""
        return self.vertices[self.faces]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) float64 of the referenced vertices."""
        if self.n_triangles == 0:
            z = np.zeros(3)
            return z, z
        from scenes.validate import used_vertices

        used = used_vertices(self.vertices, self.faces)
        return used.min(axis=0).astype(np.float64), used.max(axis=0).astype(np.float64)

    def degenerate_count(self) -> int:
        """Number of zero-area triangles (kept: they are a hard case, not an error)."""
        tri = self.triangles().astype(np.float64)
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        return int(np.count_nonzero(np.einsum("ij,ij->i", n, n) == 0.0))

    def offset_to_extent(self) -> float:
        """Distance of the bounding box's centre from the origin over its diagonal
        (``scenes.validate.offset_to_extent``): how far float32 rounding reaches into the mesh."""
        from scenes.validate import offset_to_extent

        return offset_to_extent(self.vertices, self.faces)

    def precision_warning(self, offset_extent: float | None = None) -> str:
        """One line on what float32 rounding costs this scene, or "" (``scenes.validate``);
        ``offset_extent``: ``offset_to_extent()`` where the caller has it already (a pass over
        every face index)."""
        from scenes.validate import precision_warning

        ratio = self.offset_to_extent() if offset_extent is None else offset_extent
        return precision_warning(self.degenerate_f32, self.n_triangles, ratio)

    def replace(self, **changes) -> "Scene":
        return dataclasses.replace(self, **changes)
