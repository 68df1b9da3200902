"""Property: whatever bytes a mesh file holds, loading it gives a Scene or one ``UserError``.

Hypothesis generates the files: valid exports of every format cut short, with bytes flipped,
lines dropped or repeated, header counts changed, gzip members truncated, and plain junk. A
loader that lets another exception through (``IndexError`` from a header it trusted,
``struct.error``, ``UnicodeDecodeError``, numpy's reshape errors, ...) would end ``raybench
run`` in a traceback; the property asks for the one-line error every other bad input gets.
"""
from __future__ import annotations

import gzip
from pathlib import Path

import pytest
import trimesh

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from harness.errors import UserError  # noqa: E402
from scenes import loaders  # noqa: E402
from scenes.model import Scene  # noqa: E402

FORMATS = ("ply", "obj", "off", "stl", "glb")
NFF = (b"v\nfrom 0 0 5\nat 0 0 0\nup 0 1 0\nangle 45\nhither 1\nresolution 8 8\nb 0 0 0\n"
       b"l 1 1 1\nf 1 0 0 0 0 0 0 0\np 3\n0 0 0\n1 0 0\n0 1 0\n")


def _valid(fmt: str) -> bytes:
    """A small valid file of ``fmt`` (a box; ASCII or binary as trimesh writes it)."""
    if fmt == "nff":
        return NFF
    data = trimesh.creation.box(extents=(1.0, 2.0, 3.0)).export(file_type=fmt)
    return data.encode() if isinstance(data, str) else data


VALID = {fmt: _valid(fmt) for fmt in FORMATS + ("nff",)}


@st.composite
def mutated(draw) -> tuple[str, bytes]:
    """(file name, bytes): a valid file of a random format, damaged in a random way."""
    fmt = draw(st.sampled_from(sorted(VALID)))
    data = VALID[fmt]
    how = draw(st.sampled_from(["cut", "flip", "lines", "counts", "junk", "empty"]))
    if how == "cut":
        data = data[:draw(st.integers(0, max(0, len(data) - 1)))]
    elif how == "flip":
        buf = bytearray(data)
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(buf) - 1))
            buf[i] = draw(st.integers(0, 255))
        data = bytes(buf)
    elif how == "lines":
        lines = data.split(b"\n")
        i = draw(st.integers(0, max(0, len(lines) - 1)))
        if draw(st.booleans()):
            del lines[i]
        else:
            lines.insert(i, lines[i] if lines else b"")
        data = b"\n".join(lines)
    elif how == "counts":
        # A number in the header replaced by another (PLY/OFF counts, STL/GLB lengths in binary).
        digits = draw(st.integers(0, 10**9))
        data = data.replace(b"8", str(digits).encode(), 1) if b"8" in data[:200] else data[:40] + b"9" + data[41:]
    elif how == "junk":
        data = draw(st.binary(min_size=0, max_size=512))
    else:
        data = b""
    name = f"m.{fmt}"
    if draw(st.booleans()):  # the same bytes gzipped, perhaps cut short too
        data = gzip.compress(data)
        if draw(st.booleans()):
            data = data[:draw(st.integers(0, max(0, len(data) - 1)))]
        name += ".gz"
    return name, data


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.too_slow])
@given(case=mutated())
def test_a_damaged_mesh_file_is_a_scene_or_one_user_error(tmp_path, case):
    name, data = case
    path = Path(tmp_path) / name
    path.write_bytes(data)
    try:
        scene = loaders.load_mesh(path, max_decompressed_bytes=1 << 20)
    except UserError as exc:
        message = str(exc)
        assert "\n" not in message and message.startswith(str(path)), message
        return
    assert isinstance(scene, Scene) and scene.n_triangles > 0
