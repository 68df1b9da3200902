"""The paper's headline claims, each beside the paper's own figures and ours, with a verdict per
machine, computed from a prepared report frame (``harness.publish.report.prepare``).

A claim row holds: the paper's words (quoted, with where they stand), the figure the paper's
own tables give for them (computed from ``paper_data``, never typed in), and per machine our
figure, a verdict and one sentence of why. Verdicts:

- ``reproduced``: our cells show what the claim says, by the rule stated in the claim's row;
- ``not reproduced``: our cells were measured and show otherwise;
- ``not testable here``: the cells the claim needs are missing on that machine, or they ran on
  other hardware than the claim is about (the paper's "GPU" rows on a CPU OpenCL device).

Choices and reasons:
- One suite per machine: a machine's figures come from its suite with the most paper-mapped ok
  cells (the paper suite, or the GPU machine's ``gpu-depth``), so a quick suite at 64x64 merged
  into the same report never mixes resolutions into a ratio. The suite is named in the figure.
- Table 2's rows are the cells ``paper_data.paper_row`` maps (the paper's method: median splits)
  at their default depth; a depth sweep stands for Table 1 only. The ideal-depth claims use the
  ``opencl-kd`` median sweep (the renderer whose numbers the paper's Table 1 is consistent with),
  else ``kd-cpu``'s.
- Depth numbering: raybench's root is depth 0; the paper does not say how it counts, so depth
  claims are judged under both readings (ours d is the paper's d + 1 if its root is depth 1).
- "Best" and "fastest" compare render times (``render_s``: one full pass of the shared
  pipeline, build excluded), because the paper's tables are render times; the traversal alone is
  in Tables 1 and 2 beside them.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import pandas as pd

from harness.publish import paper_data
from harness.publish.charts import fit_loglog
from harness.publish.tables import OK, Machine, Table, TCell, fmt, is_cpu_opencl_device

REPRODUCED, NOT_REPRODUCED, UNTESTABLE = "reproduced", "not reproduced", "not testable here"
NAIVE, KD, GPU, GPU_KD = "Naive", "KD-tree", "GPU", "GPU + KD-tree"
DRAGONS = paper_data.SCENES[1:]
#: "about 7 or 8": one depth either side still counts as about.
IDEAL_DEPTHS = range(6, 10)
#: "so similar": the paper's own large/medium ratio is 1.09; brute force predicts the triangle ratio.
SIMILAR_RATIO = 1.5


def _pct(x: float) -> str:
    return f"{100 * x:.3f} %"


def _x(x: float) -> str:
    return f"{x:,.0f}×" if x >= 100 else f"{x:.2g}×" if x < 10 else f"{x:.1f}×"


def _depth_pair(d: int) -> str:
    return f"d{d} (root = 0) / d{d + 1} (root = 1)"


@dataclass
class Verdict:
    figure: str
    verdict: str
    why: str


class MachineCells:
    """One machine's cells of its paper suite, looked up the way the paper's tables read."""

    def __init__(self, df: pd.DataFrame):
        """df : one machine's cells of one suite, with a ``paper_row`` column (``machine_cells``)."""
        self.suite = str(df["suite"].iloc[0]) if len(df) else ""
        self.ok = df[(df["status"] == OK) & df["time_ms"].notna() & df["paper_scene"].notna()]
        ocl = df[df["renderer"].astype(str).isin(["opencl", "opencl-kd"])]
        devices = [str(d) for d in dict.fromkeys(ocl["device"].dropna().astype(str)) if str(d)] \
            if "device" in ocl else []
        self.opencl_devices = devices
        self.opencl_on_gpu = bool(devices) and all(not is_cpu_opencl_device(d) for d in devices)
        self.from_sweep: set[str] = set()

    def cell(self, row: str, scene: str) -> pd.Series | None:
        """The default-depth cell standing for the paper's ``row`` on ``scene``; without one, the
        fastest depth of a median sweep (how the report's Table 2 reads a sweep), marked in
        ``self.from_sweep``."""
        mine = self.ok[(self.ok["paper_row"] == row) & (self.ok["paper_scene"] == scene)]
        hit = mine[~mine["sweep"]]
        if len(hit):
            return hit.iloc[-1]
        swept = mine[mine["sweep"] & mine["max_depth_param"].notna()]  # a depth sweep, the paper's axis
        if not len(swept):
            return None
        best = swept.loc[swept["time_ms"].idxmin()]
        self.from_sweep.add(f"{row} on {scene}: fastest swept depth d{int(best['max_depth_param'])}")
        return best

    def time(self, row: str, scene: str) -> float | None:
        c = self.cell(row, scene)
        return None if c is None else float(c["time_ms"])

    def sweep(self, scene: str) -> tuple[str, pd.DataFrame] | None:
        """(sweep name, its ok cells on ``scene`` sorted by depth) of the preferred median sweep."""
        sw = self.ok[self.ok["sweep"] & self.ok["max_depth_param"].notna() & (self.ok["paper_scene"] == scene)]
        for renderer in ("opencl-kd", "kd-cpu"):
            mine = sw[sw["renderer"] == renderer]
            if len(mine) >= 3:
                return str(mine["sweep_base"].iloc[0]), mine.sort_values("max_depth_param")
        return None

    def best_depth(self, scene: str) -> tuple[int, pd.Series] | None:
        got = self.sweep(scene)
        if got is None:
            return None
        cells = got[1]
        best = cells.loc[cells["time_ms"].idxmin()]
        return int(best["max_depth_param"]), best

    def where(self) -> str:
        """The suite, and any cell taken from a sweep for want of a default-depth one."""
        swept = f"; {', '.join(sorted(self.from_sweep))}" if self.from_sweep else ""
        return f"suite {self.suite}{swept}"


