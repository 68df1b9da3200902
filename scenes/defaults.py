"""Default camera, light and material that turn a bare mesh into a complete scene.

Choices and reasons:

- Camera: frames the mesh's bounding sphere (centre = bounding-box centre, radius = farthest
  referenced vertex from it) with a 45 degree field of view, so any mesh file is visible whole,
  whatever its units. The eye looks along -z from the +z side, raised 20 degrees, with +y up:
  most scanned meshes (bunny, dragon, armadillo, lucy) are y-up and face +z. The distance is
  ``radius / sin(fov / 2)`` for the narrower of the two fields of view, so the sphere touches the
  image border and is never cut off, plus 10 % margin.
- Light: one point light, a "key light" above and to the right of the camera. Its intensity is
  ``pi * r**2`` (r = light-to-centre distance), so the irradiance at the mesh centre at normal
  incidence is ``pi`` and a white Lambertian surface there facing the light renders as exactly
  ``1.0 * albedo`` (the pipeline computes ``albedo / pi * I * cos / r**2``). Well exposed, never
  blown out on the 0.8 grey default albedo.
- Albedo 0.8 grey and ambient 0.05: bright enough to read shapes, dark enough that shadows show.
"""
from __future__ import annotations

import math

import numpy as np

from scenes.model import Camera, PointLight

DEFAULT_FOV_DEG = 45.0
DEFAULT_WIDTH = 512
DEFAULT_HEIGHT = 512
DEFAULT_ALBEDO = (0.8, 0.8, 0.8)
DEFAULT_AMBIENT = (0.05, 0.05, 0.05)
# Looking direction of the default camera, from the eye towards the centre: -z, 20 deg downwards.
_ELEVATION_DEG = 20.0
_MARGIN = 1.1


_CHUNK = 1 << 20  # vertices per pass of bounding_sphere


def bounding_sphere(vertices: np.ndarray) -> tuple[np.ndarray, float]:
    """(centre (3,) float64, radius) of the bounding-box-centred sphere enclosing ``vertices``.

    vertices : (n, 3), world units. An empty array or a single point gives radius 1.0 so a camera
    can still be placed (such a scene is rejected by the loaders anyway).
    """
    v = np.asarray(vertices).reshape(-1, 3)
    if len(v) == 0:
        return np.zeros(3), 1.0
    centre = 0.5 * (v.min(axis=0).astype(np.float64) + v.max(axis=0).astype(np.float64))
    # in chunks: float64 temporaries of the whole array were 48 bytes a vertex
    radius = 0.0
    for i in range(0, len(v), _CHUNK):
        part = np.asarray(v[i:i + _CHUNK], np.float64) - centre
        radius = max(radius, float(np.sqrt(np.einsum("ij,ij->i", part, part).max())))
    if not radius > 0.0:
        radius = 1.0
    return centre, radius


def default_camera(vertices: np.ndarray, width: int = DEFAULT_WIDTH, height: int = DEFAULT_HEIGHT,
                   fov_deg: float = DEFAULT_FOV_DEG) -> Camera:
    """A pinhole camera that frames the bounding sphere of ``vertices`` (see module docstring)."""
    centre, radius = bounding_sphere(vertices)
    half_v = math.radians(fov_deg) / 2.0
    half_h = math.atan(math.tan(half_v) * width / height)
    distance = _MARGIN * radius / math.sin(min(half_v, half_h))
    el = math.radians(_ELEVATION_DEG)
    # Unit vector from the centre towards the eye.
    back = np.array([0.0, math.sin(el), math.cos(el)])
    return Camera(eye=centre + distance * back, look_at=centre, up=(0.0, 1.0, 0.0),
                  fov_deg=fov_deg, width=width, height=height)


def exposure_intensity(light_position, target) -> float:
    """Intensity giving irradiance ``pi`` at ``target`` (normal incidence): ``pi * r**2``.

    With the pipeline's ``albedo / pi * I * cos / r**2`` a white surface there renders as 1.0.
    """
    r2 = float(np.sum((np.asarray(light_position, float) - np.asarray(target, float)) ** 2))
    return math.pi * max(r2, 1e-30)


def default_lights(vertices: np.ndarray, camera: Camera | None = None) -> tuple[PointLight, ...]:
    """One key light above-right of the camera, exposed so the mesh centre renders at 1.0*albedo.

    vertices : (n, 3) world units; camera : the scene's camera (default: ``default_camera``).
    """
    centre, radius = bounding_sphere(vertices)
    cam = camera if camera is not None else default_camera(vertices)
    right, up, fwd = cam.basis()
    dist = float(np.linalg.norm(cam.eye - centre)) or radius
    # Half a camera distance to the right and up: shading varies across the mesh and shadows fall
    # down-left, visible from the camera, instead of hiding behind the objects.
    position = cam.eye + 0.5 * dist * (right + up)
    return (PointLight(position=position, intensity=exposure_intensity(position, centre)),)
