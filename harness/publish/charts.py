"""Charts for ``raybench report``: matplotlib (Agg), each saved as PNG (for HTML and GitHub) and
SVG (for papers and zooming).

Choices and reasons:
- Every chart function takes a tidy DataFrame of *ok* cells (one row per cell, the store's
  columns plus ``variant``, ``machine_label`` and ``time_ms``) and an output folder, and returns
  a :class:`Chart` or, when its data are absent, a :class:`Chart` with ``files`` empty and a
  ``note`` saying what is missing. A report never silently loses a chart.
- Time against triangle count is per ray (trace_s / (rays + shadow_rays)), so scenes rendered at
  different ray counts are comparable, and is fitted by least squares on log10 both axes; the
  slope is printed in the legend ("naive slope 1.02"): about 1 means linear in N (the naive
  loop), well below 1 means sub-linear (trees).
- The Pareto front of speed against error is computed per scene (Mrays/s differ between scenes
  by orders of magnitude, so a front across scenes would only pick the easiest scene).
- Colours come from a fixed cycle keyed by variant so a renderer keeps its colour across charts.
- Agg is selected explicitly: reports run on headless machines and in CI.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import ticker  # noqa: E402
import pandas as pd  # noqa: E402

from harness.publish import paper_data  # noqa: E402

PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2",
            "#17becf", "#bcbd22", "#7f7f7f", "#393b79", "#637939"]
_MARKERS = ["o", "s", "^", "D", "v", "P", "X", "*", "<", ">"]

plt.rcParams.update({"font.size": 11, "axes.titlesize": 13, "axes.labelsize": 12,
                     "legend.fontsize": 9, "figure.dpi": 100, "svg.fonttype": "none",
                     "axes.grid": True, "grid.alpha": 0.3, "svg.hashsalt": "raybench"})


@dataclass
class Chart:
    """One chart: ``files`` maps "png"/"svg" to paths relative to the report folder."""

    name: str
    title: str
    caption: str = ""
    files: dict[str, str] = field(default_factory=dict)
    note: str = ""

    @property
    def ok(self) -> bool:
        return bool(self.files)


@dataclass(frozen=True)
class Fit:
    """log10(y) = slope * log10(N) + intercept, fitted by least squares."""

    slope: float
    intercept: float
    n_points: int
    n_min: float
    n_max: float


def fit_loglog(n, y) -> Fit | None:
    """Least-squares fit of log10(y) against log10(n); None with fewer than 2 distinct n.

    n, y : array-likes of positive numbers (non-positive or non-finite pairs are dropped)
    """
    n = np.asarray(n, dtype=float)
    y = np.asarray(y, dtype=float)
    keep = np.isfinite(n) & np.isfinite(y) & (n > 0) & (y > 0)
    n, y = n[keep], y[keep]
    if len(np.unique(n)) < 2:
        return None
    slope, intercept = np.polyfit(np.log10(n), np.log10(y), 1)
    return Fit(float(slope), float(intercept), int(len(n)), float(n.min()), float(n.max()))


def pareto_front(speed, error) -> np.ndarray:
    """Boolean mask of the points no other point beats (faster or equal AND lower or equal error,
    strictly better in one). speed : higher is better; error : lower is better."""
    s = np.asarray(speed, dtype=float)
    e = np.asarray(error, dtype=float)
    mask = np.zeros(len(s), dtype=bool)
    for i in range(len(s)):
        if not (np.isfinite(s[i]) and np.isfinite(e[i])):
            continue
        dominated = (s >= s[i]) & (e <= e[i]) & ((s > s[i]) | (e < e[i]))
        mask[i] = not dominated.any()
    return mask


class Styles:
    """Stable colour per variant, marker per machine/scene."""

    def __init__(self, variants):
        self.colour = {v: PALETTE[i % len(PALETTE)] for i, v in enumerate(variants)}

    @staticmethod
    def marker(i: int) -> str:
        return _MARKERS[i % len(_MARKERS)]


def _plain(value: float, _pos=None) -> str:
    """Log-axis tick labels as plain numbers ("0.4", "2,000"): easier to read than 4×10⁻¹, and
    mathtext layout was most of the time of a report."""
    if value <= 0:
        return ""
    return f"{value:,.0f}" if value >= 1000 else f"{value:g}"


class _MinorPlain(ticker.Formatter):
    """Minor log ticks labelled at 2 and 5 only when the axis spans under two decades, so a
    panel whose data sit inside one decade still has numbers on it."""

    def __call__(self, value, pos=None):
        lo, hi = sorted(abs(v) for v in self.axis.get_view_interval())
        if value <= 0 or lo <= 0 or hi / lo > 100:
            return ""
        mantissa = round(value / 10 ** math.floor(math.log10(value) + 1e-9), 6)
        return _plain(value) if mantissa in (2.0, 5.0) else ""


def log_axes(ax, *axes: str) -> None:
    for which in axes:
        axis = ax.xaxis if which == "x" else ax.yaxis
        (ax.set_xscale if which == "x" else ax.set_yscale)("log")
        axis.set_major_formatter(ticker.FuncFormatter(_plain))
        axis.set_minor_formatter(_MinorPlain())


def save_figure(fig, out_dir: Path, name: str) -> dict[str, str]:
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {}
    for ext in ("png", "svg"):
        path = out_dir / f"{name}.{ext}"
        # Layouts are fixed by _right_legend / subplots_adjust rather than bbox_inches="tight",
        # which draws every figure twice more (a third of a report's time).
        # No date and a fixed SVG id salt: regenerating a report from the same store gives the
        # same files, so committed reports only change when their data do.
        fig.savefig(path, dpi=110 if ext == "png" else None,
                    metadata={"Date": None} if ext == "svg" else None)
        files[ext] = f"{out_dir.name}/{path.name}"
    plt.close(fig)
    return files


def _right_legend(fig, ax, bottom: float = 0.12) -> None:
    """Legend outside the axes on the right, in a margin reserved for it."""
    ax.legend(loc="center left", bbox_to_anchor=(1.02, 0.5))
    fig.subplots_adjust(left=0.08, right=0.64, top=0.92, bottom=bottom)


def _machines(df: pd.DataFrame) -> list[str]:
    return list(dict.fromkeys(df["machine_label"]))


def variant_tag(variant: str, machine: str, several: bool) -> str:
    return f"{variant} @ {machine}" if several else variant


def depth_sweep(df: pd.DataFrame, out_dir: Path) -> Chart:
    """The paper's Figure 1: render time (ms) against KD-tree max depth, one line per scene
    (and renderer, machine), with the paper's Table 1 dashed in grey."""
    chart = Chart("depth_sweep", "Render time against KD-tree max depth (the paper's Figure 1)",
                  "Solid: ours (render_s). Dashed grey: the paper's Table 1, measured on "
                  + paper_data.MACHINE + ".")
    sweep = df[df["sweep"].astype(bool) & df["max_depth_param"].notna() & df["time_ms"].notna()]
    if sweep.empty:
        chart.note = "Skipped: no renderer was run with a max_depth sweep (≥ 3 depths) in these stores."
        return chart
    fig, ax = plt.subplots(figsize=(12, 5.5))
    machines = _machines(sweep)
    several = len(machines) > 1
    scenes = list(dict.fromkeys(sweep.sort_values("triangles")["scene"]))
    # Colour = scene, line style = (renderer, machine): the reader follows a scene across machines.
    styles = ["-", ":", "-.", (0, (5, 1)), (0, (3, 1, 1, 1, 1, 1))]
    combos = list(dict.fromkeys(zip(sweep["sweep_base"], sweep["machine_label"])))
    for (base, machine), grp in sweep.groupby(["sweep_base", "machine_label"], sort=False):
        style = styles[combos.index((base, machine)) % len(styles)]
        for si, scene in enumerate(scenes):
            pts = grp[grp["scene"] == scene].sort_values("max_depth_param")
            if pts.empty:
                continue
            ax.plot(pts["max_depth_param"], pts["time_ms"], marker=_MARKERS[si % len(_MARKERS)],
                    color=PALETTE[si % len(PALETTE)], linestyle=style,
                    label=f"{scene} — {variant_tag(base, machine, several)}")
    greys = ["#555555", "#888888", "#aaaaaa"]
    for gi, pscene in enumerate(paper_data.TABLE1_SCENES):
        depths = sorted(paper_data.TABLE1_MS)
        ax.plot(depths, [paper_data.TABLE1_MS[d][pscene] for d in depths], color=greys[gi],
                linestyle="--", marker=_MARKERS[gi], markersize=4, label=f"paper: {pscene}")
    log_axes(ax, "y")
    ax.set_xlabel("KD-tree max depth (raybench: root = 0; the paper does not define its numbering)")
    ax.set_ylabel("render time (ms, log scale)")
    ax.set_title(chart.title)
    _right_legend(fig, ax)
    chart.files = save_figure(fig, out_dir, chart.name)
    return chart


