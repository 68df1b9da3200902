"""The cases of docs/security.md, tried from outside on one raybench tree: what a store, a mesh
or a plugin does to the user who runs ``raybench``.

Why a script, not a suite: it measures what raybench itself does with hostile stores, meshes,
plugins and report folders, on any tree (an older commit included), from outside; a suite
measures renderers.

    python benchmarks/security_cases.py --tree .                 # this checkout
    python benchmarks/security_cases.py --tree /tmp/raybench-old  # another commit (git archive REV)
    python benchmarks/security_cases.py --tree . --case 1 --case 3

Each case runs the command line of ``--tree`` in subprocesses (``PYTHONPATH=TREE``, tiny
suites: the oracle on an 8x8 cornell box), does to its files what the case says (plant a
pickle, replace a mesh, plant symlinks, ...), and prints one Markdown row: the case and what
was observed (exit codes, files changed, rows written). Nothing is asserted: the tests in
tests/harness/test_store_safety.py do that for this tree; this script is how the table's
"before" column is measured on an older tree, with the same steps as the "after" column. It
uses only what both trees have: the CLI, the store's files and plain file operations.

Case 7's gzip bomb inflates to 1 GiB + 1 MiB; a tree that reads it whole needs several GB of
memory for a few seconds (the peak resident size of the largest child is printed).
"""
from __future__ import annotations

import argparse
import gzip
import json
import os
import pickle
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SUITE = """\
suite: sec
repeats: 1
warmup: 0
reference: oracle
rays: {primary: {width: WIDTH, height: HEIGHT}}
scenes: [SCENES]
renderers: [RENDERERS]
"""


class Planted:
    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


