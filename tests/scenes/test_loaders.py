"""Loaders: every format, gzip, validation errors, OBJ negative indices, NFF parsing."""
from __future__ import annotations

import gzip
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from harness.errors import UserError
from scenes import defaults, loaders, nff

MESHES = Path(__file__).resolve().parents[3] / "shared" / "meshes"  # ../shared beside the repo
SPD = Path(__file__).resolve().parents[3] / "shared" / "spd"


def _box() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(2.0, 1.0, 0.5))


def _same_triangles(scene, mesh: trimesh.Trimesh) -> bool:
    """Same set of triangles (as sorted corner tuples), whatever the vertex order."""
    def key(tris):
        return sorted(tuple(sorted(map(tuple, np.round(t, 5).tolist()))) for t in tris)
    return key(scene.triangles().astype(np.float64)) == key(mesh.vertices[mesh.faces])


def _write(path: Path, data) -> Path:
    path.write_bytes(data.encode() if isinstance(data, str) else data)
    return path


@pytest.mark.parametrize("ext", ["ply", "stl", "off", "glb", "obj"])
def test_load_mesh_reads_each_format(tmp_path, ext):
    mesh = _box()
    path = _write(tmp_path / f"box.{ext}", mesh.export(file_type=ext))
    scene = loaders.load_mesh(path)
    assert scene.n_triangles == 12
    assert scene.name == "box"
    assert _same_triangles(scene, mesh)
    lo, hi = scene.bounds()
    np.testing.assert_allclose(lo, [-1.0, -0.5, -0.25], atol=1e-6)
    np.testing.assert_allclose(hi, [1.0, 0.5, 0.25], atol=1e-6)


@pytest.mark.parametrize("ext", ["ply", "obj", "stl"])
def test_load_mesh_reads_gzipped_files(tmp_path, ext):
    mesh = _box()
    data = mesh.export(file_type=ext)
    path = _write(tmp_path / f"box.{ext}.gz", gzip.compress(data.encode() if isinstance(data, str) else data))
    scene = loaders.load_mesh(path)
    assert scene.name == "box"
    assert _same_triangles(scene, mesh)


def test_load_gltf_scene_concatenates_geometries_with_world_transforms(tmp_path):
    sc = trimesh.Scene()
    sc.add_geometry(_box(), node_name="a")
    sc.add_geometry(_box(), node_name="b", transform=trimesh.transformations.translation_matrix([10, 0, 0]))
    path = _write(tmp_path / "two.glb", sc.export(file_type="glb"))
    scene = loaders.load_mesh(path)
    assert scene.n_triangles == 24
    lo, hi = scene.bounds()
    np.testing.assert_allclose(lo, [-1.0, -0.5, -0.25], atol=1e-6)
    np.testing.assert_allclose(hi, [11.0, 0.5, 0.25], atol=1e-6)


def test_load_gltf_with_external_buffers(tmp_path):
    files = trimesh.Scene(_box()).export(file_type="gltf")
    for name, data in files.items():
        _write(tmp_path / name, data)
    scene = loaders.load_mesh(tmp_path / "model.gltf")
    assert _same_triangles(scene, _box())


def test_file_colours_become_albedo(tmp_path):
    mesh = _box()
    mesh.visual.face_colors = np.tile([255, 0, 0, 255], (12, 1))
    mesh.visual.face_colors[0] = [188, 188, 188, 255]  # sRGB 188 ~ linear 0.5
    scene = loaders.load_mesh(_write(tmp_path / "red.ply", mesh.export(file_type="ply")))
    np.testing.assert_allclose(scene.albedo[1:], [[1, 0, 0]] * 11)
    np.testing.assert_allclose(scene.albedo[0], 0.5, atol=0.01)
    pbr = _box()
    pbr.visual = trimesh.visual.TextureVisuals(
        material=trimesh.visual.material.PBRMaterial(baseColorFactor=[0.2, 0.4, 0.6, 1.0]))
    scene = loaders.load_mesh(_write(tmp_path / "pbr.glb", trimesh.Scene(pbr).export(file_type="glb")))
    np.testing.assert_allclose(scene.albedo, [[0.2, 0.4, 0.6]] * 12, atol=1 / 255)