def _counters(cell: pd.Series | None) -> str:
    if cell is None:
        return ""
    parts = []
    for col, label in (("tris_per_ray", "triangles"), ("nodes_per_ray", "nodes")):
        v = cell.get(col)
        if v is not None and pd.notna(v):
            parts.append(f"{fmt(float(v))} {label}")
    return " and ".join(parts) + " per primary ray" if parts else ""


def _gpu_caveat(m: MachineCells) -> str | None:
    """Why a GPU claim is not testable on this machine, or None when its OpenCL rows ran on a GPU."""
    if m.opencl_on_gpu:
        return None
    if not m.opencl_devices:
        return "no opencl cell ran on this machine"
    return (f"the opencl rows ran on {', '.join(m.opencl_devices)}, a CPU OpenCL device (PoCL), "
            "not on a GPU")


# --------------------------------------------------------------------------- the claims


def _paper_drop() -> str:
    parts = []
    for s in paper_data.SCENES:
        naive, best = paper_data.TABLE2_MS[NAIVE].get(s), paper_data.TABLE2_MS[GPU_KD].get(s)
        if naive and best:
            parts.append(f"{s} {_pct(1 - best / naive)}")
    return "naive → GPU + KD-tree: " + ", ".join(parts)


def _ours_drop(m: MachineCells) -> Verdict:
    drops = []
    for s in paper_data.SCENES:
        naive, best = m.time(NAIVE, s), m.time(GPU_KD, s)
        if naive and best:
            drops.append((1 - best / naive, s))
    if not drops:
        return Verdict("–", UNTESTABLE, f"no scene has both a naive and a GPU + KD-tree cell ({m.where()})")
    top, scene = max(drops)
    fig = "naive → opencl-kd: " + ", ".join(f"{s} {_pct(d)}" for d, s in drops) + f" ({m.where()})"
    caveat = _gpu_caveat(m)
    counts = _counters(m.cell(GPU_KD, scene))
    work = f" the KD-tree tests {counts} where naive tests all of them" if counts else ""
    if caveat:
        return Verdict(fig, UNTESTABLE, f"{caveat}; the drop measured is a KD-tree's on a CPU device;{work}")
    ok = top >= 0.999
    return Verdict(fig, REPRODUCED if ok else NOT_REPRODUCED,
                   f"largest drop {_pct(top)} on {scene} ({'≥' if ok else '<'} 99.9 %);{work}")


def _paper_best_depth() -> str:
    return ", ".join(f"{s} d{min(paper_data.TABLE1_MS, key=lambda d: paper_data.TABLE1_MS[d][s])}"
                     for s in paper_data.TABLE1_SCENES) + " (numbering not defined)"


