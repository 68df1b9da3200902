"""Per-metric trends across commits, with the commit range where each step entered.

    raybench history RESULTS... -o DIR [--metric traverse_s --metric nodes_per_ray ...]

Reads every row of every store given (all runs, not only the latest per cell), takes each run's
commit and start time from ``runs/<run_id>.json``, and orders commits by the first run that
measured them. Per metric it writes ``DIR/<metric>.png`` (one panel per machine, one line per
cell, the x axis the commits in order) and ``DIR/index.html`` (the charts and a table of
steps). A step is found per (machine, cell, metric) series by change-point detection
(``harness.analyze.changepoint``), not by a diff of neighbours, and is drawn as a shaded band
over the commit range it entered in (``before..after``: the last commit of the old level and
the first of the new). Machines are never mixed in one series: a faster runner is not a step.

Several rows of one cell at one commit (re-runs) are reduced to their median.
"""
from __future__ import annotations

import html
import json
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from harness.analyze import baseline as bl  # noqa: E402
from harness.analyze import changepoint as cp  # noqa: E402
from harness.errors import UserError  # noqa: E402
from harness.store import results  # noqa: E402

DEFAULT_METRICS = ("traverse_s", "build_s", "nodes_per_ray", "tris_per_ray", "accel_bytes",
                   "hit_mismatch", "occ_mismatch")


@dataclass(frozen=True)
class Step:
    metric: str
    machine: str
    cell: str
    index: int  # position of the first commit of the new level
    before: str  # last commit of the old level
    after: str  # first commit of the new level
    old: float
    new: float

    @property
    def ratio(self) -> float:
        return self.new / self.old if self.old else float("inf")


def load(stores: list[str | Path]) -> pd.DataFrame:
    """Every ok row of the stores with ``commit``, ``run_started`` and ``cell`` columns."""
    frames = []
    for root in stores:
        df = results.load(root)
        runs = results.load_runs(root)
        meta = {rid: ((info.get("machine") or {}).get("git_commit") or "", info.get("started_at") or "")
                for rid, info in runs.items()}
        df = df[df["status"] == "ok"].copy()
        df["commit"] = [meta.get(r, ("", ""))[0] for r in df["run_id"]]
        df["run_started"] = [meta.get(r, ("", ""))[1] or (s or "") for r, s in zip(df["run_id"], df["started_at"])]
        frames.append(df)
    df = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    if df.empty:
        raise UserError(f"{', '.join(map(str, stores))}: no ok cells to draw a history from.")
    if (df["commit"] == "").all():
        raise UserError("the stores' runs/*.json name no git commit; run the suites from a git checkout "
                        "(or set RAYBENCH_COMMIT).")
    df = df[df["commit"] != ""]
    df["cell"] = [f"{s} / {lab} {w}x{h}" for s, lab, w, h in zip(df["scene"], df["label"], df["width"], df["height"])]
    df["machine"] = df["machine"].fillna("?")
    return df


def commit_order(df: pd.DataFrame) -> list[str]:
    first = df.groupby("commit")["run_started"].min().sort_values(kind="stable")
    return list(first.index)


def series(df: pd.DataFrame, metric: str, commits: list[str]) -> dict[tuple[str, str], np.ndarray]:
    """(machine, cell) -> values in commit order (NaN where a commit was not measured)."""
    if metric not in df.columns:
        raise UserError(f"history: no column {metric!r} in the stores (known: traverse_s, build_s, "
                        "nodes_per_ray, ...; `raybench show --columns` lists them).")
    pos = {c: i for i, c in enumerate(commits)}
    out = {}
    # float64, not the store's nullable Int64: a null count (accel_bytes of a library renderer)
    # must become NaN here, since pandas' NA cannot be written into a float array
    vals = pd.to_numeric(df[metric], errors="coerce").astype("float64")
    for (machine, cell), idx in df.groupby(["machine", "cell"]).groups.items():
        v = np.full(len(commits), np.nan)
        g = pd.DataFrame({"commit": df.loc[idx, "commit"], "v": vals.loc[idx]}).groupby("commit")["v"].median()
        for commit, x in g.items():
            v[pos[commit]] = x
        if np.isfinite(v).any():
            out[(machine, cell)] = v
    return out