def test_loaded_mesh_gets_default_camera_light_albedo_and_ambient(tmp_path):
    path = _write(tmp_path / "box.ply", _box().export(file_type="ply"))
    scene = loaders.load_mesh(path, width=320, height=200)
    cam = scene.camera
    assert (cam.width, cam.height, cam.fov_deg) == (320, 200, 45.0)
    np.testing.assert_allclose(cam.look_at, [0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(scene.albedo, 0.8)
    np.testing.assert_allclose(scene.ambient, 0.05)
    (light,) = scene.lights
    # Exposure rule: irradiance pi at the mesh centre, so a white surface renders 1.0 * albedo.
    r2 = np.sum(light.position ** 2)
    np.testing.assert_allclose(light.intensity / r2, math.pi, rtol=1e-9)


def test_default_camera_frames_the_bounding_sphere():
    rng = np.random.default_rng(12345)
    v = rng.normal(size=(500, 3)) * [3.0, 1.0, 0.5] + [10.0, -4.0, 2.0]
    for w, h in ((512, 512), (800, 200), (200, 800)):
        cam = defaults.default_camera(v, w, h)
        centre, radius = defaults.bounding_sphere(v)
        right, up, fwd = cam.basis()
        rel = v - cam.eye
        z = rel @ fwd
        assert np.all(z > 0), "every vertex in front of the camera"
        tan_v = math.tan(math.radians(cam.fov_deg) / 2)
        tan_h = tan_v * w / h
        assert np.all(np.abs(rel @ up) / z < tan_v), "inside the vertical field of view"
        assert np.all(np.abs(rel @ right) / z < tan_h), "inside the horizontal field of view"


def test_obj_negative_indices_resolve_against_vertices_read_so_far(tmp_path):
    text = """
v 0 0 0
v 1 0 0
v 0 1 0
f -3 -2 -1
v 5 5 5
v 6 5 5
v 5 6 5
v 5 5 6
f -4/1/1 -3/2/2 -2/3/3 -1/4/4
f 1//1 2//1 7//1
"""
    path = _write(tmp_path / "neg.obj", text)
    scene = loaders.load_mesh(path)
    tris = scene.triangles().astype(np.float64)
    np.testing.assert_array_equal(tris[0], [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    # the quad is fan-triangulated: (a, b, c), (a, c, d)
    np.testing.assert_array_equal(tris[1], [[5, 5, 5], [6, 5, 5], [5, 6, 5]])
    np.testing.assert_array_equal(tris[2], [[5, 5, 5], [5, 6, 5], [5, 5, 6]])
    np.testing.assert_array_equal(tris[3], [[0, 0, 0], [1, 0, 0], [5, 5, 6]])


def test_obj_mtl_kd_becomes_per_triangle_albedo(tmp_path):
    _write(tmp_path / "m.mtl", "newmtl red\nKd 1 0 0\nnewmtl blue\nKd 0 0 2\n")
    _write(tmp_path / "m.obj", "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"
                               "usemtl red\nf 1 2 3\nusemtl blue\nf 1 2 3\nusemtl nosuch\nf 1 2 3\n")
    scene = loaders.load_mesh(tmp_path / "m.obj")
    np.testing.assert_allclose(scene.albedo, [[0.8, 0.8, 0.8], [1, 0, 0], [0, 0, 1], [0.8, 0.8, 0.8]])


@pytest.mark.skipif(not (MESHES / "cornell_box.obj").exists(), reason="../shared/meshes absent")
def test_cornell_box_obj_loads_with_its_true_bounds():
    # trimesh resolves the file's negative indices wrongly (issue #2364) and gets y <= 330.
    scene = loaders.load_mesh(MESHES / "cornell_box.obj")
    assert scene.n_triangles == 36
    lo, hi = scene.bounds()
    np.testing.assert_allclose(lo, [0, 0, 0])
    np.testing.assert_allclose(hi, [556.0, 548.8, 559.2], rtol=1e-6)
    colours = {tuple(c) for c in scene.albedo.tolist()}
    assert {(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (1.0, 1.0, 1.0)} <= colours


# ----------------------------------------------------------------------------- validation
PLY_HEADER = """ply
format ascii 1.0
element vertex {nv}
property float x
property float y
property float z
element face {nf}
property list uchar int vertex_indices
end_header
"""


def _ply(vertices: str, faces: str) -> str:
    nv = len(vertices.strip().splitlines()) if vertices.strip() else 0
    nf = len(faces.strip().splitlines()) if faces.strip() else 0
    return PLY_HEADER.format(nv=nv, nf=nf) + vertices + faces


def test_missing_file_names_the_path(tmp_path):
    path = tmp_path / "nope.ply"
    with pytest.raises(UserError, match=r"nope\.ply: mesh file not found"):
        loaders.load_mesh(path)


def test_unknown_format_lists_supported_extensions(tmp_path):
    path = _write(tmp_path / "mesh.xyz", "1 2 3\n")
    with pytest.raises(UserError, match=r"unknown mesh format '\.xyz' \(supported: \.obj, \.ply, .*\.ply\.gz"):
        loaders.load_mesh(path)


def test_empty_mesh_is_rejected(tmp_path):
    path = _write(tmp_path / "empty.ply", _ply("0 0 0\n1 0 0\n", ""))
    with pytest.raises(UserError, match=r"empty\.ply: the mesh has no triangles \(trimesh read a PointCloud"):
        loaders.load_mesh(path)
    with pytest.raises(UserError, match=r"empty\.obj: the mesh has no triangles \(1 vertices, 0 faces\)"):
        loaders.load_mesh(_write(tmp_path / "empty.obj", "# nothing\nv 0 0 0\n"))


def test_nan_vertex_is_counted_with_its_first_index(tmp_path):
    path = _write(tmp_path / "nan.ply", _ply("0 0 0\n1 0 0\nnan 1 0\n0 1 nan\n", "3 0 1 2\n3 0 2 3\n"))
    with pytest.raises(UserError, match=r"nan\.ply: 2 vertices are NaN \(first: vertex 2\)\. Repair"):
        loaders.load_mesh(path)


def test_inf_vertex_is_counted_with_its_first_index(tmp_path):
    path = _write(tmp_path / "inf.obj", "v 0 0 0\nv inf 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(UserError, match=r"inf\.obj: 1 vertices are infinite \(first: vertex 1\)"):
        loaders.load_mesh(path)
    # finite in float64 but not in float32: the renderers would see inf
    path = _write(tmp_path / "big.obj", "v 0 0 0\nv 1e39 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(UserError, match="infinite"):
        loaders.load_mesh(path)


def test_face_index_out_of_range_names_the_first_face(tmp_path):
    path = _write(tmp_path / "oor.ply", _ply("0 0 0\n1 0 0\n0 1 0\n", "3 0 1 2\n3 0 1 7\n"))
    with pytest.raises(UserError, match=r"oor\.ply: 1 faces index a vertex out of range \(first: face 1 "
                                        r"-> vertices \[0, 1, 7\].*has 3 vertices"):
        loaders.load_mesh(path)
    path = _write(tmp_path / "oor.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 -4\n")
    with pytest.raises(UserError, match=r"out of range \(first: face 1 -> vertices \[0, 1, -1\]"):
        loaders.load_mesh(path)


def test_degenerate_triangles_are_kept_and_counted(tmp_path):
    path = _write(tmp_path / "deg.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\n"
                                        "f 1 2 3\nf 1 2 4\nf 1 1 3\n")
    scene = loaders.load_mesh(path)
    assert scene.n_triangles == 3
    assert scene.degenerate_count() == 2


@pytest.mark.parametrize("ext", ["ply", "off", "glb", "obj", "stl"])
def test_corrupt_file_is_a_user_error(tmp_path, ext):
    path = _write(tmp_path / f"junk.{ext}", b"\x00\x01garbage\xff bytes " * 20)
    with pytest.raises(UserError, match=rf"junk\.{ext}: (cannot read as {ext.upper()}|binary data in an OBJ)"):
        loaders.load_mesh(path)


def test_truncated_ply_is_a_user_error(tmp_path):
    data = trimesh.creation.icosphere(2).export(file_type="ply")
    for cut in (40, len(data) // 2, len(data) - 7):
        path = _write(tmp_path / "cut.ply", data[:cut])
        with pytest.raises(UserError, match=r"cut\.ply: (cannot read as PLY|the mesh has no)"):
            loaders.load_mesh(path)


def test_bad_gzip_is_a_user_error(tmp_path):
    path = _write(tmp_path / "bad.ply.gz", b"not gzip at all")
    with pytest.raises(UserError, match=r"bad\.ply\.gz: not a valid gzip file"):
        loaders.load_mesh(path)


def test_bad_obj_lines_name_the_line(tmp_path):
    path = _write(tmp_path / "b.obj", "v 0 0 0\nv 1 0 x\n")
    with pytest.raises(UserError, match=r"b\.obj:2: bad vertex line"):
        loaders.load_mesh(path)
    path = _write(tmp_path / "z.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n")
    with pytest.raises(UserError, match=r"z\.obj:4: face index 0 is invalid"):
        loaders.load_mesh(path)


# ------------------------------------------------------------------------------------ NFF
SMALL_NFF = """# a hand-written NFF scene
b 0.1 0.2 0.3
v
from 0 -10 2
at 0 0 1
up 0 0 1
angle 30
hither 1
resolution 320 240
l 0 -5 10
l 4 0 0 0.5 0.5 0.5
f 1 0.5 0.25 0.8 0 1 0 1
p 4
-1 -1 0
1 -1 0
1 1 0
-1 1 0
f 2 2 2 1 0 1 0 1
pp 3
0 0 1 0 0 1
1 0 1 0 0 1
0 1 1 0 0 1
s 0 0 3 0.5
"""


def test_nff_small_scene_parses_exactly(tmp_path):
    path = _write(tmp_path / "small.nff", SMALL_NFF)
    scene = loaders.load_mesh(path)
    cam = scene.camera
    np.testing.assert_array_equal(cam.eye, [0, -10, 2])
    np.testing.assert_array_equal(cam.look_at, [0, 0, 1])
    np.testing.assert_array_equal(cam.up, [0, 0, 1])
    assert (cam.fov_deg, cam.width, cam.height) == (30.0, 320, 240)
    sphere_tris = 2 * nff.SPHERE_LON * (nff.SPHERE_LAT - 1)
    assert scene.n_triangles == 2 + 1 + sphere_tris
    tris = scene.triangles().astype(np.float64)
    np.testing.assert_array_equal(tris[0], [[-1, -1, 0], [1, -1, 0], [1, 1, 0]])
    np.testing.assert_array_equal(tris[1], [[-1, -1, 0], [1, 1, 0], [-1, 1, 0]])
    np.testing.assert_array_equal(tris[2], [[0, 0, 1], [1, 0, 1], [0, 1, 1]])  # pp normals dropped
    sph = tris[3:].reshape(-1, 3)
    np.testing.assert_allclose(np.linalg.norm(sph - [0, 0, 3], axis=1), 0.5, rtol=1e-6)
    # albedo = clamp(rgb * Kd)
    np.testing.assert_allclose(scene.albedo[:2], [[0.8, 0.4, 0.2]] * 2, rtol=1e-6)
    np.testing.assert_allclose(scene.albedo[2:], 1.0)
    # lights: positions kept; intensity = colour * pi * r^2 / n, r to the bbox centre (0, 0, 1.75)
    centre = np.array([0.0, 0.0, 1.75])
    assert len(scene.lights) == 2
    for light, pos, colour in zip(scene.lights, ([0, -5, 10], [4, 0, 0]), (1.0, 0.5)):
        np.testing.assert_array_equal(light.position, pos)
        r2 = np.sum((np.array(pos) - centre) ** 2)
        np.testing.assert_allclose(light.intensity, colour * math.pi * r2 / 2, rtol=1e-6)


def test_nff_resolution_override_keeps_the_view(tmp_path):
    path = _write(tmp_path / "small.nff.gz", gzip.compress(SMALL_NFF.encode()))
    scene = loaders.load_mesh(path, width=64, height=48)
    assert (scene.camera.width, scene.camera.height, scene.camera.fov_deg) == (64, 48, 30.0)
    np.testing.assert_array_equal(scene.camera.eye, [0, -10, 2])


# A view down -z with angle 90: NFF's angle spans the outer ray centres, so at resolution n the
# rays cross the plane z = -d at x, y = d * k * 2 / (n - 1), k = -(n-1)/2 .. (n-1)/2.
VIEW_NFF = """v
from 0 0 0
at 0 0 -1
up 0 1 0
angle 90
hither {hither}
resolution 9 9
"""


def _square(half: float, z: float) -> str:
    return (f"p 4\n{-half} {-half} {z}\n{half} {-half} {z}\n{half} {half} {z}\n"
            f"{-half} {half} {z}\n")


def _eye_hits(path, **resolution):
    from harness.pipeline import primary_rays
    from renderers.oracle import Oracle

    scene = loaders.load_mesh(path, **resolution)
    oracle = Oracle()
    oracle.build(scene)
    return scene, oracle.intersect(primary_rays(scene.camera)).prim


@pytest.mark.parametrize("resolution, inside", [({}, 7), ({"width": 17, "height": 17}, 15),
                                                ({"width": 513, "height": 513}, 487)])
def test_nff_angle_spans_the_outer_ray_centres(tmp_path, resolution, inside):
    # The square's edges are at x, y = ±1.9 on z = -2, i.e. ±0.95 of the outer rays' ±1 at distance
    # 1. At 9x9 the ray centres are k/4 apart, |k| <= 4: the 7 with |k/4| < 0.95 per axis hit, 49
    # rays. At 17x17: k/8, 15 per axis. At 513x513 (SPD's 512x512 corner rays): k/256,
    # |k| <= 243 -> 487 per axis. Read as edge to edge, all 81 rays of 9x9 would hit.
    path = _write(tmp_path / "view.nff", VIEW_NFF.format(hither=0) + _square(1.9, -2.0))
    scene, prim = _eye_hits(path, **resolution)
    assert scene.camera.fov_spans == "centres"
    hit = (prim == 0) | (prim == 1)
    n = scene.camera.width
    assert hit.sum() == inside * inside
    rows = hit.reshape(n, n).any(axis=1)
    assert rows.sum() == inside and not rows[0] and not rows[-1]


def test_nff_hither_plane_hides_nearer_geometry(tmp_path):
    # A wall at z = -1.4 covers every ray; the 1.9 square of the test above stands behind it at
    # z = -2. hither 1.5 puts the near plane at z = -1.5: the wall is in front of it and unseen,
    # even by the corner rays, whose distance to it, 1.4 * sqrt(3), exceeds 1.5 (hither is a
    # plane, not a sphere around the eye).
    body = _square(3.0, -1.4) + _square(1.9, -2.0)
    scene, prim = _eye_hits(_write(tmp_path / "h.nff", VIEW_NFF.format(hither=1.5) + body))
    assert scene.camera.near == 1.5
    assert np.count_nonzero((prim == 0) | (prim == 1)) == 0  # the wall (triangles 0, 1)
    assert np.count_nonzero(prim >= 2) == 49  # the square behind it, as without the wall
    _, prim = _eye_hits(_write(tmp_path / "h0.nff", VIEW_NFF.format(hither=0) + body))
    assert np.count_nonzero((prim == 0) | (prim == 1)) == 81  # no hither: the wall hides the square


def test_nff_concave_polygon_is_triangulated_without_spilling():
    # An L-shaped hexagon: a fan from vertex 0 would cover area outside the polygon.
    poly = np.array([[0, 0, 0], [2, 0, 0], [2, 1, 0], [1, 1, 0], [1, 2, 0], [0, 2, 0]], float)
    text = "p 6\n" + "\n".join(" ".join(map(str, p)) for p in np.roll(poly, -2, axis=0)) + "\n"
    scene = nff.parse_nff(text)
    tris = scene.triangles().astype(np.float64)
    cross = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    assert np.all(cross[:, 2] * np.sign(cross[0, 2]) > 0), "all triangles wind like the polygon"
    np.testing.assert_allclose(np.abs(cross[:, 2]).sum() / 2, 3.0)  # the L's area, no overlap
    centroids = tris.mean(axis=1)
    assert not np.any((centroids[:, 0] > 1) & (centroids[:, 1] > 1)), "nothing in the notch"


def test_nff_star_polygon_uses_a_centroid_fan():
    ang = np.arange(10) * 2 * np.pi / 10
    rad = np.where(np.arange(10) % 2 == 0, 2.0, 1.0)
    poly = np.stack([rad * np.cos(ang), rad * np.sin(ang), np.zeros(10)], axis=1)
    scene = nff.parse_nff("p 10\n" + "\n".join(" ".join(map(str, p)) for p in poly) + "\n")
    assert scene.n_triangles == 10
    tris = scene.triangles().astype(np.float64)
    area = np.abs(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])[:, 2]).sum() / 2
    expected = 10 * 0.5 * 2.0 * 1.0 * np.sin(2 * np.pi / 10)
    np.testing.assert_allclose(area, expected, rtol=1e-6)


def test_nff_cone_is_tessellated_as_an_open_frustum():
    scene = nff.parse_nff("c\n0 0 0 1\n0 0 2 0.5\n")
    assert scene.n_triangles == 2 * nff.CONE_SEGMENTS
    v = scene.vertices.astype(np.float64)
    r = np.hypot(v[:, 0], v[:, 1])
    np.testing.assert_allclose(r[v[:, 2] == 0], 1.0, rtol=1e-6)
    np.testing.assert_allclose(r[v[:, 2] == 2], 0.5, rtol=1e-6)


@pytest.mark.parametrize("text, match", [
    ("p 3\n0 0 0\n1 0 0\n", r"t\.nff: file ends inside polygon 'p'"),
    ("p 3\n0 0 0\n1 0 0\n0 x 0\n", r"t\.nff: a polygon vertex is not a number"),
    ("q 1 2 3\n", r"unknown NFF keyword 'q' .*supported: v, b, l, f, p, pp, s, c"),
    ("p 2\n0 0 0\n1 0 0\n", r"vertex count >= 3"),
    ("v\nfrom 0 0 0\nat 0 0 1\nup 0 0 1\nangle 45\nhither 1\nresolution 8 8\np 3\n0 0 0\n1 0 0\n0 1 0\n",
     r"invalid view block"),
    ("v\nfrom 0 0 0\nat 0 0 1\nup 0 1 0\nangle 45\nhither -1\nresolution 8 8\np 3\n0 0 0\n1 0 0\n0 1 0\n",
     r"invalid view block \(Camera.near: expected a finite distance >= 0, got -1"),
])
def test_nff_errors_are_one_line_user_errors(tmp_path, text, match):
    path = _write(tmp_path / "t.nff", text)
    with pytest.raises(UserError, match=match):
        loaders.load_mesh(path)


@pytest.mark.skipif(not (SPD / "tetra6.nff.gz").exists(), reason="../shared/spd absent")
def test_nff_spd_tetra6_loads_with_its_view():
    scene = loaders.load_mesh(SPD / "tetra6.nff.gz")
    assert scene.n_triangles == 4096
    np.testing.assert_allclose(scene.camera.eye, [1.02285, -3.17715, -2.17451])
    assert scene.camera.fov_deg == 45.0 and scene.camera.width == 512
    np.testing.assert_allclose(scene.albedo, [[1.0, 0.2, 0.2]] * 4096, rtol=1e-6)
    lo, hi = scene.bounds()
    np.testing.assert_allclose(lo, -1.0)
    np.testing.assert_allclose(hi, 1.0)


@pytest.mark.skipif(not (SPD / "gears4.nff.gz").exists(), reason="../shared/spd absent")
def test_nff_spd_gears_concave_faces_keep_their_area():
    # The 144-vertex gear faces are concave: a vertex fan would overlap itself and spill out.
    import re
    text = gzip.decompress((SPD / "gears4.nff.gz").read_bytes()).decode()
    block = re.search(r"p 144\n((?:.*\n){144})", text).group(1)
    poly = np.array([list(map(float, ln.split())) for ln in block.strip().splitlines()])
    scene = nff.parse_nff("p 144\n" + block)
    tris = scene.triangles().astype(np.float64)
    cross = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    x, y = poly[:, 0], poly[:, 1]
    shoelace = 0.5 * abs(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    np.testing.assert_allclose(np.linalg.norm(cross, axis=1).sum() / 2, shoelace, rtol=1e-5)


# --------------------------------------------------------------------------- headers, files, bounds


def test_ascii_ply_whose_header_counts_disagree_with_its_body_is_refused(tmp_path):
    """trimesh trusts the header: it silently drops the rows past its counts (or reads too few)."""
    text = ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
            "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
            "0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 2\n")
    path = _write(tmp_path / "extra.ply", text)
    with pytest.raises(UserError, match=r"extra\.ply: cannot read as PLY \(its header declares elements vertex 3, "
                                        r"face 1 \(4 rows\), the body has 5 rows\)"):
        loaders.load_mesh(path)


def test_off_whose_counts_disagree_with_its_body_is_refused(tmp_path):
    path = _write(tmp_path / "short.off", "OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 2\n")
    with pytest.raises(UserError, match=r"short\.off: cannot read as OFF \(its header declares 4 vertices and 2 "
                                        r"faces \(6 rows\), the body has 5 rows\)"):
        loaders.load_mesh(path)


def test_binary_stl_whose_triangle_count_disagrees_with_its_size_is_refused(tmp_path):
    data = bytearray(_box().export(file_type="stl"))
    data[80:84] = (13).to_bytes(4, "little")  # 12 triangles in the body
    path = _write(tmp_path / "lies.stl", bytes(data))
    with pytest.raises(UserError, match=r"lies\.stl: cannot read as STL \(its header declares 13 triangles"):
        loaders.load_mesh(path)


def test_glb_whose_declared_length_is_not_the_files_is_refused(tmp_path):
    data = bytearray(_box().export(file_type="glb"))
    data[8:12] = (len(data) + 100).to_bytes(4, "little")
    path = _write(tmp_path / "lies.glb", bytes(data))
    with pytest.raises(UserError, match=r"lies\.glb: cannot read as GLB \(its header declares"):
        loaders.load_mesh(path)


@pytest.mark.timeout(30)
def test_a_fifo_is_refused_not_read(tmp_path):
    import os

    fifo = tmp_path / "pipe.ply"
    os.mkfifo(fifo)  # reading it would block until a writer comes, which none will
    with pytest.raises(UserError, match=r"pipe\.ply: is a FIFO, not a regular mesh file"):
        loaders.load_mesh(fifo)


def test_a_compressed_mesh_is_inflated_only_up_to_the_cap(tmp_path):
    """The cap holds while inflating, whatever the gzip trailer says (a 1 MB file can inflate to
    GiBs): here 4 MiB of comment lines behind a valid header, against a 1 MiB cap."""
    mesh = _box().export(file_type="obj")
    data = ("# padding\n" * (400 << 10)) + mesh
    path = _write(tmp_path / "bomb.obj.gz", gzip.compress(data.encode(), compresslevel=9))
    assert path.stat().st_size < (64 << 10)
    with pytest.raises(UserError, match=r"bomb\.obj\.gz: inflates to more than 1 MiB \(the cap on a compressed mesh; "
                                        r".*raise the cap with --max-decompressed-mb\."):
        loaders.load_mesh(path, max_decompressed_bytes=1 << 20)
    assert loaders.load_mesh(path, max_decompressed_bytes=8 << 20).n_triangles == 12  # a raised cap reads it


def test_a_float64_mesh_far_from_the_origin_counts_what_float32_rounding_degenerates(tmp_path):
    """Case 6 of the hard cases as a file: an icosphere of radius 1 at 1e7 in an ASCII PLY with
    double coordinates. Its triangles have area in float64 and most have none in float32."""
    sphere = trimesh.creation.icosphere(2)
    sphere.apply_translation([1e7, 1e7, 1e7])
    lines = ["ply", "format ascii 1.0", f"element vertex {len(sphere.vertices)}", "property double x",
             "property double y", "property double z", f"element face {len(sphere.faces)}",
             "property list uchar int vertex_indices", "end_header"]
    lines += [" ".join(repr(float(c)) for c in v) for v in sphere.vertices]
    lines += ["3 " + " ".join(map(str, f)) for f in sphere.faces]
    scene = loaders.load_mesh(_write(tmp_path / "far.ply", "\n".join(lines) + "\n"))
    assert scene.degenerate_f32 > scene.n_triangles // 2
    assert scene.offset_to_extent() > 1e6
    warning = scene.precision_warning()
    assert warning.startswith(f"float32 precision: {scene.degenerate_f32} of {scene.n_triangles} triangles are "
                              "degenerate in float32 but not in the float64 source; the mesh sits")
    near = loaders.load_mesh(_write(tmp_path / "box.ply", _box().export(file_type="ply")))
    assert near.degenerate_f32 == 0 and near.precision_warning() == ""