def time_vs_triangles(df: pd.DataFrame, out_dir: Path, variants_order: list[str]) -> tuple[Chart, list[dict]]:
    """Trace time per ray against triangle count, log-log, with a fitted slope per renderer.
    Returns the chart and the fits (renderer, machine, slope, n_points, N range)."""
    chart = Chart("time_vs_triangles", "Trace time per ray against triangle count",
                  "Least-squares fit of log10(time per ray) on log10(triangles) per renderer; "
                  "slope ≈ 1 is linear in N (naive), well below 1 is sub-linear (trees).")
    data = df[df["us_per_ray"].notna() & (df["us_per_ray"] > 0) & (df["triangles"] > 0)]
    fits: list[dict] = []
    if data.empty or data["triangles"].nunique() < 2:
        chart.note = ("Skipped: needs ok cells with trace times at two or more triangle counts "
                      f"(found {data['triangles'].nunique() if not data.empty else 0}).")
        return chart, fits
    fig, ax = plt.subplots(figsize=(12, 5.5))
    machines = _machines(data)
    several = len(machines) > 1
    styles = Styles(variants_order)
    for (variant, machine), grp in data.groupby(["variant", "machine_label"], sort=False):
        colour = styles.colour.get(variant, "#333333")
        marker = styles.marker(machines.index(machine))
        fit = fit_loglog(grp["triangles"], grp["us_per_ray"])
        label = variant_tag(variant, machine, several)
        if fit is not None:
            fits.append({"renderer": variant, "machine": machine, "slope": fit.slope,
                         "points": fit.n_points, "n_min": fit.n_min, "n_max": fit.n_max})
            label += f" slope {fit.slope:.2f}"
            xs = np.logspace(math.log10(fit.n_min), math.log10(fit.n_max), 20)
            ax.plot(xs, 10 ** (fit.slope * np.log10(xs) + fit.intercept), color=colour,
                    linestyle="-" if machines.index(machine) == 0 else ":", linewidth=1.2)
        ax.scatter(grp["triangles"], grp["us_per_ray"], color=colour, marker=marker, label=label, s=30)
    log_axes(ax, "x", "y")
    ax.set_xlabel("triangles (log scale)")
    ax.set_ylabel("trace time per ray (µs, log scale)")
    ax.set_title(chart.title)
    _right_legend(fig, ax)
    chart.files = save_figure(fig, out_dir, chart.name)
    return chart, fits