def _ours_ideal_depth(m: MachineCells) -> Verdict:
    found = {s: m.best_depth(s) for s in paper_data.TABLE1_SCENES if s != "Cornell Box"}
    found = {s: v for s, v in found.items() if v is not None}
    if not found:
        return Verdict("–", UNTESTABLE, f"no median depth sweep on a dragon ({m.where()})")
    name = m.sweep(next(iter(found)))[0]
    fig = ", ".join(f"{s} {_depth_pair(d)}" for s, (d, _) in found.items()) + f" ({name}, {m.where()})"
    about = [s for s, (d, _) in found.items() if d in IDEAL_DEPTHS or d + 1 in IDEAL_DEPTHS]
    ok = len(about) == len(found)
    s0, (d0, best) = max(found.items(), key=lambda kv: paper_data.SCENE_TRIANGLES[kv[0]])
    at8 = m.sweep(s0)[1]
    at8 = at8[at8["max_depth_param"] == 8]
    why = f"rule: fastest depth within 7–8 ± 1 in either numbering. {s0} at d{d0}: {_counters(best) or 'no counters'}"
    if len(at8) and d0 != 8:
        why += f"; at d8: {_counters(at8.iloc[0]) or 'no counters'}, {fmt(float(at8.iloc[0]['time_ms']))} ms " \
               f"against {fmt(float(best['time_ms']))} ms"
    return Verdict(fig, REPRODUCED if ok else NOT_REPRODUCED, why)


def _ours_depth_grows(m: MachineCells) -> Verdict:
    found = [(paper_data.SCENE_TRIANGLES[s] if s != "Cornell Box" else 0, s, m.best_depth(s))
             for s in paper_data.TABLE1_SCENES]
    found = [(n, s, v[0]) for n, s, v in found if v is not None]
    if len(found) < 2 or found[0][1] != "Cornell Box":
        return Verdict("–", UNTESTABLE, f"the depth sweep lacks the Cornell box or a dragon ({m.where()})")
    fig = " < ".join(f"{s} d{d}" for _, s, d in found) + f" ({m.where()})"
    depths = [d for _, _, d in found]
    ok = depths[0] < min(depths[1:]) and all(a <= b for a, b in zip(depths[1:], depths[2:]))
    return Verdict(fig, REPRODUCED if ok else NOT_REPRODUCED,
                   "rule: the Cornell box's fastest depth below every dragon's, and the dragons' non-decreasing "
                   "with triangle count" + ("" if ok else f"; measured {depths}"))


def _paper_speedups() -> str:
    t = paper_data.TABLE2_MS
    parts = []
    for s in paper_data.SCENES:
        if t[NAIVE].get(s):
            parts.append(f"{s}: GPU {_x(t[NAIVE][s] / t[GPU][s])}, KD-tree {_x(t[NAIVE][s] / t[KD][s])}")
    return "speed-up over naive — " + "; ".join(parts)


def _ours_speedups(m: MachineCells) -> Verdict:
    parts, wins = [], []
    for s in paper_data.SCENES:
        naive, gpu, kd = m.time(NAIVE, s), m.time(GPU, s), m.time(KD, s)
        if naive and gpu and kd:
            parts.append(f"{s}: opencl {_x(naive / gpu)}, kd-cpu {_x(naive / kd)}")
            wins.append((s, naive / gpu > naive / kd))
    if not parts:
        return Verdict("–", UNTESTABLE, f"no scene has naive, opencl and kd-cpu cells ({m.where()})")
    fig = "; ".join(parts) + f" ({m.where()})"
    caveat = _gpu_caveat(m)
    dragon = next((s for s, _ in wins if s != "Cornell Box"), wins[0][0])
    counts = _counters(m.cell(KD, dragon))
    why = (f"on {dragon} the KD-tree tests {counts}, brute force all of them" if counts else "")
    if caveat:
        return Verdict(fig, UNTESTABLE, f"{caveat}" + (f"; {why}" if why else ""))
    dragon_wins = [w for s, w in wins if s != "Cornell Box"] or [w for _, w in wins]
    ok = all(dragon_wins)
    return Verdict(fig, REPRODUCED if ok else NOT_REPRODUCED,
                   "rule: the GPU's speed-up above the KD-tree's on every dragon measured" + (f"; {why}" if why else ""))


def _paper_best_overall() -> str:
    t = paper_data.TABLE2_MS
    return ", ".join(f"{s} {min((r for r in t if t[r].get(s)), key=lambda r: t[r][s])}" for s in paper_data.SCENES)


