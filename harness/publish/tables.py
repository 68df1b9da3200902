"""Report tables: the cell model (``Table``, ``TCell``), number formatting, ordering of
scenes and renderers, Markdown rendering, and the per-cell tables of every report (speed,
agreement, devices, problems, fits). The paper's own tables are in ``harness.publish.paper``."""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any, Iterable

import numpy as np
import pandas as pd

OK = "ok"
NOT_OK_ORDER = ("failed", "crashed", "timeout", "lost", "unavailable", "skipped")
# The order of renderers on the page is the suite's (the order its YAML lists them in,
# ``prepare`` stores it as ``suite_rank``), then the others alphabetically: the report names no
# renderer of its own. RENDERER_ORDER stays an empty tuple for code that imported it.
RENDERER_ORDER: tuple[str, ...] = ()


@dataclass
class Machine:
    """One column group: a ``machine`` label and what its runs say about it."""

    key: str
    label: str
    cpu: str = "unknown"
    cores: str = ""
    accelerators: list[str] = field(default_factory=list)
    os: str = ""
    runs: list[dict] = field(default_factory=list)


def kv_cell(params: dict, keys: Iterable[str]) -> str:
    return ",".join(f"{k}={params[k]}" for k in keys if k in params)


@dataclass
class TCell:
    text: str = ""
    cls: str = ""
    title: str = ""
    footnote: int | None = None


@dataclass
class Table:
    """A table both templates can render: ``columns`` are (group, label); consecutive equal
    groups share one header cell; row header columns use group ""."""

    id: str
    title: str
    columns: list[tuple[str, str]]
    rows: list[list[TCell]]
    caption: str = ""
    notes: list[str] = field(default_factory=list)

    @property
    def groups(self) -> list[tuple[str, int]]:
        out: list[list] = []
        for group, _ in self.columns:
            if out and out[-1][0] == group:
                out[-1][1] += 1
            else:
                out.append([group, 1])
        return [(g, n) for g, n in out]

    @property
    def has_groups(self) -> bool:
        return any(g for g, _ in self.columns)


def fmt(x: Any, digits: int = 3) -> str:
    """Numbers for tables: thousands separators for big values, 3 significant digits otherwise."""
    if x is None or (isinstance(x, (float, np.floating)) and not np.isfinite(x)) or x is pd.NA:
        return "–"
    if isinstance(x, str):
        return x
    x = float(x)
    if x == 0:
        return "0"
    ax = abs(x)
    if ax >= 1000:
        return f"{x:,.0f}"
    if ax >= 100:
        return f"{x:.0f}"
    if ax >= 0.001:
        return f"{x:.{digits}g}"
    return f"{x:.2e}"


class Footnotes:
    """Errors of non-ok cells, numbered once per report."""

    def __init__(self):
        self.items: list[str] = []
        self._index: dict[str, int] = {}

    def add(self, text: str) -> int:
        if text not in self._index:
            self.items.append(text)
            self._index[text] = len(self.items)
        return self._index[text]


def status_cell(row: pd.Series, notes: Footnotes) -> TCell:
    err = str(row.get("error") or "").strip()
    text = f"{row['status']}: {err}" if err and not err.startswith(str(row["status"])) else (err or str(row["status"]))
    where = f"{row['renderer']} on {row['scene']} ({row['machine_key']})"
    return TCell(str(row["status"]), f"status status-{row['status']}", text, notes.add(f"{where}: {text}"))


def value_cell(row: pd.Series | None, col: str, notes: Footnotes, suffix: str = "") -> TCell:
    if row is None:  # no such cell in the stores: not in the suite, or its run was cut short
        return TCell("not in store", "missing", "no cell for this renderer and scene in the stores")
    if row["status"] != OK:
        return status_cell(row, notes)
    return TCell(fmt(row.get(col)) + suffix, "num")


def numeric(df: pd.DataFrame, col: str) -> pd.Series:
    """``df[col]`` as numbers (anything else NaN), or all NaN where the store has no such column
    (stores written before it existed)."""
    return pd.to_numeric(df[col], errors="coerce") if col in df else pd.Series(np.nan, index=df.index)