class Tree:
    def __init__(self, root: Path, work: Path, extra_renderers: str = ""):
        self.root, self.work, self.extra = root, work, extra_renderers

    def suite(self, name: str, scenes="{name: c, generator: cornell}", renderers="{name: oracle}",
              width=8, height=8) -> Path:
        path = self.work / f"{name}.yaml"
        path.write_text(SUITE.replace("SCENES", scenes).replace("RENDERERS", renderers)
                        .replace("WIDTH", str(width)).replace("HEIGHT", str(height)))
        return path

    def env(self, extra: str = "") -> dict:
        return dict(os.environ, PYTHONPATH=str(self.root), RAYBENCH_EXTRA_RENDERERS=extra)

    def cli(self, *argv, cwd: Path | None = None, extra: str = "", timeout: float = 600) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "harness.cli", *map(str, argv)], cwd=cwd or self.root,
                              env=self.env(extra), capture_output=True, text=True, timeout=timeout)

    def popen(self, *argv) -> subprocess.Popen:
        return subprocess.Popen([sys.executable, "-m", "harness.cli", *map(str, argv)], cwd=self.root,
                                env=self.env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _rows(tree: Tree, store: Path) -> list[dict]:
    """The store's rows, read by the tree's own ``raybench show --format json`` (every run)."""
    proc = tree.cli("show", store, "--format", "json", "--all")
    if proc.returncode != 0:
        return []
    try:
        return json.loads(proc.stdout)
    except ValueError:
        return []


def _said(proc: subprocess.CompletedProcess) -> str:
    err = proc.stderr.strip()
    if "Traceback" in err:
        last = [ln for ln in err.splitlines() if ln.strip()][-1]
        return f"exit {proc.returncode}, traceback ({last[:90]})"
    if err:
        return f"exit {proc.returncode}: `{err.splitlines()[-1][:110]}`"
    return f"exit {proc.returncode}, {'no output' if not proc.stdout.strip() else 'no error'}"


# --------------------------------------------------------------------------- cases


def case1(t: Tree) -> str:
    store = t.work / "st"
    suite = t.suite("s")
    t.cli("run", suite, "-o", store, "-q")
    pkl = len(list(store.rglob("*.pkl")))
    marker = t.work / "pwned"
    evil = pickle.dumps(Planted(str(marker)))
    for key in [p for p in (store / "cache").iterdir() if p.is_dir()]:
        (key / "scene.pkl").write_bytes(evil)
        if (key / "scene").is_dir():
            import numpy as np

            for name in ("vertices", "faces", "albedo"):
                np.save(key / "scene" / f"{name}.npy", np.array([Planted(str(marker))], dtype=object),
                        allow_pickle=True)
    proc = t.cli("run", suite, "-o", store, "-q")
    return (f"the store's cache held {pkl} .pkl file(s); after planting, the next run: exit {proc.returncode}, "
            f"planted command {'RAN' if marker.exists() else 'not run'}")


def case2(t: Tree) -> str:
    import trimesh

    mesh = t.work / "m.ply"
    suite = t.suite("s", scenes="{name: m, file: m.ply}")
    store = t.work / "st"
    mesh.write_bytes(trimesh.creation.icosphere(1).export(file_type="ply"))
    t.cli("run", suite, "-o", store, "-q")
    mesh.write_bytes(trimesh.creation.icosphere(2).export(file_type="ply"))
    t.cli("run", suite, "-o", store, "-q")
    tris = [r.get("triangles") for r in sorted(_rows(t, store), key=lambda r: str(r.get("started_at")))]
    return f"mesh of 80 triangles, then 320 under the same path: the two runs traced {tris}"


def case3(t: Tree) -> str:
    store = t.work / "st"
    t.cli("run", t.suite("s"), "-o", store, "-q")
    here = t.work / "here"
    (here / "images").mkdir(parents=True)
    (here / "charts").mkdir()
    (here / "images" / "holiday.jpg").write_bytes(b"jpeg")
    (here / "charts" / "q3.csv").write_text("q3\n")
    (here / "README.md").write_text("mine\n")
    p1 = t.cli("report", store, "-o", ".", cwd=here)
    kept = [n for n in ("images/holiday.jpg", "charts/q3.csv") if (here / n).exists()]
    readme = "kept" if (here / "README.md").read_text() == "mine\n" else "replaced"
    images = len(list((store / "images").rglob("*.png")))
    p2 = t.cli("report", store, "-o", store)
    after = len(list((store / "images").rglob("*.png")))
    return (f"`report S -o .` beside holiday.jpg, q3.csv, README.md: exit {p1.returncode}, kept {len(kept)} of 2, "
            f"README {readme}; `report S -o S`: exit {p2.returncode}, store images {images} -> {after}")


def case4(t: Tree) -> str:
    store = t.work / "st"
    suite = t.suite("s")
    t.cli("run", suite, "-o", store, "-q")
    victims = t.work / "victims"
    victims.mkdir()
    links = []
    cells = {r["cell_id"] for r in _rows(t, store)}
    paths = {p.relative_to(store) for p in (store / "images").rglob("*") if p.is_file()}
    # The files the last run wrote and the flat images/<cell_id>.* layout, each made a link.
    for cid in cells:
        paths |= {Path("images") / f"{cid}{s}" for s in (".png", ".npy", "_flip.png", "_flip.npy")}
    for i, rel in enumerate(sorted(paths)):
        victim = victims / f"v{i}"
        victim.write_bytes(b"someone else's file")
        link = store / rel
        link.parent.mkdir(parents=True, exist_ok=True)
        link.unlink(missing_ok=True)
        link.symlink_to(victim)
        links.append(victim)
    proc = t.cli("run", suite, "-o", store, "-q")
    hit = sum(v.read_bytes() != b"someone else's file" for v in links)
    return f"{len(links)} store files made symlinks to other files; next run: exit {proc.returncode}, {hit} link targets overwritten"


PLUGINS = {"exits": "tests.harness.plugin_exits_at_import:ExitsAtImport",
           "segv": "tests.harness.plugin_segfaults_at_import:SegfaultsAtImport"}


def _plugin_module(t: Tree, name: str) -> str:
    """The plugin modules of this tree's tests, copied beside the scratch suites (an older tree has
    none), and an extra-renderers entry naming it."""
    src = Path(__file__).resolve().parents[1] / "tests" / "harness" / f"{PLUGINS[name].split(':')[0].rsplit('.', 1)[1]}.py"
    pkg = t.work / "secplugins"
    pkg.mkdir(exist_ok=True)
    (pkg / "__init__.py").touch()
    shutil.copy(src, pkg / src.name)
    return f"{name}=secplugins.{src.stem}:{PLUGINS[name].split(':')[1]}"


def case5(t: Tree) -> str:
    out = []
    for name in PLUGINS:
        extra = _plugin_module(t, name)
        env_path = f"{t.root}{os.pathsep}{t.work}"
        suite = t.suite(f"p{name}", renderers=f"{{name: oracle}}, {{name: {name}}}")
        proc = subprocess.run([sys.executable, "-m", "harness.cli", "run", str(suite), "-o", str(t.work / f"st{name}"),
                               "-q", "--strict"], cwd=t.root, capture_output=True, text=True, timeout=600,
                              env=dict(t.env(extra), PYTHONPATH=env_path))
        rows = len(_rows(t, t.work / f"st{name}"))
        lines = len([ln for ln in proc.stdout.splitlines() if ln.strip()])
        out.append(f"{'sys.exit(0)' if name == 'exits' else 'segfault'} at import: `run --strict` exit "
                   f"{proc.returncode}, {lines} output lines, {rows} rows")
        if name == "exits":
            r = subprocess.run([sys.executable, "-m", "harness.cli", "renderers", "-v"], cwd=t.root, capture_output=True,
                               text=True, timeout=600, env=dict(t.env(extra), PYTHONPATH=env_path))
            out.append(f"`renderers -v` exit {r.returncode}, {len(r.stdout.splitlines())} lines")
    return "; ".join(out)


def case6(t: Tree) -> str:
    store = t.work / "st"
    suite = t.suite("s")
    t.cli("run", suite, "-o", store, "-q")
    good = t.work / "good"
    shutil.copytree(store, good)
    cells = store / "cells.parquet"
    cells.write_bytes(cells.read_bytes()[:100])
    before = set((store / "runs").glob("*.json"))
    out = []
    for label, argv in (("show", ["show", store]), ("report", ["report", store, "-o", t.work / "rep"]),
                        ("gate", ["gate", store, "--baseline", good]), ("run", ["run", suite, "-o", store, "-q"])):
        proc = t.cli(*argv)
        tb = "traceback" if "Traceback" in proc.stderr else ("one line" if len(proc.stderr.strip().splitlines()) == 1
                                                              else f"{len(proc.stderr.strip().splitlines())} lines")
        out.append(f"{label} exit {proc.returncode} ({tb})")
    new = [json.loads(p.read_text()) for p in set((store / "runs").glob("*.json")) - before]
    out.append("the refused run's record: " + ("none written" if not new else
                                               f"status {new[0].get('status')}, cells_run {new[0].get('cells_run')}"))
    return "truncated cells.parquet: " + ", ".join(out)


def case7(t: Tree) -> str:
    out = []
    for label, kw in (("width 100000", {"width": 100000, "height": 100000}),
                      ("triangles 100000000000", {"scenes": "{name: b, generator: blob, triangles: 100000000000}"})):
        proc = t.cli("list", t.suite("big", **kw))
        out.append(f"{label}: `list` exit {proc.returncode}")
    # Zeros: a tree that inflates it whole then refuses it as a binary STL of inconsistent size,
    # so what is measured is the inflating, not a parser's work on a gigabyte (an ASCII body of
    # blank lines made one older tree's parser grow past 20 GB).
    bomb = t.work / "bomb.stl.gz"
    with gzip.open(bomb, "wb", compresslevel=9) as fh:
        chunk = b"\0" * (1 << 20)
        for _ in range(1025):
            fh.write(chunk)
    suite = t.suite("bomb", scenes="{name: b, file: bomb.stl.gz}")
    proc = subprocess.run([sys.executable, "-c", _PEAK, "run", str(suite), "-o", str(t.work / "stb"), "-q"],
                          cwd=t.root, env=t.env(), capture_output=True, text=True, timeout=600,
                          preexec_fn=_limit_memory)
    peak = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else "?"
    out.append(f"{bomb.stat().st_size / 2**20:.1f} MB .stl.gz inflating to 1 GiB + 1 MiB: `run` "
               f"{_said(proc)[:90]}, peak RSS of the run and its cells {peak}")
    return "; ".join(out)


# Runs the CLI, then prints the largest resident size among it and its children, in GB.
_PEAK = ("import resource, sys\nfrom harness import cli\nrc = 1\ntry:\n    rc = cli.main(sys.argv[1:])\nfinally:\n"
         "    r = max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,"
         " resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"
         "    print(f'{r / 2**20:.2f} GB', flush=True)\nsys.exit(rc)\n")


def _limit_memory() -> None:
    """At most 8 GiB of address space for the bomb's run: a tree that inflates without a cap
    fails with MemoryError instead of taking a shared machine's memory."""
    resource.setrlimit(resource.RLIMIT_AS, (8 << 30, 8 << 30))


def case8(t: Tree) -> str:
    store = t.work / "st"
    suite = t.suite("s", scenes="{name: a, generator: cornell}, {name: b, generator: tetra}, "
                              "{name: c, generator: blob, triangles: 400}", width=32, height=32)
    first = t.popen("run", suite, "-o", store, "-q")
    time.sleep(1.0)
    second = t.cli("run", suite, "-o", store, "-q")
    first.communicate(timeout=600)
    runs = len(list((store / "runs").glob("*.json")))
    return (f"two runs into one store at once: exit {first.returncode} and {second.returncode}; "
            f"{runs} run records, {len(_rows(t, store))} rows; second: {_said(second)[:120]}")


def case9(t: Tree) -> str:
    store = t.work / "st"
    suite = t.suite("s")
    old = os.umask(0o022)
    try:
        t.cli("run", suite, "-o", store, "-q")
        t.cli("run", suite, "-o", store, "-q")
    finally:
        os.umask(old)
    rows = _rows(t, store)
    images = {r.get("image") for r in rows}
    modes = {oct(p.stat().st_mode & 0o777) for p in [store / "cells.parquet", *store.glob("runs/*.json")]}
    return f"two runs of one cell: {len(rows)} rows, {len(images)} distinct image paths; umask 022: cells.parquet and runs/*.json mode {', '.join(sorted(modes))}"


def case10(t: Tree) -> str:
    store = t.work / "st"
    proc = t.cli("run", t.suite("s", scenes="{name: far, generator: 'hardcase:sphere_t1e7'}"), "-o", store, "-q")
    rows = _rows(t, store)
    said = [ln for ln in proc.stdout.splitlines() if "precision" in ln.lower()]
    cols = {k: rows[0].get(k) for k in ("degenerate_f32", "offset_extent")} if rows else {}
    return (f"icosphere at 1e7 (hard case sphere_t1e7): exit {proc.returncode}; store columns {cols or 'none'}; "
            f"console: {said[0][:150] if said else 'nothing said'}")


CASES = {i: globals()[f"case{i}"] for i in range(1, 11)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tree", type=Path, required=True, help="the raybench tree whose CLI is tried")
    ap.add_argument("--case", type=int, action="append", choices=sorted(CASES), help="only this case (repeatable)")
    args = ap.parse_args()
    tree = args.tree.resolve()
    commit = subprocess.run(["git", "-C", str(tree), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip() or tree.name
    print(f"| case | {commit} |\n|---|---|", flush=True)
    for i in args.case or sorted(CASES):
        with tempfile.TemporaryDirectory(prefix=f"raybench-sec{i}-") as tmp:
            t0 = time.perf_counter()
            try:
                text = CASES[i](Tree(tree, Path(tmp)))
            except Exception as exc:  # a case that cannot be tried on this tree says so in its row
                text = f"could not be tried: {type(exc).__name__}: {exc}"
            print(f"| {i} | {text} ({time.perf_counter() - t0:.0f} s) |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