def _ours_best_overall(m: MachineCells) -> Verdict:
    rows = (NAIVE, KD, GPU, GPU_KD)
    winners = []
    for s in paper_data.SCENES:
        times = {r: m.time(r, s) for r in rows}
        times = {r: t for r, t in times.items() if t}
        if len(times) >= 2:
            winners.append((s, min(times, key=times.get), len(times)))
    if not winners:
        return Verdict("–", UNTESTABLE, f"no scene has two of the paper's renderers ({m.where()})")
    fig = ", ".join(f"{s} {w}" + (f" (of {n})" if n < 4 else "") for s, w, n in winners) + f" ({m.where()})"
    caveat = _gpu_caveat(m)
    if caveat:
        return Verdict(fig, UNTESTABLE, caveat)
    dragons = [w for s, w, _ in winners if s != "Cornell Box"]
    ok = bool(dragons) and all(w == GPU_KD for w in dragons)
    lost = [f"{s} ({w})" for s, w, _ in winners if w != GPU_KD]
    return Verdict(fig, REPRODUCED if ok else NOT_REPRODUCED,
                   "rule: GPU + KD-tree fastest on every dragon measured"
                   + (f"; not fastest on {', '.join(lost)}" if lost else ""))


def _paper_similar() -> str:
    g = paper_data.TABLE2_MS[GPU]
    tri = paper_data.SCENE_TRIANGLES
    return (f"GPU: Medium {fmt(g['Medium Dragon'])} ms, Large {fmt(g['Large Dragon'])} ms "
            f"({g['Large Dragon'] / g['Medium Dragon']:.2f}× for {tri['Large Dragon'] / tri['Medium Dragon']:.1f}× "
            "the triangles, as mapped)")


def _ours_similar(m: MachineCells) -> Verdict:
    med, large = m.cell(GPU, "Medium Dragon"), m.cell(GPU, "Large Dragon")
    if med is None or large is None:
        return Verdict("–", UNTESTABLE, f"brute-force opencl did not run on both the medium and the large dragon "
                       f"({m.where()})")
    ratio = float(large["time_ms"]) / float(med["time_ms"])
    tris = float(large["triangles"]) / float(med["triangles"])
    fig = (f"opencl: Medium {fmt(float(med['time_ms']))} ms, Large {fmt(float(large['time_ms']))} ms "
           f"({ratio:.2f}× for {tris:.1f}× the triangles; {m.where()})")
    src = str(large.get("scene_source") or "")
    stand_in = " (the large dragon is a stand-in of the same triangle count; brute force's work depends on the count, " \
               "not the shape)" if src.startswith("fallback:") else ""
    caveat = _gpu_caveat(m)
    if caveat:
        return Verdict(fig, UNTESTABLE, caveat)
    ok = ratio <= SIMILAR_RATIO
    return Verdict(fig, REPRODUCED if ok else NOT_REPRODUCED,
                   f"rule: large/medium ≤ {SIMILAR_RATIO}; brute force tests every triangle for every ray, so its "
                   f"time should follow the triangle ratio{stand_in}")


def _slope(points: list[tuple[float, float]]) -> float | None:
    """Slope of log time against log triangles (``charts.fit_loglog``, the scaling section's fit)."""
    fit = fit_loglog([p[0] for p in points], [p[1] for p in points])
    return None if fit is None else fit.slope


def _paper_asymptotic() -> str:
    t, tri = paper_data.TABLE2_MS, paper_data.SCENE_TRIANGLES
    parts = []
    for row in (KD, NAIVE, GPU):
        s = _slope([(tri[d], t[row][d]) for d in DRAGONS if t[row].get(d)])
        if s is not None:
            parts.append(f"{row} {s:.2f}")
    return "slope of log time against log triangles over the dragons: " + ", ".join(parts)


def _ours_asymptotic(m: MachineCells) -> Verdict:
    def points(row):
        out = []
        for d in DRAGONS:
            c = m.cell(row, d)
            if c is not None and pd.notna(c.get("triangles")):
                out.append((float(c["triangles"]), float(c["time_ms"])))
        return out
    kd = _slope(points(KD))
    brute = [(row, _slope(points(row))) for row in (NAIVE, GPU)]
    brute = [(r, s) for r, s in brute if s is not None]
    if kd is None or not brute:
        return Verdict("–", UNTESTABLE, "a brute-force renderer ran on fewer than two dragons "
                       f"({m.where()})" if kd is not None else f"kd-cpu ran on fewer than two dragons ({m.where()})")
    fig = f"KD-tree {kd:.2f}, " + ", ".join(f"{r} {s:.2f}" for r, s in brute) + f" ({m.where()})"
    ok = all(kd < s for _, s in brute)
    return Verdict(fig, REPRODUCED if ok else NOT_REPRODUCED,
                   "rule: the KD-tree's slope below every brute-force renderer's (brute force is linear in the "
                   "triangles; a tree's traversal grows about logarithmically, plus the shared pipeline's fixed cost)")