def order_scenes(df: pd.DataFrame) -> list[str]:
    first = df.drop_duplicates("scene").sort_values(["triangles", "scene"], na_position="last")
    return list(first["scene"])


def order_variants(df: pd.DataFrame) -> list[str]:
    first = df.drop_duplicates("variant")
    ranks = first["suite_rank"] if "suite_rank" in first else pd.Series([np.nan] * len(first), index=first.index)
    triples = sorted(zip(ranks, first["renderer"].astype(str), first["variant"].astype(str)),
                     key=lambda t: (renderer_rank(t[1], t[0]), natural_key(t[2])))
    return [v for *_, v in triples]


def renderer_rank(name: str, suite_rank=None) -> tuple:
    """Sort key of a renderer: its place in the suite's list (``suite_rank``), else after them."""
    ok = suite_rank is not None and not (isinstance(suite_rank, float) and np.isnan(suite_rank))
    return (float(suite_rank) if ok else float("inf"), name)


def natural_key(text: str) -> tuple:
    """'kd-cpu[max_depth=9]' sorts before 'kd-cpu[max_depth=10]'."""
    return tuple(int(part) if part.isdigit() else part for part in re.split(r"(\d+)", str(text)))


MAIN_COLUMNS = [("speed_mrays", "traverse Mrays/s"), ("mrays_per_s", "end-to-end Mrays/s"),
                ("traverse_ms", "traverse ms"), ("transfer_ms", "transfer ms"), ("pipeline_ms", "pipeline ms"),
                ("build_ms", "build ms"), ("build_compile_ms", "build compile ms"),
                ("bytes_per_tri", "B/tri"), ("nodes_per_ray", "nodes/ray"), ("tris_per_ray", "tris/ray")]


#: OpenCL device names that are CPUs (PoCL's "pthread-<cpu>", "cpu-...", or anything naming pocl).
CPU_DEVICE_MARKERS = ("pthread", "pocl", "cpu")


def is_cpu_opencl_device(name: str) -> bool:
    """Whether an OpenCL device is a CPU (PoCL): a cell's ``device`` ("pthread-Intel(R) Xeon(R)
    ...") or a run's ``opencl_devices`` entry ("Portable Computing Language: cpu-...")."""
    low = name.lower()
    return any(low.startswith(m) or f"{m}-" in low for m in CPU_DEVICE_MARKERS) or "portable computing" in low


# columns computed from traverse_s: marked "(dev)" where the device's clock timed it
DEVICE_CLOCK_COLUMNS = ("speed_mrays", "traverse_ms")
CLOCK_CAPTION = ("(dev): traverse timed by the device's own clock (OpenCL profiling events: the kernels "
                 "alone, without launch and synchronisation latency, which the store keeps in "
                 "traverse_wall_s); other traverse figures are host wall time.")


def clock_mark(row: pd.Series | None, col: str) -> str:
    """" (dev)" for a traverse-derived value the device's clock timed, else ""."""
    if row is None or col not in DEVICE_CLOCK_COLUMNS:
        return ""
    return " (dev)" if row.get("traverse_clock") == "device" else ""

AGREE_COLUMNS = [("hit_mismatch", "hit mismatch"), ("t_rel_p99", "t rel p99"), ("occ_mismatch", "occ mismatch"),
                 ("psnr", "PSNR dB"), ("flip_mean", "FLIP mean")]