def find_steps(df: pd.DataFrame, metric: str, commits: list[str]) -> list[Step]:
    floor = cp.TIMING_NOISE_FLOOR if metric in bl.TIMING or metric.endswith("_s") else cp.EXACT_NOISE_FLOOR
    out = []
    for (machine, cell), v in series(df, metric, commits).items():
        breaks = cp.steps(v, floor)
        pieces = cp.segments(v, breaks)
        for b, (_, _, old), (_, _, new) in zip(breaks, pieces[:-1], pieces[1:]):
            prev = max(i for i in range(b) if np.isfinite(v[i]))
            out.append(Step(metric, machine, cell, b, commits[prev], commits[b], old, new))
    return out


def _short(c: str) -> str:
    return c[:8] + ("+" if c.endswith("-dirty") else "")


def plot(df: pd.DataFrame, metric: str, commits: list[str], found: list[Step], path: Path) -> Path:
    data = series(df, metric, commits)
    machines = sorted({m for m, _ in data})
    n_cells = max((sum(1 for m, _ in data if m == machine) for machine in machines), default=1)
    fig, axes = plt.subplots(len(machines), 1, squeeze=False, sharex=True,
                             figsize=(max(6.0, 0.5 * len(commits) + 3) + 3.5, max(3.2, 0.14 * n_cells + 1.2) * len(machines)))
    x = np.arange(len(commits))
    for ax, machine in zip(axes[:, 0], machines):
        for (m, cell), v in sorted(data.items()):
            if m != machine:
                continue
            ok = np.isfinite(v)
            ax.plot(x[ok], v[ok], marker="o", ms=3, lw=1.2, label=cell)
        for s in found:
            if s.machine == machine:
                lo = commits.index(s.before)
                ax.axvspan(lo, s.index, color="tab:red", alpha=0.12)
                ax.annotate(f"{s.ratio:.2f}x", (s.index, s.new), fontsize=7, color="tab:red")
        ax.set_title(f"{metric} on {machine}", fontsize=9)
        ax.set_ylabel(metric)
        positive = [v[np.isfinite(v)] for (m, _), v in data.items() if m == machine]
        if positive and all((p > 0).all() for p in positive):
            # Cells differ by orders of magnitude; on a log axis a step of the same ratio looks alike.
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    axes[-1, 0].set_xticks(x, [_short(c) for c in commits], rotation=60, fontsize=7)
    axes[-1, 0].set_xlabel("commit (in order of the first run that measured it)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write(stores: list[str | Path], out_dir: str | Path, metrics: tuple[str, ...] = DEFAULT_METRICS) -> list[Step]:
    """Charts and index.html under ``out_dir``; returns every step found."""
    out_dir = Path(out_dir)
    df = load(stores)
    commits = commit_order(df)
    all_steps: list[Step] = []
    sections = []
    for metric in metrics:
        if metric not in df.columns or pd.to_numeric(df[metric], errors="coerce").notna().sum() == 0:
            sections.append(f"<h2>{html.escape(metric)}</h2><p>no values in these stores.</p>")
            continue
        found = find_steps(df, metric, commits)
        all_steps += found
        png = plot(df, metric, commits, found, out_dir / f"{metric}.png")
        rows = "".join(
            f"<tr><td>{html.escape(s.machine)}</td><td>{html.escape(s.cell)}</td>"
            f"<td><code>{html.escape(_short(s.before))}..{html.escape(_short(s.after))}</code></td>"
            f"<td>{s.old:.6g}</td><td>{s.new:.6g}</td><td>{s.ratio:.3f}</td></tr>" for s in found)
        table = (f"<table><tr><th>machine</th><th>cell</th><th>entered in</th><th>before</th><th>after</th>"
                 f"<th>ratio</th></tr>{rows}</table>" if found else "<p>no step.</p>")
        sections.append(f"<h2>{html.escape(metric)}</h2><img src='{png.name}' alt='{html.escape(metric)}'>{table}")
    page = ("<!doctype html><meta charset='utf-8'><title>raybench history</title>"
            "<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}"
            "td,th{border:1px solid #ccc;padding:2px 6px;font-size:90%}img{max-width:100%}</style>"
            f"<h1>raybench history</h1><p>{len(commits)} commits from {html.escape(', '.join(map(str, stores)))}; "
            "a shaded band is the commit range a step entered in (change-point detection per machine and cell)."
            "</p>" + "".join(sections))
    (out_dir / "index.html").write_text(page)
    (out_dir / "steps.json").write_text(json.dumps([s.__dict__ | {"ratio": s.ratio} for s in all_steps], indent=1))
    return all_steps
