"""Property: whatever a suite holds, validating it gives a Suite or one ``UserError``.

Hypothesis damages a valid suite: a value anywhere in it replaced by one of another type or
range (``repeats: true``, ``width: -3``, ``triangles: 1e11``, nested lists, huge integers, NaN),
keys added or removed, and the YAML text itself cut, given bytes that are not UTF-8 or a
byte-order mark. Suite validation must answer each with a Suite or a one-line ``UserError``
naming the file, never another exception (a ``TypeError`` from a comparison, a
``RecursionError``, a pydantic error object): that is what ``raybench run`` prints and exits 2 on.
"""
from __future__ import annotations

import copy
import math
from pathlib import Path

import pytest
import yaml

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from harness.errors import UserError  # noqa: E402
from harness.run import config  # noqa: E402

BASE = {
    "suite": "p", "repeats": 2, "warmup": 1, "reference": "oracle",
    "rays": {"primary": {"width": 8, "height": 8}, "shadow": True,
             "sets": [{"kind": "random", "count": 16, "seed": 1}]},
    "scenes": [{"name": "c", "generator": "cornell"},
               {"name": "b", "generator": "blob", "triangles": 200, "seed": 3},
               {"name": "m", "file": "missing.ply", "fallback": {"generator": "blob", "triangles": 100}}],
    "renderers": [{"name": "oracle"}, {"name": "naive", "params": {}}],
}

VALUES = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(allow_nan=True),
              st.sampled_from([math.inf, -math.inf, 1e11, "1e11", "3", "", "oracle", "nope", "cornell",
                               "hardcase:nope", "blob:12", "../../etc/passwd", "\x00"]),
              st.text(max_size=12)),
    lambda inner: st.one_of(st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=6)


def _paths(node, prefix=()):
    """Every (path, value) inside a parsed suite, lists and mappings alike."""
    yield prefix, node
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, prefix + (i,))


ALL_PATHS = [p for p, _ in _paths(BASE) if p]


def _set(doc, path, value, delete=False):
    node = doc
    for key in path[:-1]:
        node = node[key]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value


@st.composite
def damaged_suites(draw):
    doc = copy.deepcopy(BASE)
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p, _ in _paths(doc) if p]
        path = draw(st.sampled_from(paths))
        how = draw(st.sampled_from(["replace", "replace", "delete", "add"]))
        try:
            if how == "replace":
                _set(doc, path, draw(VALUES))
            elif how == "delete":
                _set(doc, path, None, delete=True)
            else:
                parent = path[:-1]
                node = doc
                for key in parent:
                    node = node[key]
                if isinstance(node, dict):
                    node[draw(st.text(min_size=1, max_size=8))] = draw(VALUES)
                elif isinstance(node, list):
                    node.append(draw(VALUES))
        except (KeyError, IndexError, TypeError):  # a path an earlier change removed
            pass
    return doc


SETTINGS = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@SETTINGS
@given(doc=damaged_suites())
def test_a_damaged_suite_mapping_is_a_suite_or_one_user_error(tmp_path, doc):
    try:
        suite = config.load_suite(doc, base_dir=tmp_path)
    except UserError as exc:
        assert "\n" not in str(exc), str(exc)
        return
    assert isinstance(suite, config.Suite)


@st.composite
def damaged_yaml(draw) -> bytes:
    text = yaml.safe_dump(draw(damaged_suites()), allow_unicode=True).encode("utf-8")
    how = draw(st.sampled_from(["as is", "cut", "bytes", "bom", "junk"]))
    if how == "cut":
        text = text[:draw(st.integers(0, len(text)))]
    elif how == "bytes":
        i = draw(st.integers(0, max(0, len(text) - 1)))
        text = text[:i] + draw(st.binary(min_size=1, max_size=4)) + text[i:]
    elif how == "bom":
        text = b"\xef\xbb\xbf" + text
    elif how == "junk":
        text = draw(st.binary(max_size=200))
    return text


@SETTINGS
@given(data=damaged_yaml())
def test_a_damaged_suite_file_is_a_suite_or_one_user_error(tmp_path, data):
    path = Path(tmp_path) / "s.yaml"
    path.write_bytes(data)
    try:
        config.load_suite(path)
    except UserError as exc:
        message = str(exc)
        assert "\n" not in message and message.startswith(str(path)), message


def test_strict_types_refuse_what_yaml_would_coerce(tmp_path):
    """``repeats: true`` is not 1, ``warmup: "3"`` is not 3, ``triangles: 1e11`` (a string to
    YAML 1.1) is not a number: each is the one line naming its key."""
    for key, value, where in (("repeats", True, "repeats"), ("warmup", "3", "warmup")):
        with pytest.raises(UserError, match=rf"^<suite dict>: {where}: expected int, got "):
            config.load_suite(dict(BASE, **{key: value}), base_dir=tmp_path)
    path = tmp_path / "t.yaml"
    path.write_text("suite: t\nscenes: [{name: b, generator: blob, triangles: 1e11}]\nrenderers: [{name: oracle}]\n")
    with pytest.raises(UserError, match=r"t\.yaml: scenes\[0\]\.triangles: "):
        config.load_suite(path)