def _per_cell_table(df: pd.DataFrame, machines: dict[str, Machine], notes: Footnotes, spec, tid: str,
                    title: str, caption: str) -> Table:
    scenes = order_scenes(df)
    mkeys = list(machines)
    columns = [("", "scene"), ("", "triangles"), ("", "renderer")]
    for m in mkeys:
        group = machines[m].label if len(mkeys) > 1 else ""
        columns += [(group, label) for _, label in spec]
    rows = []
    for scene in scenes:
        sdf = df[df["scene"] == scene]
        for v in order_variants(sdf):
            vdf = sdf[sdf["variant"] == v]
            tri = vdf["triangles"].dropna()
            row = [TCell(scene, "rowhead"), TCell(fmt(tri.iloc[0]) if len(tri) else "–", "num"),
                   TCell(v, "rowhead")]
            for m in mkeys:
                hit = vdf[vdf["machine_key"] == m]
                r = hit.iloc[-1] if len(hit) else None
                for i, (col, _) in enumerate(spec):
                    if r is not None and r["status"] != OK:
                        row.append(status_cell(r, notes) if i == 0 else TCell("", "status-blank"))
                    else:
                        cell = (value_cell(r, col, notes, clock_mark(r, col)) if r is not None
                                else TCell("not in store" if i == 0 else "", "missing"))
                        remark = str(r.get("notes") or "").strip() if r is not None and i == 0 else ""
                        if remark:  # e.g. why agreement columns are empty: say it, don't just blank them
                            cell.footnote = notes.add(f"{r['variant']} on {r['scene']} ({r['machine_key']}): "
                                                      f"note: {remark}")
                            cell.title = remark
                        row.append(cell)
            rows.append(row)
    return Table(tid, title, columns, rows, caption)


def devices_table(df: pd.DataFrame, machines: dict[str, Machine]) -> Table:
    """What each renderer ran on, per machine (the store's ``device`` column)."""
    mkeys = list(machines)
    rows = []
    for v in order_variants(df.drop_duplicates("renderer")):
        renderer = df.loc[df["variant"] == v, "renderer"].iloc[0]
        row = [TCell(str(renderer), "rowhead")]
        for m in mkeys:
            devs = df.loc[(df["renderer"] == renderer) & (df["machine_key"] == m), "device"].dropna().astype(str)
            devs = [d for d in dict.fromkeys(devs) if d]
            row.append(TCell(", ".join(devs) if devs else "–"))
        rows.append(row)
    return Table("devices", "Where each renderer ran",
                 [("", "renderer")] + [("", machines[m].label) for m in mkeys], rows,
                 "The store's device column: the backend or OpenCL device each renderer used.")


def main_table(df, machines, notes) -> Table:
    d = df.copy()
    for col in ("build", "trace", "transfer", "pipeline", "build_compile"):
        src = f"{col}_s"
        d[f"{col}_ms"] = pd.to_numeric(d[src], errors="coerce") * 1000 if src in d else np.nan
    return _per_cell_table(
        d, machines, notes, MAIN_COLUMNS, "main", "Speed, memory and work per ray",
        "traverse Mrays/s = (primary + shadow rays) / traverse_s: the structure's own speed, rays "
        "already in the renderer's memory (equal to end to end for renderers that trace numpy "
        "arrays); end-to-end Mrays/s divides by trace_s, numpy in and out (medians of repeats). "
        + CLOCK_CAPTION + " "
        "transfer ms: rays in and results out; pipeline ms: the shared shading pipeline's own work "
        "in one render pass. build ms: the median of the builds after the first; build compile ms: "
        "the first build's extra cost (JIT compilation). B/tri: acceleration-structure bytes per triangle. nodes/ray, tris/ray: "
        "traversal counters on primary rays (renderers that count).")


def agreement_table(df, machines, notes) -> Table:
    return _per_cell_table(
        df, machines, notes, AGREE_COLUMNS, "agreement", "Agreement with the reference",
        "hit mismatch / occ mismatch: fraction of primary / shadow rays whose hit or occlusion differs "
        "from the reference renderer's; t rel p99: 99th percentile relative hit-distance error; PSNR and "
        "FLIP mean: the image against the reference image.")


