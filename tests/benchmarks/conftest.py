"""Fixtures of the benchmark-script smoke tests."""
from __future__ import annotations

import pytest

from harness import registry
from scenes.library import from_spec


@pytest.fixture
def blob_ply(tmp_path):
    """``make(triangles)``: a PLY file of a procedural blob, for the CPU benchmark scripts, whose
    occluded sections compare against Embree (skipped where trimesh or Embree is missing)."""
    trimesh = pytest.importorskip("trimesh")
    if not registry.probe("embree").available:
        pytest.skip("embree unavailable: the occluded section compares against it")

    def make(triangles: int):
        scene = from_spec(f"blob:{triangles}")
        mesh = tmp_path / f"blob{triangles}.ply"
        trimesh.Trimesh(scene.vertices, scene.faces, process=False).export(mesh)
        return mesh

    return make