@dataclass
class Claim:
    id: str
    says: str
    paper: Callable[[], str]
    ours: Callable[[MachineCells], Verdict]


CLAIMS = (
    Claim("drop", "“a staggering 99.9 % drop in render time for some of our larger models” (abstract)",
          _paper_drop, _ours_drop),
    Claim("ideal-depth", "“the ideal tree depth is about 7 or 8 for larger models” (III, after Table 1)",
          _paper_best_depth, _ours_ideal_depth),
    Claim("depth-grows", "“very small models start to suffer at lower depths than large models” (III)",
          _paper_best_depth, _ours_depth_grows),
    Claim("gpu-speedup", "“we were surprised that the GPU speedup was so much higher than that of the KD-Tree” (V)",
          _paper_speedups, _ours_speedups),
    Claim("best-overall", "“Overall, our GPU + KD-Tree raytracer performed the best” (V)",
          _paper_best_overall, _ours_best_overall),
    Claim("gpu-medium-large", "“the rendering time for the medium and large dragons with the GPU raytracer are "
          "so similar” (V)", _paper_similar, _ours_similar),
    Claim("asymptotic", "“The KD-Tree raytracer is expected to have better asymptotic performance” (V)",
          _paper_asymptotic, _ours_asymptotic),
)


def machine_cells(df: pd.DataFrame, machines: dict[str, Machine]) -> dict[str, MachineCells]:
    """Each machine's paper suite: the suite with the most ok cells of the paper's renderers
    (``paper_data.paper_row``) on the paper's scenes; machines without one have no column."""
    out = {}
    rows = pd.Series([paper_data.paper_row(str(r), p) for r, p in zip(df["renderer"], df["params_dict"])],
                     index=df.index, dtype=object)
    mapped = df.assign(paper_row=rows)[df["paper_scene"].notna() & rows.notna()]
    for key in machines:
        mine = mapped[mapped["machine_key"] == key]
        if mine.empty:
            continue
        ok_counts = mine[mine["status"] == OK].groupby("suite").size()
        if ok_counts.empty:
            continue
        suite = ok_counts.sort_values(ascending=False, kind="stable").index[0]
        out[key] = MachineCells(mine[mine["suite"] == suite])
    return out


def claims_table(df: pd.DataFrame, machines: dict[str, Machine]) -> Table | None:
    """The claims table, or None when no machine has a paper-mapped cell."""
    cells = machine_cells(df, machines)
    if not cells:
        return None
    columns = [("", "the paper says"), ("", "its own tables")]
    for key in cells:
        group = machines[key].label
        columns += [(group, "ours"), (group, "verdict"), (group, "why")]
    rows = []
    for claim in CLAIMS:
        row = [TCell(claim.says, "rowhead"), TCell(claim.paper(), "paper")]
        for m in cells.values():
            v = _judge(claim, m)
            row += [TCell(v.figure), TCell(v.verdict, "verdict " + v.verdict.replace(" ", "-")), TCell(v.why)]
        rows.append(row)
    t = Table("claims", "The paper's claims, checked", columns, rows,
              "Each claim in the paper's words; its own tables' figures (from its Tables 1 and 2); ours per "
              "machine, from that machine's stored cells, with the rule the verdict applies. Times are render "
              "times (render_s, build excluded) as the paper's are. Depths: raybench's root is depth 0; the "
              "paper does not define its numbering, so both readings are given.")
    for key, m in cells.items():
        caveat = _gpu_caveat(m)
        if caveat and m.opencl_devices:
            t.notes.append(f"{machines[key].label}: {caveat}; its “GPU” columns are CPU figures.")
    return t


def verdicts(df: pd.DataFrame, machines: dict[str, Machine]) -> dict[str, dict[str, Verdict]]:
    """{claim id: {machine key: Verdict}} (for tests and the closing summary)."""
    cells = machine_cells(df, machines)
    return {c.id: {k: _judge(c, m) for k, m in cells.items()} for c in CLAIMS}


def _judge(claim: Claim, m: MachineCells) -> Verdict:
    m.from_sweep = set()  # each claim names only the sweep cells it used itself
    return claim.ours(m)


__all__ = ["CLAIMS", "claims_table", "verdicts", "REPRODUCED", "NOT_REPRODUCED", "UNTESTABLE"]