def problems_table(df: pd.DataFrame) -> Table:
    bad = df[df["status"] != OK].copy()
    bad["_rank"] = bad["status"].map(lambda s: NOT_OK_ORDER.index(s) if s in NOT_OK_ORDER else -1)
    rows = []
    for _, r in bad.sort_values(["_rank", "scene", "renderer"]).iterrows():
        err = str(r.get("error") or "").strip() or "(no error text recorded)"
        tail = str(r.get("stderr_tail") or "").strip()
        rays = str(r.get("ray_set") or "primary")
        variant = str(r["variant"]) + ("" if rays == "primary" else f" ({rays} rays)")
        rows.append([TCell(str(r["machine_key"]), "rowhead"), TCell(str(r["scene"])), TCell(variant),
                     TCell(str(r["status"]), f"status status-{r['status']}"), TCell(err, "error", tail)])
    return Table("problems", f"Cells that did not run ok ({len(rows)})",
                 [("", "machine"), ("", "scene"), ("", "renderer"), ("", "status"), ("", "error")], rows,
                 "Every cell whose status is not ok, with its one-line error (the HTML shows the "
                 "stderr tail on hover).")


def noisy_table(df: pd.DataFrame) -> Table:
    """The ok cells whose timed repeats broke a noise bound (``noisy``, harness.analyze.quality),
    with the reason, the spread and what other processes took: their figures are less certain,
    and the margins that use them say undecided where the interval spans a tie."""
    flag = df["noisy"] if "noisy" in df else pd.Series(False, index=df.index)
    loud = df[(df["status"] == OK) & flag.fillna(False).astype(bool)]
    rows = []
    for _, r in loud.sort_values(["scene", "renderer"]).iterrows():
        rays = str(r.get("ray_set") or "primary")
        variant = str(r["variant"]) + ("" if rays == "primary" else f" ({rays} rays)")
        spread, others = r.get("traverse_spread"), r.get("others_cpu_frac")
        rows.append([TCell(str(r["machine_key"]), "rowhead"), TCell(str(r["scene"])), TCell(variant),
                     TCell(fmt(r.get("repeats")), "num"),
                     TCell(f"{100 * spread:.0f} %" if pd.notna(spread) else "–", "num"),
                     TCell(f"{100 * others:.0f} %" if pd.notna(others) else "–", "num"),
                     TCell(str(r.get("noise_reason") or ""))])
    from harness.analyze import quality as q

    return Table("noisy", f"Cells with noisy timings ({len(rows)})",
                 [("", "machine"), ("", "scene"), ("", "renderer"), ("", "repeats"), ("", "spread (IQR/median)"),
                  ("", "others' CPU"), ("", "why")], rows,
                 "Cells whose timed repeats broke a noise bound even after the extra repeats the suite "
                 f"allows (max_repeats): spread over {q.SPREAD_MAX:.0%}, two modes (a gap over "
                 f"{q.GAP_RATIO:g}x), CPU steal over {q.STEAL_MAX:.0%}, other processes over "
                 f"{q.OTHERS_MAX:.0%} of the CPUs or a load over {q.LOAD_MAX:g} per core. Their timings "
                 "are less certain; a margin that uses them reads undecided where its interval spans a tie.")


def slopes_table(fits: list[dict], tid: str, title: str, caption: str) -> Table:
    rows = [[TCell(f["renderer"], "rowhead"), TCell(f["machine"]), TCell(f"{f['slope']:.2f}", "num"),
             TCell(str(f["points"]), "num"), TCell(f"{fmt(f['n_min'])} – {fmt(f['n_max'])}", "num")]
            for f in fits]
    return Table(tid, title, [("", "renderer"), ("", "machine"), ("", "slope"), ("", "points"),
                              ("", "triangles")], rows, caption)


def md_escape(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def md_table(t: Table) -> str:
    heads = [(f"{g} · {label}" if g else label) for g, label in t.columns]
    lines = ["| " + " | ".join(md_escape(h) for h in heads) + " |",
             "|" + "|".join("---:" if i and any("num" in r[i].cls for r in t.rows) else "---"
                            for i in range(len(heads))) + "|"]
    for row in t.rows:
        cells = []
        for c in row:
            text = c.text + (f" [{c.footnote}]" if c.footnote else "")
            cells.append(md_escape(text))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


_SLUG = re.compile(r"[^A-Za-z0-9._-]+")


def slug(text: str) -> str:
    return _SLUG.sub("-", str(text)).strip("-")[:80] or "x"
