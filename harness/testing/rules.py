"""The conformance rules: the id every failure branch of every check raises, and the failure type.

Every failure branch raises with its own rule id, a key of ``RULES`` (``fail`` refuses any
other), so the suite's own tests can prove each branch with a broken renderer
(``harness.testing.broken``) and a new branch cannot go unproven unseen. The comparison with
the oracle is one function shared by the scene checks, so its rules (``agreement.*``) are shared.
"""
from __future__ import annotations

import numpy as np

from harness.contract import Renderer

# rule id -> what it means. Every failure branch of every check raises exactly one of these.
RULES: dict[str, str] = {
    "rays.mutated-by-intersect": "intersect() writes to the RayBatch",
    "rays.mutated-by-occluded": "occluded() writes to the RayBatch",
    "rays.mutated-by-counters": "intersect(counters=True) writes to the RayBatch",
    "build.hits-depend-on-history": "intersect() after a build depends on earlier builds",
    "build.occluded-depends-on-history": "occluded() after a build depends on earlier builds",
    "batch.hits": "intersect() depends on how the rays are split into batches",
    "batch.occluded": "occluded() depends on how the rays are split into batches",
    "order.hits": "intersect() depends on the order of the rays",
    "order.occluded": "occluded() depends on the order of the rays",
    "miss.count": "intersect() returns a different number of hits than rays",
    "miss.sentinel": "a miss is not t=inf, prim=-1, u=v=0",
    "miss.invalid-hit": "a hit has an invalid prim or t outside [tmin, tmax]",
    "miss.outward-hit": "a ray pointing away from the scene reports a hit",
    "miss.empty-batch": "an empty batch does not give empty results",
    "occluded.dtype": "occluded() does not return an (N,) bool array",
    "occluded.beyond-tmax": "intersect() reports hits beyond tmax",
    "occluded.blocks": "occluded() blocks rays that intersect() finds no hit for",
    "occluded.passes": "occluded() passes rays that intersect() finds a hit for",
    "occluded.lost-above": "raising tmax just above a hit loses the hit",
    "window.false-hit": "a [tmin, tmax] window with no surface inside reports a hit",
    "window.wrong-layer": "a [tmin, tmax] window does not find the surface inside it",
    "nan.values": "intersect() returns NaN or non-finite t/u/v for degenerate rays",
    "nan.occluded-dtype": "occluded() on degenerate rays is not bool",
    "nan.zero-direction": "a zero-length direction reports a hit or occlusion",
    "nan.counters": "intersect(counters=True) returns NaN for degenerate rays",
    "agreement.count": "intersect() returns a different number of hits than rays",
    "agreement.nan": "intersect() returns NaN or non-finite t/u/v",
    "agreement.false-miss": "misses what the oracle hits, away from any edge",
    "agreement.false-hit": "hits what the oracle misses, away from any edge",
    "agreement.t": "t differs from the oracle's on the same triangle",
    "agreement.uv": "(u, v) name a different point than the oracle's on the same triangle",
    "agreement.off-triangle": "the reported triangle does not contain the reported hit point",
    "agreement.wrong-triangle": "a different triangle than the oracle's at a different distance",
    "agreement.shadow-dtype": "occluded() on shadow rays is not an (N,) bool array",
    "agreement.shadow": "occluded() disagrees with the oracle on shadow or probe rays",
    "stairs.analytic": "vertical rays miss the analytic tread of the stairs",
    "watertight.miss": "rays at shared edges and vertices of a closed cube miss",
    "watertight.occluded": "occluded() passes rays at shared edges and vertices of a closed cube",
    "watertight.t": "rays at edges and vertices hit at the wrong distance",
    "counters.missing": "counters=True fills neither Hits.nodes nor Hits.tris",
    "counters.negative": "a counter is negative",
    "counters.zero": "a counter is 0 for a ray that hits",
    "counters.changes-hits": "counters=True changes the hits",
    "phases.hits": "fetch_hits(intersect_prepared(prepare(rays))) differs from intersect(rays)",
    "phases.occluded": "fetch_occluded(occluded_prepared(prepare(rays))) differs from occluded(rays)",
    "phases.slots": "preparing a batch in one slot changes a batch prepared in another",
    "phases.clock": "device_seconds is neither None nor a finite number of seconds >= 0",
}


class CheckFailure(AssertionError):
    """A conformance failure; ``rules`` are the ``RULES`` ids it broke, in order."""

    def __init__(self, message: str, rules: tuple[str, ...]):
        super().__init__(message)
        self.rules = rules


def renderer_name(renderer: Renderer) -> str:
    return renderer.name or type(renderer).__name__


def raise_problems(renderer: Renderer, problems: list[tuple[str, str]], suffix: str = ""):
    """Raise one CheckFailure for (rule, message) ``problems``; the message ends with the rules."""
    unknown = [r for r, _ in problems if r not in RULES]
    if unknown:
        raise KeyError(f"undeclared conformance rule {unknown[0]!r}: add it to RULES")
    rules = tuple(dict.fromkeys(r for r, _ in problems))
    text = "; ".join(m for _, m in problems).rstrip(".") + "." + suffix
    raise CheckFailure(f"{renderer_name(renderer)}: {text} [{', '.join(rules)}]", rules)


def fail(renderer: Renderer, rule: str, message: str):
    raise_problems(renderer, [(rule, message)])


def first_ray(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])