_ERROR_LABELS = {"hit_mismatch": "hit mismatch (fraction of rays)",
                 "flip_mean": "mean FLIP error against the reference"}


# Throughput axes show the structure's own speed (traversal on rays already in the renderer's
# memory); stores from before the phases were timed apart have only the end-to-end figure.
_SPEED_LABEL = {"speed_mrays": "traverse Mrays/s (log scale)", "mrays_per_s": "Mrays/s (log scale)"}


def _speed_column(df: pd.DataFrame) -> str:
    return "speed_mrays" if "speed_mrays" in df.columns else "mrays_per_s"


def speed_vs_error(df: pd.DataFrame, out_dir: Path, variants_order: list[str], error: str) -> Chart:
    """Mrays/s against an error column, one panel per scene, Pareto front highlighted."""
    speed = _speed_column(df)
    chart = Chart(f"speed_vs_{error}", f"Speed against error ({error})",
                  "Each panel is one scene; ringed points joined by the line are its Pareto front "
                  "(no other renderer is both faster and more accurate).")
    if error not in df.columns:
        chart.note = f"Skipped: the store has no {error} column."
        return chart
    data = df[df[speed].notna() & df[error].notna()]
    if data.empty:
        chart.note = f"Skipped: no ok cell has both a throughput and {error}."
        return chart
    scenes = list(dict.fromkeys(data.sort_values("triangles")["scene"]))
    ncols = 2 if len(scenes) == 4 else min(3, len(scenes))
    nrows = math.ceil(len(scenes) / ncols)
    legend_rows = math.ceil(data["variant"].nunique() * data["machine_label"].nunique() / 4)
    height = 4.0 * nrows + 0.8 + 0.3 * legend_rows
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.4 * ncols + 0.6, height), squeeze=False)
    styles = Styles(variants_order)
    machines = _machines(data)
    several = len(machines) > 1
    seen: dict[str, object] = {}
    for ax, scene in zip(axes.flat, scenes):
        pts = data[data["scene"] == scene]
        front = pareto_front(pts[speed], pts[error])
        for (_, row), on_front in zip(pts.iterrows(), front):
            tag = variant_tag(row["variant"], row["machine_label"], several)
            ax.scatter(row[error], row[speed], color=styles.colour.get(row["variant"], "#333"),
                       marker=styles.marker(machines.index(row["machine_label"])), s=45, zorder=3,
                       edgecolors="black" if on_front else "none", linewidths=1.5)
            # Legend proxies carry no front ring, whichever point of a renderer came first.
            marker = styles.marker(machines.index(row["machine_label"]))
            seen.setdefault(tag, plt.Line2D([], [], linestyle="", marker=marker, markersize=7,
                                            color=styles.colour.get(row["variant"], "#333")))
        fp = pts[front].sort_values(error)
        ax.plot(fp[error], fp[speed], color="black", linewidth=1, alpha=0.6, zorder=2)
        log_axes(ax, "y")
        ax.set_title(f"{scene} ({int(pts['triangles'].iloc[0]):,} triangles)", fontsize=11)
        ax.set_xlabel(_ERROR_LABELS.get(error, error))
        ax.set_ylabel(_SPEED_LABEL[speed])
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 3))
        # Errors are ≥ 0: never show a negative error axis, even when every point is at 0.
        xmax = float(pts[error].max())
        if xmax > 0:
            ax.set_xlim(-0.04 * xmax, 1.08 * xmax)
        else:
            ax.set_xlim(-0.05, 1.0)
            ax.text(0.5, 0.5, f"every renderer: {error} = 0", transform=ax.transAxes, ha="center",
                    color="#555555")
    for ax in list(axes.flat)[len(scenes):]:
        ax.set_visible(False)
    fig.suptitle(chart.title, fontsize=13, y=1 - 0.12 / height)
    fig.legend(list(seen.values()), list(seen.keys()), loc="lower center", ncol=min(4, len(seen)),
               bbox_to_anchor=(0.5, 0.0))
    fig.subplots_adjust(left=0.1 / ncols + 0.03, right=0.98, top=1 - 0.95 / height,
                        bottom=(0.75 + 0.3 * math.ceil(len(seen) / 4)) / height, hspace=0.5, wspace=0.35)
    chart.files = save_figure(fig, out_dir, chart.name)
    return chart


