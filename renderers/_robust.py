"""``RobustMode``: the shared wiring of a renderer with a ``robust: bool`` parameter.

A renderer whose robust mode is watertight (naive, kd-cpu, opencl, opencl-kd) declares it
through ``capabilities_for`` and has the conformance suite run both variants, so the
watertightness checks run on the robust one and the fast one is still checked on everything else.
"""
from __future__ import annotations

import dataclasses

from harness.contract import Capabilities


class RobustMode:
    """Mixin (before ``Renderer`` in the bases): ``robust=True`` adds ``robust_watertight``."""

    CONFORMANCE_VARIANTS = [{}, {"robust": True}]

    @classmethod
    def capabilities_for(cls, params) -> Capabilities:
        caps = super().capabilities_for(params)  # the next base's word (e.g. an OpenCL device choice)
        if params.get("robust"):
            return dataclasses.replace(caps, robust_watertight=True)
        return caps
