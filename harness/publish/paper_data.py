"""The paper's published numbers (Timour & Ghavamian, "GPU Raytracing with KD-trees", DH2323),
transcribed from /work/shared/paper, and the mapping from raybench scenes to the paper's scenes.

Choices and reasons:
- Numbers are copied digit for digit from Table 1 ("KD cutoff results") and Table 2 ("Render
  time results"), in milliseconds. The paper's "—" (naive renderer not run on the two largest
  dragons) is ``None``, never a guess.
- The paper's machine was "a low/mid-tier laptop using an Intel i5 CPU and Intel Integrated
  Graphics (with a total of 24 compute units)". It does not state the image resolution of the
  timings; its Figure 2 is a 500x500 rendering of the dragon. Reports print both facts.
- The paper does not say which renderer produced Table 1. Its numbers are consistent with the
  "GPU + KD-tree" row of Table 2, not the "KD-tree" (CPU) row: Cornell Box 42-72 ms vs 68 ms (CPU
  KD-tree: 9728), Tiny Dragon best 143 ms vs 152 ms, Medium Dragon 2208-2245 ms at depth 7-8 vs
  2236 ms; no single depth reproduces all three of that row's cells. Reports
  therefore put the paper's Table 1 beside every renderer with a ``max_depth`` sweep (kd-cpu
  and opencl-kd) and say so, instead of pretending it is a CPU measurement.
- The paper gives no triangle counts. Its scenes are mapped to the Stanford dragon's official
  resolutions, the only dragons raybench ships: Tiny = ``dragon_vrip_res4`` (11,102 triangles),
  Small = res3 (47,794), Medium = res2 (202,520), Large = the full ``dragon_vrip`` (871,414, not
  in /work/shared/meshes). This is an assumption, stated in every report.
- A scene is mapped by name first (``cornell`` -> Cornell Box; a dragon named ``tiny``/``res4``,
  ``small``/``res3``, ``medium``/``res2``, ``large``/``full``), then, for any other dragon, by
  triangle count: the nearest of the four sizes on a log scale, within a factor of 1.5. Anything
  else has no paper counterpart and gets an empty paper column rather than a wrong one.
"""
from __future__ import annotations

import math
import re

SOURCE = ('Forrest Timour and Pooria Ghavamian, "GPU Raytracing with KD-trees", DH2323 project '
          "report, KTH (2018)")
MACHINE = ("low/mid-tier laptop, Intel i5 CPU and Intel Integrated Graphics (24 compute units); "
           "image resolution of the timings not stated (Figure 2: 500x500)")

SCENES = ("Cornell Box", "Tiny Dragon", "Small Dragon", "Medium Dragon", "Large Dragon")

#: Assumed triangle count of each dragon (see the module docstring). The paper gives no count for
#: its Cornell box either; raybench's ``cornell`` generator has 30 triangles.
SCENE_TRIANGLES = {
    "Tiny Dragon": 11_102,
    "Small Dragon": 47_794,
    "Medium Dragon": 202_520,
    "Large Dragon": 871_414,
}

#: Table 1, "KD cutoff results": render time (ms) by KD-tree max depth.
TABLE1_MS: dict[int, dict[str, float]] = {
    1: {"Cornell Box": 42.0, "Tiny Dragon": 2668.0, "Medium Dragon": 9944.0},
    2: {"Cornell Box": 49.0, "Tiny Dragon": 550.0, "Medium Dragon": 10217.0},
    3: {"Cornell Box": 59.0, "Tiny Dragon": 286.0, "Medium Dragon": 6200.0},
    4: {"Cornell Box": 64.0, "Tiny Dragon": 211.0, "Medium Dragon": 4236.0},
    5: {"Cornell Box": 64.0, "Tiny Dragon": 176.0, "Medium Dragon": 3306.0},
    6: {"Cornell Box": 68.0, "Tiny Dragon": 154.0, "Medium Dragon": 2668.0},
    7: {"Cornell Box": 62.0, "Tiny Dragon": 143.0, "Medium Dragon": 2245.0},
    8: {"Cornell Box": 66.0, "Tiny Dragon": 166.0, "Medium Dragon": 2208.0},
    9: {"Cornell Box": 64.0, "Tiny Dragon": 201.0, "Medium Dragon": 2448.0},
    10: {"Cornell Box": 65.0, "Tiny Dragon": 303.0, "Medium Dragon": 3081.0},
    11: {"Cornell Box": 66.0, "Tiny Dragon": 442.0, "Medium Dragon": 4504.0},
    12: {"Cornell Box": 70.0, "Tiny Dragon": 550.0, "Medium Dragon": 7201.0},
    13: {"Cornell Box": 72.0, "Tiny Dragon": 647.0, "Medium Dragon": 9253.0},
    14: {"Cornell Box": 67.0, "Tiny Dragon": 706.0, "Medium Dragon": 10706.0},
    15: {"Cornell Box": 64.0, "Tiny Dragon": 735.0, "Medium Dragon": 12923.0},
}
TABLE1_SCENES = ("Cornell Box", "Tiny Dragon", "Medium Dragon")