def grouped_bars(ax, data: pd.DataFrame, key: str, keys: list[str], scenes: list[str], col: str,
                 styles: Styles) -> None:
    """One group of bars per scene, one bar per value of ``data[key]`` in ``keys`` order: its
    largest ``col`` on that scene; absent and non-positive values (no bar on a log axis) are
    gaps."""
    width = 0.8 / max(1, len(keys))
    for k, name in enumerate(keys):
        grp = data[data[key] == name]
        vals = [grp.loc[grp["scene"] == s, col].max() if (grp["scene"] == s).any() else np.nan for s in scenes]
        vals = [v if pd.notna(v) and v > 0 else np.nan for v in vals]
        ax.bar(np.arange(len(scenes)) - 0.4 + width * (k + 0.5), vals, width=width,
               color=styles.colour.get(name, "#333"), edgecolor="white", label=name)


def throughput_bars(df: pd.DataFrame, out_dir: Path, variants_order: list[str]) -> Chart:
    """Grouped bars: Mrays/s per scene, one bar per renderer; one panel per machine (same y
    scale), so labels stay short and machines compare panel against panel."""
    speed = _speed_column(df)
    chart = Chart("throughput", "Throughput per scene", "Higher is better; log scale; one panel per machine.")
    data = df[df[speed].notna() & (df[speed] > 0)]
    if data.empty:
        chart.note = "Skipped: no ok cell has a throughput."
        return chart
    scenes = list(dict.fromkeys(data.sort_values("triangles")["scene"]))
    machines = _machines(data)
    variants = [v for v in variants_order if (data["variant"] == v).any()]
    styles = Styles(variants_order)
    fig_w = min(16.0, max(10.0, 0.9 * len(scenes) * max(1.0, len(variants) * 0.3) + 4))
    fig, axes = plt.subplots(len(machines), 1, figsize=(fig_w, 4.6 * len(machines) + 0.6), squeeze=False,
                             sharey=True)
    for ax, machine in zip(axes[:, 0], machines):
        mdata = data[data["machine_label"] == machine]
        grouped_bars(ax, mdata, "variant", variants, scenes, speed, styles)
        ax.set_xticks(np.arange(len(scenes)))
        ax.set_xticklabels(scenes, rotation=15, ha="right")
        log_axes(ax, "y")
        ax.set_ylabel(_SPEED_LABEL[speed])
        ax.set_title(machine if len(machines) > 1 else chart.title, fontsize=11 if len(machines) > 1 else 13)
    axes[-1, 0].set_xlabel("scene (by triangle count)")
    axes[0, 0].legend(loc="upper left", bbox_to_anchor=(1.02, 1.0))
    height = 4.6 * len(machines) + 0.6
    if len(machines) > 1:
        fig.suptitle(chart.title, fontsize=13, y=1 - 0.12 / height)
    fig.subplots_adjust(left=0.07, right=0.78, top=1 - 0.6 / height, bottom=0.9 / height, hspace=0.45)
    chart.files = save_figure(fig, out_dir, chart.name)
    return chart


