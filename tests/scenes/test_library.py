"""Library: build_scene, from_spec, decimate."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from harness.errors import UserError
from scenes import generators, library

MESHES = Path(__file__).resolve().parents[3] / "shared" / "meshes"  # ../shared beside the repo


def test_generators_registry_names_every_generator():
    assert set(library.GENERATORS) == {"cornell", "blob", "tetra", "mount", "soup", "sphere"}


def test_build_scene_generator_with_triangles_seed_and_params():
    scene = library.build_scene(generator="blob", triangles=3000, seed=4, amplitude=0.1,
                                width=100, height=50)
    ref = generators.blob(triangles=3000, seed=4, amplitude=0.1)
    np.testing.assert_array_equal(scene.vertices, ref.vertices)
    assert (scene.camera.width, scene.camera.height) == (100, 50)
    assert library.build_scene(name="b", generator="blob", triangles=3000).name == "b"


def test_build_scene_unknown_generator_lists_known_ones():
    with pytest.raises(UserError, match=r"scene generator 'cornel' is unknown \(known: cornell, blob, "
                                        r"tetra, mount, soup, sphere\)"):
        library.build_scene(generator="cornel")


def test_build_scene_misspelled_parameter_is_rejected():
    with pytest.raises(UserError, match=r"scene generator 'blob': unknown parameter\(s\) amplitud "
                                        r"\(accepted: triangles, seed, amplitude, waves\)"):
        library.build_scene(generator="blob", amplitud=0.2)
    with pytest.raises(UserError, match=r"'cornell' has a fixed size and takes no 'triangles'"):
        library.build_scene(generator="cornell", triangles=100)


def test_build_scene_needs_exactly_one_of_generator_or_file(tmp_path):
    with pytest.raises(UserError, match="exactly one of 'generator' or 'file'"):
        library.build_scene()
    with pytest.raises(UserError, match="exactly one of 'generator' or 'file'"):
        library.build_scene(generator="cornell", file="x.ply")


def test_build_scene_resolves_relative_files_from_base_dir(tmp_path):
    (tmp_path / "meshes").mkdir()
    trimesh.creation.icosphere(1).export(tmp_path / "meshes" / "ball.ply")
    scene = library.build_scene(file="meshes/ball.ply", base_dir=tmp_path)
    assert scene.n_triangles == 80 and scene.name == "ball"
    with pytest.raises(UserError) as err:
        library.build_scene(file="meshes/nope.ply", base_dir=tmp_path)
    msg = str(err.value)
    assert str(tmp_path / "meshes" / "nope.ply") in msg
    assert "relative paths are resolved from base_dir" in msg and "\n" not in msg


def test_build_scene_file_with_unknown_parameter_is_rejected(tmp_path):
    trimesh.creation.icosphere(1).export(tmp_path / "ball.ply")
    with pytest.raises(UserError, match=r"unknown parameter\(s\) amplitude"):
        library.build_scene(file=tmp_path / "ball.ply", amplitude=0.3)


def test_from_spec_generator_name_count_and_keywords():
    assert library.from_spec("cornell").n_triangles == 30
    assert abs(library.from_spec("blob:5000").n_triangles - 5000) <= 100
    assert library.from_spec("tetra:sf=3").n_triangles == 64
    assert library.from_spec("mount:sf=2,seed=3").n_triangles == 32
    scene = library.from_spec("cornell", width=40, height=30)
    assert (scene.camera.width, scene.camera.height) == (40, 30)
    with pytest.raises(UserError, match=r"--scene blob:many: expected 'blob:N'"):
        library.from_spec("blob:many")


def test_from_spec_path_and_unknown_spec(tmp_path):
    path = tmp_path / "ball.obj"
    trimesh.creation.icosphere(1).export(path)
    scene = library.from_spec(str(path), width=64, height=64)
    assert scene.n_triangles == 80 and scene.camera.width == 64
    with pytest.raises(UserError, match=r"--scene blobby: neither a scene generator \(known: cornell"):
        library.from_spec("blobby")
    with pytest.raises(UserError, match=r"missing\.ply: mesh file not found"):
        library.from_spec(str(tmp_path / "missing.ply"))


def test_decimate_hits_target_and_keeps_camera_and_lights():
    scene = generators.blob(triangles=20000, seed=1)
    small = library.decimate(scene, 2000)
    assert abs(small.n_triangles - 2000) <= 0.02 * 2000
    assert small.camera == scene.camera
    assert small.lights == scene.lights
    lo, hi = small.bounds()
    lo0, hi0 = scene.bounds()
    np.testing.assert_allclose(lo, lo0, atol=0.05)
    np.testing.assert_allclose(hi, hi0, atol=0.05)


def test_decimate_carries_per_triangle_albedo_over():
    a = generators.sphere(triangles=4000)
    albedo = np.where((a.triangles().mean(axis=1)[:, 0] > 0)[:, None], [1.0, 0, 0], [0, 0, 1.0])
    small = library.decimate(a.replace(albedo=albedo), 400)
    cx = small.triangles().mean(axis=1)[:, 0]
    red = np.all(small.albedo == [1, 0, 0], axis=1)
    assert np.all(cx[red] > -0.1) and np.all(cx[~red] < 0.1)


def test_decimate_merges_soup_vertices_first():
    # tetra writes 4 separate corners per tetrahedron, shared with its neighbours' corners.
    scene = generators.tetra(sf=5)
    out = library.decimate(scene, 256)
    assert abs(out.n_triangles - 256) <= 0.02 * 256


def test_decimate_rejects_a_target_above_the_count():
    with pytest.raises(UserError, match=r"cannot decimate 30 triangles up to 100"):
        library.decimate(generators.cornell(), 100)


def test_build_scene_decimate_and_file_triangles_mean_the_same(tmp_path):
    trimesh.creation.icosphere(4).export(tmp_path / "ball.ply")  # 5120 triangles
    a = library.build_scene(file="ball.ply", base_dir=tmp_path, decimate=1000)
    b = library.build_scene(file="ball.ply", base_dir=tmp_path, triangles=1000)
    assert abs(a.n_triangles - 1000) <= 20
    np.testing.assert_array_equal(a.vertices, b.vertices)


@pytest.mark.slow
@pytest.mark.skipif(not (MESHES / "dragon_res2.ply.gz").exists(), reason="../shared/meshes absent")
def test_dragon_decimates_to_the_papers_sizes():
    dragon = library.build_scene(file=MESHES / "dragon_res2.ply.gz")
    for target in (10000, 50000):
        assert abs(library.decimate(dragon, target).n_triangles - target) <= 0.02 * target
