"""The registry: entry points only, one-line errors listing the known names, crash-proof probes."""
from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from harness import registry
from harness.contract import Availability, Renderer
from harness.errors import UserError

ROOT = Path(__file__).resolve().parents[2]
HERE = "tests.harness.test_registry"


class AbortsInProbe(Renderer):
    """A plugin whose availability check kills the process, like Mitsuba on libLLVM 15."""

    name = "aborts-in-probe"

    @classmethod
    def probe(cls) -> Availability:
        os.abort()


class RaisesInProbe(Renderer):
    name = "raises-in-probe"

    @classmethod
    def probe(cls) -> Availability:
        raise RuntimeError("driver table corrupt")


class Unavailable(Renderer):
    name = "unavailable"

    @classmethod
    def probe(cls) -> Availability:
        return Availability(False, "no OpenCL platform found", "install pocl-opencl-icd")


NotARenderer = object


@pytest.fixture
def extra(monkeypatch):
    """register_extra inside a sandbox: the env var and the caches are restored afterwards."""
    monkeypatch.delenv("RAYBENCH_EXTRA_RENDERERS", raising=False)
    # The probe subprocess imports this module as tests.harness.test_registry.
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    registry.entry_point_table.cache_clear()
    registry.probe.cache_clear()
    yield registry.register_extra
    monkeypatch.delenv("RAYBENCH_EXTRA_RENDERERS", raising=False)
    registry.entry_point_table.cache_clear()
    registry.probe.cache_clear()


def test_oracle_is_registered_and_names_are_sorted():
    names = registry.names()
    assert "oracle" in names and "naive" in names
    assert names == sorted(names)


def test_unknown_renderer_message_lists_the_known_names():
    with pytest.raises(UserError) as exc:
        registry.load("kd-gpu")
    msg = str(exc.value)
    assert re.fullmatch(r"renderer 'kd-gpu' is not registered \(known: .*\)\. Check the name, or install the "
                        r"package that provides it\.", msg), msg
    assert all(n in msg for n in registry.names())
    with pytest.raises(UserError, match=r"^configs/quick\.yaml: renderer 'kd-gpu' is not registered"):
        registry.load("kd-gpu", where="configs/quick.yaml")
    with pytest.raises(UserError, match="not registered"):
        registry.probe("kd-gpu")


def test_create_validates_parameters():
    assert registry.create("oracle", {"brute": True}).params["brute"] is True
    with pytest.raises(UserError, match=r"^oracle: unknown parameter 'brut' \(known: brute, leaf_size\)\.$"):
        registry.create("oracle", {"brut": True})


def test_register_extra_adds_a_renderer_for_this_process_and_subprocesses(extra):
    extra("oracle-copy", "renderers.oracle:Oracle")
    assert "oracle-copy" in registry.names()
    from renderers.oracle import Oracle
    assert registry.load("oracle-copy") is Oracle
    assert registry.probe("oracle-copy").available  # the child saw it through the environment


def test_probe_that_aborts_is_reported_unavailable_not_raised(extra):
    extra("aborts-in-probe", f"{HERE}:AbortsInProbe")
    avail = registry.probe("aborts-in-probe")
    assert not avail.available
    assert avail.reason.startswith("probe crashed (killed by SIGABRT")
    assert avail.fix == "check the backend's installation"  # it imported: the backend, not the plugin


def test_probe_that_raises_or_says_no_is_reported_with_its_reason(extra):
    extra("raises-in-probe", f"{HERE}:RaisesInProbe")
    extra("unavailable", f"{HERE}:Unavailable")
    extra("missing-module", "renderers.does_not_exist:Nothing")
    extra("not-a-renderer", f"{HERE}:NotARenderer")
    assert registry.probe("raises-in-probe").reason == "probe raised RuntimeError: driver table corrupt"
    assert registry.probe("unavailable").describe() == "unavailable: no OpenCL platform found — install pocl-opencl-icd"
    assert registry.probe("missing-module").reason.startswith("import failed (ModuleNotFoundError")
    not_one = registry.probe("not-a-renderer")
    assert not_one.reason == ("not a renderer (entry point not-a-renderer = tests.harness.test_registry:NotARenderer "
                              "is object, not a harness.contract.Renderer subclass)")
    # The plugin is named as the cause, not raybench's install.
    assert not_one.fix.startswith("fix or uninstall the plugin that registers not-a-renderer") and "raybench" in not_one.fix
    assert "reinstall raybench" not in not_one.fix
    with pytest.raises(UserError, match=r"is object, not a harness.contract.Renderer subclass: fix or uninstall"):
        registry.load("not-a-renderer")