def build_vs_triangles(df: pd.DataFrame, out_dir: Path, variants_order: list[str]) -> tuple[Chart, list[dict]]:
    """Build time against triangle count, log-log, with a fitted slope per renderer."""
    chart = Chart("build_vs_triangles", "Build time against triangle count",
                  "Least-squares slope on log10 axes: ≈ 1 is O(N), ≈ 1.1 is O(N log N) at these sizes.")
    data = df[df["build_s"].notna() & (df["build_s"] > 0) & (df["triangles"] > 0)]
    fits: list[dict] = []
    if data.empty or data["triangles"].nunique() < 2:
        chart.note = "Skipped: needs ok cells with build times at two or more triangle counts."
        return chart, fits
    fig, ax = plt.subplots(figsize=(12, 5.5))
    machines = _machines(data)
    several = len(machines) > 1
    styles = Styles(variants_order)
    for (variant, machine), grp in data.groupby(["variant", "machine_label"], sort=False):
        colour = styles.colour.get(variant, "#333")
        fit = fit_loglog(grp["triangles"], grp["build_s"] * 1000)
        label = variant_tag(variant, machine, several)
        if fit is not None:
            fits.append({"renderer": variant, "machine": machine, "slope": fit.slope,
                         "points": fit.n_points, "n_min": fit.n_min, "n_max": fit.n_max})
            label += f" slope {fit.slope:.2f}"
            xs = np.logspace(math.log10(fit.n_min), math.log10(fit.n_max), 20)
            ax.plot(xs, 10 ** (fit.slope * np.log10(xs) + fit.intercept), color=colour, linewidth=1.2,
                    linestyle="-" if machines.index(machine) == 0 else ":")
        ax.scatter(grp["triangles"], grp["build_s"] * 1000, color=colour,
                   marker=styles.marker(machines.index(machine)), label=label, s=30)
    log_axes(ax, "x", "y")
    ax.set_xlabel("triangles (log scale)")
    ax.set_ylabel("build time (ms, log scale)")
    ax.set_title(chart.title)
    _right_legend(fig, ax)
    chart.files = save_figure(fig, out_dir, chart.name)
    return chart, fits
