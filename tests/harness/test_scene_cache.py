"""harness.run.scene_cache: .npy and JSON entries, keyed by what the scene is made of."""
from __future__ import annotations

import os

import numpy as np
import pytest
import trimesh

from harness.run import scene_cache
from scenes import library


@pytest.fixture(autouse=True)
def own_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("RAYBENCH_CACHE", str(tmp_path / "user-cache"))


def test_a_scene_round_trips_through_npy_and_json(tmp_path):
    scene = library.build_scene(generator="cornell", width=16, height=8)
    folder = scene_cache.save_scene(tmp_path / "scene", scene)
    assert sorted(p.name for p in folder.iterdir()) == ["albedo.npy", "faces.npy", "meta.json", "vertices.npy"]
    back = scene_cache.load_scene(folder)
    np.testing.assert_array_equal(back.vertices, scene.vertices)
    np.testing.assert_array_equal(back.faces, scene.faces)
    assert back.camera.width == 16 and back.name == scene.name and len(back.lights) == len(scene.lights)


@pytest.mark.parametrize("damage", ["meta", "dtype", "shape", "object", "missing"])
def test_a_damaged_entry_is_a_miss_and_is_rebuilt(tmp_path, damage):
    scene = library.build_scene(generator="cornell")
    folder = scene_cache.save_scene(tmp_path / "scene", scene)
    if damage == "meta":
        (folder / "meta.json").write_text("{not json")
    elif damage == "dtype":
        np.save(folder / "faces.npy", scene.faces.astype(np.float64))
    elif damage == "shape":
        np.save(folder / "vertices.npy", scene.vertices[:3])
    elif damage == "object":
        np.save(folder / "albedo.npy", np.array([object()], dtype=object), allow_pickle=True)
    else:
        (folder / "vertices.npy").unlink()
    assert scene_cache.load_scene(folder) is None
    built = []
    again = scene_cache.get_scene(folder, lambda: built.append(1) or scene)
    assert built == [1] and again is scene
    assert scene_cache.load_scene(folder) is not None  # the entry was replaced


def test_the_key_changes_with_the_files_content(tmp_path):
    mesh = tmp_path / "m.ply"
    mesh.write_bytes(trimesh.creation.icosphere(1).export(file_type="ply"))
    key = scene_cache.content_key("recipe", {"file": str(mesh)})
    assert scene_cache.content_key("recipe", {"file": str(mesh)}) == key  # stable while nothing changes
    mesh.write_bytes(trimesh.creation.icosphere(2).export(file_type="ply"))
    assert scene_cache.content_key("recipe", {"file": str(mesh)}) != key
    assert scene_cache.content_key("other recipe", {"file": str(mesh)}) != key


def test_a_rewrite_that_restores_size_and_mtime_is_hashed_again(tmp_path):
    mesh = tmp_path / "m.obj"
    mesh.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    first = scene_cache.file_sha256(mesh)
    st = mesh.stat()
    mesh.write_text("v 0 0 0\nv 2 0 0\nv 0 1 0\nf 1 2 3\n")  # same size
    os.utime(mesh, ns=(st.st_atime_ns, st.st_mtime_ns))  # mtime put back, as cp -p would
    assert scene_cache.file_sha256(mesh) != first


def test_an_obj_keys_its_materials_too(tmp_path):
    (tmp_path / "m.mtl").write_text("newmtl a\nKd 1 0 0\n")
    mesh = tmp_path / "m.obj"
    mesh.write_text("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl a\nf 1 2 3\n")
    key = scene_cache.content_key("r", {"file": str(mesh)})
    (tmp_path / "m.mtl").write_text("newmtl a\nKd 0 1 0\n")
    assert scene_cache.content_key("r", {"file": str(mesh)}) != key


def test_a_generator_scene_is_keyed_by_the_code_that_makes_it(monkeypatch):
    key = scene_cache.content_key("r", {"generator": "cornell"})
    scene_cache.code_version.cache_clear()
    monkeypatch.setattr(scene_cache, "code_version", lambda: "another commit")
    assert scene_cache.content_key("r", {"generator": "cornell"}) != key