#: Table 2, "Render time results": render time (ms) by renderer and scene; None = not run.
TABLE2_MS: dict[str, dict[str, float | None]] = {
    "Naive": {"Cornell Box": 3979.0, "Tiny Dragon": 674659.0, "Small Dragon": 2832750.0,
              "Medium Dragon": None, "Large Dragon": None},
    "KD-tree": {"Cornell Box": 9728.0, "Tiny Dragon": 25405.0, "Small Dragon": 104268.0,
                "Medium Dragon": 371202.0, "Large Dragon": 1115250.0},
    "GPU": {"Cornell Box": 44.0, "Tiny Dragon": 2157.0, "Small Dragon": 12878.0,
            "Medium Dragon": 10411.0, "Large Dragon": 11375.0},
    "GPU + KD-tree": {"Cornell Box": 68.0, "Tiny Dragon": 152.0, "Small Dragon": 509.0,
                      "Medium Dragon": 2236.0, "Large Dragon": 10234.0},
}

#: The paper's renderer (Table 2 row) that each raybench renderer rebuilds.
RENDERER_ROWS = {"naive": "Naive", "kd-cpu": "KD-tree", "opencl": "GPU", "opencl-kd": "GPU + KD-tree"}
#: Parameters a cell must have to stand for the paper's renderer: its trees split at the spatial
#: median ("we split at the midpoints of longest dimensions"); an SAH tree is not the paper's.
RENDERER_PARAMS = {"kd-cpu": {"split": "median"}, "opencl-kd": {"split": "median"}}


def paper_row(renderer: str, params: dict) -> str | None:
    """The paper's Table 2 row a cell reproduces, or None (other renderer or other method)."""
    row = RENDERER_ROWS.get(renderer)
    need = RENDERER_PARAMS.get(renderer, {})
    if row is None or any(params.get(k, v) != v for k, v in need.items()):
        return None
    return row

_NAME_RULES = (
    (re.compile(r"cornell"), "Cornell Box"),
)
_DRAGON_RULES = (
    (re.compile(r"tiny|res4"), "Tiny Dragon"),
    (re.compile(r"small|res3"), "Small Dragon"),
    (re.compile(r"medium|res2"), "Medium Dragon"),
    (re.compile(r"large|full|res1"), "Large Dragon"),
)


def paper_scene(scene: str, triangles: float | int | None = None) -> str | None:
    """The paper scene a raybench scene stands for, or None.

    scene : the store's ``scene`` column (e.g. ``cornell``, ``dragon_res4``, ``dragon-11k``)
    triangles : the store's ``triangles`` column, used only for dragons not named by size
    """
    name = str(scene).lower()
    for rule, paper in _NAME_RULES:
        if rule.search(name):
            return paper
    if "dragon" not in name:
        return None
    for rule, paper in _DRAGON_RULES:
        if rule.search(name):
            return paper
    if triangles is None or not (triangles > 0):
        return None
    best, best_gap = None, math.inf
    for paper in SCENES[1:]:
        gap = abs(math.log(float(triangles) / SCENE_TRIANGLES[paper]))
        if gap < best_gap:
            best, best_gap = paper, gap
    return best if best_gap <= math.log(1.5) else None


def mapping_text() -> str:
    """One sentence per paper scene, for the report's notes."""
    parts = [f"{s} = {SCENE_TRIANGLES[s]:,} triangles" for s in SCENES[1:]]
    return ("Scene mapping (an assumption; the paper gives no triangle counts): scenes named "
            "'cornell…' are the Cornell Box (its triangle count is the scene's own, in each table's "
            "header); dragons are matched by name (tiny/res4, small/res3, medium/res2, large/full) or "
            "else by the nearest triangle count within 1.5x: " + "; ".join(parts) + ".")
