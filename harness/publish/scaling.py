"""The report's section "Scaling with triangle count": how traversal time per ray, build time,
bytes per triangle and rays per joule grow with the scene, per structure and machine.

    section(rows, chart_dir, order, footnotes) -> the section's dict (tables, charts, text)

Input: the report's camera-ray rows, one per (variant, scene, machine) (``paper.table2_rows`` of
``report.prepare``'s frame: a depth sweep is its fastest depth per scene), every status.

Choices and reasons:
- Traversal per phase: camera rays ``traverse_intersect_s / rays``, shadow rays
  ``traverse_occluded_s / shadow_rays``, rays already in the renderer's memory. Closest hit and
  any hit grow differently with N (an any-hit query stops at the first blocker), so each phase
  has its own fit. The end-to-end trace per ray (``charts.time_vs_triangles``) stays beside them:
  it is what a caller with numpy arrays pays, transfers included.
- Each traversal fit is per (structure, machine, clock): the device clock times the kernels
  alone, the host clock adds launch and synchronisation, so a slope through points of both
  clocks would measure the change of clock as much as the change of N. The clock names the fit
  in every table and legend. Rows stored before ``traverse_clock`` existed are host-timed (the
  only clock then).
- Bytes per triangle: ``accel_bytes / triangles`` only where the renderer reports its
  structure's size (Embree and Mitsuba do not: their figure is unknown, shown as –, never 0);
  the process's peak RSS per triangle at three points of the cell: once the scene was made or
  loaded, once the structure was built, and at the end (tracing and the render pass added).
  The scene's figure depends on whether the cell made the scene or read the store's cache
  (``scene_made``), so the table marks the cells that made it.
- Rays per joule (``rays_per_joule``) is fitted per (structure, machine, counter): NVML's GPU
  counter and RAPL's CPU packages measure different parts of the machine. Idle power is shown
  beside it, never subtracted. Cells without a readable counter show – with the stored reason
  as a footnote.
- Every fit is least squares of log10(quantity) on log10(triangles) (``charts.fit_loglog``);
  the charts' triangle axis runs from 10^3 (or the smallest scene below it) to the largest scene
  stored, so stores of the small scaling suite and of the scale suites read on one axis.
- Every log axis carries numbers: its limits are widened to a 1, 2 or 5 times a power of ten
  on both ends (``widen_to_labels``), ticks ``charts.log_axes`` labels on an axis of two decades
  or less, so an axis whose data lie inside one decade is never left without tick labels. Labels are compact (10k, 100M),
  so panels side by side do not run their triangle counts into each other.
- Colours come from ``charts.Styles`` over the report's variant order, so a renderer has the
  same colour here as in every other chart; the marker is the machine's.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from harness.publish import charts  # first: it selects matplotlib's Agg backend before pyplot loads
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib import ticker  # noqa: E402
from harness.publish.tables import OK, Footnotes, TCell, Table, fmt, numeric, slopes_table, status_cell

SMALLEST_N = 1e3  # the triangle axis starts here (or lower, where a stored scene is smaller)


def _clock_text(basis: str) -> str:
    return f"{basis} clock"


def _counter_text(basis: str) -> str:
    """'nvml:NVIDIA H100 80GB HBM3' -> 'nvml' (legends; the tables name the device)."""
    return basis.split(":", 1)[0]


@dataclass(frozen=True)
class Quantity:
    """One figure fitted against triangle count: ``column`` of the derived frame, its title and
    axis label, and the column whose values must never share a fit (the clock, the energy
    counter) with how a legend names its values."""

    column: str
    label: str
    axis: str
    basis: str | None = None
    basis_text: Callable[[str], str] = str


CAMERA = Quantity("camera_ns_per_ray", "camera rays: traversal ns per ray", "ns per ray", "clock", _clock_text)
SHADOW = Quantity("shadow_ns_per_ray", "shadow rays: traversal ns per ray", "ns per ray", "clock", _clock_text)
STRUCTURE = Quantity("accel_b_per_tri", "structure bytes per triangle", "bytes per triangle")
RSS_SCENE = Quantity("rss_scene_b_per_tri", "peak RSS per triangle: scene made or loaded", "bytes per triangle")
RSS_BUILD = Quantity("rss_build_b_per_tri", "peak RSS per triangle: structure built", "bytes per triangle")
RSS_END = Quantity("rss_end_b_per_tri", "peak RSS per triangle: end of the cell", "bytes per triangle")
ENERGY = Quantity("rays_per_joule", "rays per joule", "rays per joule", "energy_source", _counter_text)
TRAVERSE = (CAMERA, SHADOW)
MEMORY = (STRUCTURE, RSS_SCENE, RSS_BUILD, RSS_END)


# --------------------------------------------------------------------------- figures


def _positive(s: pd.Series) -> pd.Series:
    return s.where(s > 0)


def derive(rows: pd.DataFrame, order: list[str]) -> pd.DataFrame:
    """``rows`` with the section's figures as columns (NaN where unknown or the cell is not ok),
    sorted by variant order, machine and triangle count.

    Adds: camera_ns_per_ray, shadow_ns_per_ray (ns, on ``clock``), camera_mrays, shadow_mrays
    (Mrays/s), clock ('device' or 'host'), build_s, accel_b_per_tri, rss_scene_b_per_tri,
    rss_build_b_per_tri, rss_end_b_per_tri (bytes per triangle), rays_per_joule, power_w,
    idle_power_w (W), energy_source, energy_reason."""
    d = rows.copy()
    ok = d["status"] == OK
    tri = _positive(numeric(d, "triangles"))
    d["triangles"] = numeric(d, "triangles")
    clock = d["traverse_clock"] if "traverse_clock" in d else pd.Series(None, index=d.index, dtype=object)
    d["clock"] = clock.where(clock.notna(), "host").astype(str)
    for phase, rays_col, secs_col in (("camera", "rays", "traverse_intersect_s"),
                                      ("shadow", "shadow_rays", "traverse_occluded_s")):
        rays, secs = _positive(numeric(d, rays_col)), _positive(numeric(d, secs_col))
        d[f"{phase}_ns_per_ray"] = (secs / rays * 1e9).where(ok)
        d[f"{phase}_mrays"] = (rays / secs / 1e6).where(ok)
    d["build_s"] = numeric(d, "build_s").where(ok)
    for col, src in (("accel_b_per_tri", "accel_bytes"), ("rss_scene_b_per_tri", "peak_rss_scene_bytes"),
                     ("rss_build_b_per_tri", "peak_rss_build_bytes"), ("rss_end_b_per_tri", "peak_rss_bytes")):
        d[col] = (numeric(d, src) / tri).where(ok)
    for col in ("rays_per_joule", "power_w", "idle_power_w"):
        d[col] = numeric(d, col).where(ok)
    for col in ("energy_source", "energy_reason", "scene_made"):
        if col not in d:
            d[col] = None
    d["energy_source"] = d["energy_source"].where(d["energy_source"].notna(), "")
    rank = {v: i for i, v in enumerate(order)}
    d["_rank"] = d["variant"].map(lambda v: rank.get(v, len(rank)))
    return d.sort_values(["_rank", "machine_label", "triangles"], kind="stable").drop(columns="_rank")


def fits(d: pd.DataFrame, q: Quantity) -> list[dict]:
    """Least-squares log-log fits of ``q`` against triangles, one per (variant, machine[, basis])
    with two or more distinct triangle counts: dicts with renderer, machine, basis, slope,
    intercept, points, n_min, n_max (``tables.slopes_table``'s keys and more)."""
    data = d[d[q.column].notna() & (d[q.column] > 0) & (d["triangles"] > 0)]
    keys = ["variant", "machine_label"] + ([q.basis] if q.basis else [])
    out = []
    for key, grp in data.groupby(keys, sort=False):
        fit = charts.fit_loglog(grp["triangles"], grp[q.column])
        if fit is not None:
            out.append({"quantity": q.label, "renderer": key[0], "machine": key[1],
                        "basis": key[2] if q.basis else "", "slope": fit.slope, "intercept": fit.intercept,
                        "points": fit.n_points, "n_min": fit.n_min, "n_max": fit.n_max})
    return out


def slope_text(slope: float) -> str:
    """'0.53'; a slope that rounds to zero reads '0.00', never '-0.00'."""
    text = f"{slope:.2f}"
    return "0.00" if text == "-0.00" else text


# --------------------------------------------------------------------------- axes


def nice_down(v: float) -> float:
    """The largest 1, 2 or 5 times a power of ten at or below ``v`` (> 0)."""
    e = math.floor(math.log10(v))
    return max(m * 10.0 ** e for m in (1, 2, 5) if m * 10.0 ** e <= v * (1 + 1e-12))


def nice_up(v: float) -> float:
    """The smallest 1, 2 or 5 times a power of ten at or above ``v`` (> 0)."""
    e = math.floor(math.log10(v))
    return min(m * 10.0 ** k for k in (e, e + 1) for m in (1, 2, 5) if m * 10.0 ** k >= v * (1 - 1e-12))


def widen_to_labels(ax, which: str, lo: float, hi: float, margin: float = 1.15) -> None:
    """Log axis limits from ``lo`` to ``hi`` (data, > 0) widened by ``margin`` to a 1, 2 or 5
    times a power of ten on both ends: ``charts.log_axes`` labels every power of ten, and 2 and 5
    too on an axis of two decades or less, so such an axis carries a number at both ends and a
    wider one a power of ten in every decade."""
    lims = (nice_down(lo / margin), nice_up(hi * margin))
    (ax.set_xlim if which == "x" else ax.set_ylim)(*lims)


def compact(value: float, _pos=None) -> str:
    """Tick labels short enough for panels side by side: 500, 2k, 10M, 1G (powers of 1000)."""
    if value <= 0:
        return ""
    for div, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if value >= div:
            return f"{value / div:g}{suffix}"
    return f"{value:g}"


class _CompactMinor(ticker.Formatter):
    """Minor log ticks labelled at 2 and 5 when the axis spans under two decades (as
    ``charts.log_axes``), in ``compact`` form."""

    def __call__(self, value, pos=None):
        lo, hi = sorted(abs(v) for v in self.axis.get_view_interval())
        if value <= 0 or lo <= 0 or hi / lo > 100:
            return ""
        mantissa = round(value / 10 ** math.floor(math.log10(value) + 1e-9), 6)
        return compact(value) if mantissa in (2.0, 5.0) else ""


def compact_log_axes(ax, *axes: str) -> None:
    """``charts.log_axes`` with ``compact`` tick labels."""
    charts.log_axes(ax, *axes)
    for which in axes:
        axis = ax.xaxis if which == "x" else ax.yaxis
        axis.set_major_formatter(ticker.FuncFormatter(compact))
        axis.set_minor_formatter(_CompactMinor())


def _x_range(d: pd.DataFrame) -> tuple[float, float]:
    n = d.loc[d["triangles"] > 0, "triangles"]
    return min(SMALLEST_N, float(n.min())), float(n.max())


# --------------------------------------------------------------------------- charts

_BASIS_STYLES = ["-", "--", ":", "-."]


def _panel(ax, d: pd.DataFrame, q: Quantity, styles: charts.Styles, machines: list[str], xr, legend: bool):
    """One log-log panel of ``q``: points per (variant, machine), a fitted line per fit, the
    basis (clock, counter) as line style; returns the legend handles {label: handle}."""
    data = d[d[q.column].notna() & (d[q.column] > 0) & (d["triangles"] > 0)]
    several = len(machines) > 1
    # Sorted, so a basis keeps its line style in every panel: 'device' solid, 'host' dashed.
    bases = (sorted(set(data[q.basis].astype(str)) - {""}) or [""]) if q.basis else [""]
    by_key = {(f["renderer"], f["machine"], f["basis"]): f for f in fits(d, q)}
    handles: dict[str, object] = {}
    keys = ["variant", "machine_label"] + ([q.basis] if q.basis else [])
    for key, grp in data.groupby(keys, sort=False):
        variant, machine = key[0], key[1]
        basis = key[2] if q.basis else ""
        colour = styles.colour.get(variant, "#333333")
        marker = styles.marker(machines.index(machine))
        line = _BASIS_STYLES[bases.index(basis) % len(_BASIS_STYLES)] if basis in bases else "-"
        label = charts.variant_tag(variant, machine, several) + (f" · {q.basis_text(basis)}" if basis else "")
        fit = by_key.get((variant, machine, basis))
        if fit is not None:
            xs = np.logspace(math.log10(fit["n_min"]), math.log10(fit["n_max"]), 20)
            ax.plot(xs, 10 ** (fit["slope"] * np.log10(xs) + fit["intercept"]), color=colour,
                    linestyle=line, linewidth=1.2)
            if legend:
                label += f" · slope {slope_text(fit['slope'])}"
        handles[label] = ax.scatter(grp["triangles"], grp[q.column], color=colour, marker=marker, s=30,
                                    label=label)
    compact_log_axes(ax, "x", "y")
    widen_to_labels(ax, "x", *xr, margin=1.3)
    if data.empty:
        ax.set_ylim(1, 10)
        ax.text(0.5, 0.5, "not stored for any cell", transform=ax.transAxes, ha="center", color="#555555")
    else:
        widen_to_labels(ax, "y", float(data[q.column].min()), float(data[q.column].max()))
    ax.set_xlabel("triangles (log scale)")
    ax.set_ylabel(f"{q.axis} (log scale)")
    ax.set_title(q.label, fontsize=11)
    return handles


def _chart(d: pd.DataFrame, out_dir: Path, order: list[str], name: str, title: str, caption: str,
           quantities: tuple[Quantity, ...], ncols: int, legend: str, missing: str) -> charts.Chart:
    """A figure of one panel per quantity; ``legend`` "panel" (each its own, slopes in it) or
    "shared" (one for all, slopes in the tables)."""
    chart = charts.Chart(name, title, caption)
    if not any((d[q.column] > 0).any() for q in quantities):
        chart.note = f"Skipped: {missing}"
        return chart
    styles = charts.Styles(order)
    machines = list(dict.fromkeys(d["machine_label"]))
    xr = _x_range(d)
    nrows = math.ceil(len(quantities) / ncols)
    width = 12.0 if ncols == 1 else 14.0
    fig, axes = plt.subplots(nrows, ncols, figsize=(width, 4.6 * nrows + 0.4), squeeze=False)
    shared: dict[str, object] = {}
    for ax, q in zip(axes.flat, quantities):
        handles = _panel(ax, d, q, styles, machines, xr, legend == "panel")
        if legend == "panel" and handles:
            ax.legend(list(handles.values()), list(handles.keys()), loc="center left", bbox_to_anchor=(1.02, 0.5))
        for label, h in handles.items():
            shared.setdefault(label, h)
    height = 4.6 * nrows + 0.4
    if legend == "shared" and shared:
        fig.legend(list(shared.values()), list(shared.keys()), loc="center left", bbox_to_anchor=(0.80, 0.5))
    fig.suptitle(title, fontsize=13, y=1 - 0.1 / height)
    right = 0.62 if legend == "panel" else 0.78
    fig.subplots_adjust(left=0.08, right=right, top=1 - 0.7 / height, bottom=0.6 / height, hspace=0.45,
                        wspace=0.3)
    chart.files = charts.save_figure(fig, out_dir, name)
    return chart


def traverse_chart(d: pd.DataFrame, out_dir: Path, order: list[str]) -> charts.Chart:
    return _chart(d, out_dir, order, "scaling_traverse", "Traversal time per ray against triangle count",
                  "Camera rays: traverse_intersect_s / rays; shadow rays: traverse_occluded_s / shadow_rays, "
                  "rays already in the renderer's memory, on the clock named in the legend (solid and dashed: "
                  "one line style per clock; device and host points never share a fit). Slope ≈ 0: the time "
                  "per ray hardly grows with N (a tree's logarithm); ≈ 1: linear in N.",
                  TRAVERSE, 1, "panel", "no ok cell has traverse_intersect_s or traverse_occluded_s.")


def memory_chart(d: pd.DataFrame, out_dir: Path, order: list[str]) -> charts.Chart:
    return _chart(d, out_dir, order, "scaling_memory", "Bytes per triangle against triangle count",
                  "Structure: accel_bytes / triangles, where the renderer reports it (Embree and Mitsuba do "
                  "not). Peak RSS: the cell process's high-water mark over triangles, once the scene was made "
                  "or loaded, once the structure was built, and at the end of the cell. Slopes are in the "
                  "memory slopes table: ≈ 0 is a constant cost per triangle, below 0 a fixed cost amortised.",
                  MEMORY, 2, "shared", "no ok cell stores accel_bytes or peak RSS.")


def energy_chart(d: pd.DataFrame, out_dir: Path, order: list[str]) -> charts.Chart:
    reasons = [str(r) for r in dict.fromkeys(d["energy_reason"].dropna()) if str(r).strip()]
    why = ""
    if reasons:
        more = f" (and {len(reasons) - 1} other reasons)" if len(reasons) > 1 else ""
        why = f" Where no counter was readable: {reasons[0]}{more}."
    return _chart(d, out_dir, order, "scaling_energy", "Rays per joule against triangle count",
                   "rays_per_joule: the trace's rays (camera + shadow) over the joules of one trace, from the "
                   "counter named in the legend (nvml: the GPU alone; rapl: the CPU packages), idle power not "
                   "subtracted (it is beside it in the scale table)." + why,
                   (ENERGY,), 1, "panel", "no ok cell has a readable energy counter." + why)


# --------------------------------------------------------------------------- tables


def scale_table(d: pd.DataFrame, machines: list[str], notes: Footnotes) -> Table:
    """One row per machine, scene size and structure with the section's figures."""
    several = len(machines) > 1
    cols = ([("", "machine")] if several else []) + [
        ("", "scene"), ("", "triangles"), ("", "structure"), ("build", "s"),
        ("bytes per triangle", "structure"), ("bytes per triangle", "peak RSS: scene"),
        ("bytes per triangle", "peak RSS: build"), ("bytes per triangle", "peak RSS: end"),
        ("traversal Mrays/s", "camera"), ("traversal Mrays/s", "shadow"), ("traversal Mrays/s", "clock"),
        ("energy", "rays/J"), ("energy", "W"), ("energy", "idle W"), ("energy", "counter")]
    rows = []
    # Scenes by size (a scene's largest count: an unavailable cell stores the requested one), and
    # within a scene the variant order ``derive`` sorted by.
    d = d.assign(_size=d.groupby("scene")["triangles"].transform("max")).sort_values(
        ["_size", "scene"], kind="stable")
    for machine in machines:
        for _, r in d[d["machine_label"] == machine].iterrows():
            head = ([TCell(machine, "rowhead")] if several else []) + [
                TCell(str(r["scene"]), "rowhead"), TCell(fmt(r["triangles"]), "num"), TCell(str(r["variant"]), "rowhead")]
            if r["status"] != OK:
                rows.append(head + [status_cell(r, notes)] + [TCell("", "status-blank")] * (len(cols) - len(head) - 1))
                continue
            flag = r.get("scene_made")  # True, False, or NA in rows stored before it
            made = " (made)" if isinstance(flag, (bool, np.bool_)) and flag else ""
            rpj = TCell(fmt(r["rays_per_joule"]), "num")
            reason = str(r.get("energy_reason") or "").strip()
            if pd.isna(r["rays_per_joule"]) and reason:
                rpj.title, rpj.footnote = reason, notes.add(f"energy not measured: {reason}")
            rows.append(head + [
                TCell(fmt(r["build_s"]), "num"), TCell(fmt(r["accel_b_per_tri"]), "num"),
                TCell(fmt(r["rss_scene_b_per_tri"]) + (made if pd.notna(r["rss_scene_b_per_tri"]) else ""), "num"),
                TCell(fmt(r["rss_build_b_per_tri"]), "num"), TCell(fmt(r["rss_end_b_per_tri"]), "num"),
                TCell(fmt(r["camera_mrays"]), "num"), TCell(fmt(r["shadow_mrays"]), "num"),
                TCell(r["clock"] if pd.notna(r["camera_mrays"]) or pd.notna(r["shadow_mrays"]) else "–"),
                rpj, TCell(fmt(r["power_w"]), "num"), TCell(fmt(r["idle_power_w"]), "num"),
                TCell(str(r["energy_source"]) or "–")])
    return Table("scale", "Scale table: per scene size and structure", cols, rows,
                 "build s: build_s. Bytes per triangle: the structure's bytes (accel_bytes; – where the renderer "
                 "does not report them, e.g. Embree, Mitsuba) and the cell process's peak RSS once the scene was "
                 "made or loaded ((made): this cell generated the scene, whose peak holds the generation; the "
                 "others read the store's scene cache), once the structure was built, and at the end. Traversal "
                 "Mrays/s: camera rays / traverse_intersect_s and shadow rays / traverse_occluded_s, on the "
                 "clock named beside them (device: the kernels alone; host: wall time of the calls). Energy: "
                 "rays per joule of one trace, the counter's mean power over the traces (W) and over half a "
                 "second of sleep just before (idle W, not subtracted), from the counter named; – where no "
                 "counter was readable (footnote: why).")


def fits_table(all_fits: list[dict], tid: str, title: str, caption: str, basis: str | None) -> Table:
    """Fits of several quantities: quantity, structure, machine, [clock or counter], slope,
    points and triangle range."""
    cols = [("", "quantity"), ("", "structure"), ("", "machine")] + ([("", basis)] if basis else []) + [
        ("", "slope"), ("", "points"), ("", "triangles")]
    rows = [[TCell(f["quantity"], "rowhead"), TCell(f["renderer"], "rowhead"), TCell(f["machine"])]
            + ([TCell(f["basis"] or "–")] if basis else [])
            + [TCell(slope_text(f["slope"]), "num"), TCell(str(f["points"]), "num"),
               TCell(f"{fmt(f['n_min'])} – {fmt(f['n_max'])}", "num")] for f in all_fits]
    return Table(tid, title, cols, rows, caption)


# --------------------------------------------------------------------------- the section


def section(rows: pd.DataFrame, chart_dir: Path, order: list[str], notes: Footnotes) -> dict:
    """The scaling section: the scale table, slopes tables per quantity and the charts."""
    ok_rows = rows[rows["status"] == OK]
    c_time, time_fits = charts.time_vs_triangles(ok_rows, chart_dir, order)
    c_build, build_fits = charts.build_vs_triangles(ok_rows, chart_dir, order)
    d = derive(rows, order)
    machines = list(dict.fromkeys(d["machine_label"]))
    sizes = d.loc[d["status"] == OK, "triangles"]
    tables: list[Table] = []
    text = ""
    if sizes.nunique() >= 2:
        tables.append(scale_table(d, machines, notes))
        text = (f"Scenes stored from {fmt(sizes.min())} to {fmt(sizes.max())} triangles. Each slope is the "
                "least-squares fit of log10(quantity) on log10(triangles) over one structure's ok cells on "
                "one machine (and one clock, or one energy counter): y ∝ N^slope.")
    trav = [f for q in TRAVERSE for f in fits(d, q)]
    mem = [f for q in MEMORY for f in fits(d, q)]
    energy = fits(d, ENERGY)
    if trav:
        tables.append(fits_table(trav, "slopes-traverse", "Fitted slopes: traversal time per ray against N",
                                 "log10(ns per ray) = slope · log10(triangles) + c per structure, machine and "
                                 "clock (device and host points never share a fit).", "clock"))
    if time_fits:
        tables.append(slopes_table(time_fits, "slopes-trace", "Fitted slopes: trace time per ray against N",
                                   "log10(µs per ray) = slope · log10(triangles) + c, least squares per renderer; "
                                   "end to end (numpy rays in, results out; host clock)."))
    if build_fits:
        tables.append(slopes_table(build_fits, "slopes-build", "Fitted slopes: build time against N",
                                   "log10(build ms) = slope · log10(triangles) + c, least squares per renderer."))
    if mem:
        tables.append(fits_table(mem, "slopes-memory", "Fitted slopes: bytes per triangle against N",
                                 "log10(bytes per triangle) = slope · log10(triangles) + c: ≈ 0 is a constant cost "
                                 "per triangle, below 0 a fixed cost spread over more triangles.", None))
    if energy:
        tables.append(fits_table(energy, "slopes-energy", "Fitted slopes: rays per joule against N",
                                 "log10(rays per joule) = slope · log10(triangles) + c per structure, machine and "
                                 "energy counter.", "counter"))
    return {"id": "scaling", "title": "Scaling with triangle count", "text": text, "tables": tables,
            "charts": [traverse_chart(d, chart_dir, order), c_time, c_build, memory_chart(d, chart_dir, order),
                       energy_chart(d, chart_dir, order)]}
