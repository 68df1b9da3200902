"""Test-only renderer for the regression gate: kd-cpu, made slower or wrong on purpose.

``harness.registry.register_extra("busy", "tests.harness.gate_plugins:Busy")`` makes it visible
to the runner and its cell processes. Parameters:

- ``work`` (float ≥ 1, default 1.0): every intersect/occluded call traces its rays, then traces
  a fraction ``work - 1`` of them again, evenly spread over the batch: ``work = 1.5`` repeats
  half the traversal work, a 1.5x slowdown of the timed calls that the paired timing gate
  must catch.
- ``drop`` (int ≥ -1, default -1): the triangle made degenerate before the build (-1: none), a
  wrong result the deterministic gate must catch.
"""
from dataclasses import replace

import numpy as np

from harness import registry
from harness.contract import Capabilities, Param, Renderer


class Busy(Renderer):
    """kd-cpu with ``work`` times its traversal work, optionally without one triangle."""

    name = "busy"
    capabilities = Capabilities(counters=True, device="cpu")
    PARAMS = {"work": Param(float, 1.0, "traversal work factor (extra rays re-traced)", minimum=1.0),
              "drop": Param(int, -1, "triangle made degenerate before the build (-1: none)", minimum=-1)}

    def build(self, scene):
        drop = self.params["drop"]
        if 0 <= drop < scene.n_triangles:
            faces = np.array(scene.faces)
            faces[drop] = faces[drop][0]  # all three corners on one vertex: no area, never hit
            scene = replace(scene, faces=faces)
        self.inner = registry.create("kd-cpu", {})
        self._extra = {}
        return self.inner.build(scene)

    def _again(self, rays, call):
        k = int(round((self.params["work"] - 1.0) * len(rays)))
        if k <= 0:
            return
        key = id(rays)
        if key not in self._extra or self._extra[key][0] is not rays:
            # Evenly spread over the batch: the first k camera rays are the image's top rows,
            # often all sky, and re-tracing them cost far less than k / n of the work.
            pick = np.arange(k, dtype=np.int64) * len(rays) // k
            self._extra[key] = (rays, rays.subset(pick))  # made once: only tracing repeats
        call(self._extra[key][1])

    def intersect(self, rays, counters=False):
        out = self.inner.intersect(rays, counters)
        self._again(rays, self.inner.intersect)
        return out

    def occluded(self, rays):
        out = self.inner.occluded(rays)
        self._again(rays, self.inner.occluded)
        return out

    def close(self):
        self.inner.close()
