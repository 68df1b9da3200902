"""raybench harness: renderer contract, registry, shading pipeline, runner, results, reports.

raybench installs three top-level import packages, ``harness``, ``renderers`` and ``scenes``
(kept as folders of the checkout rather than moved under one ``raybench`` package, so every
import and entry point stays as it is). Generic names can clash, so importing ``harness`` checks
that the three are the ones the raybench distribution installed, and stops with one line
naming the package, where it came from and the fix:

- a package of another project earlier on ``sys.path`` (a ``scenes/`` package in the working
  folder of a notebook) would be imported in place of ours: the three must sit in one folder,
  the one raybench was installed into (for an editable install: one folder, the checkout);
- another distribution that installs a top-level ``harness`` or ``scenes`` into the same
  site-packages overwrites our files (pip does not refuse): each ``__init__.py`` must still
  have the hash recorded in raybench's RECORD.

Without an installed raybench distribution (a bare source tree on ``sys.path``) nothing is
checked. The check reads raybench's own metadata only; asking every installed distribution
which top-level names it provides (``packages_distributions``) was rejected: it reads all of
their metadata, in every cell and probe process.
From the ``raybench`` command the line goes to stderr with exit status 2; from Python it is an
``ImportError`` with the same message.
"""
from __future__ import annotations

PACKAGES = ("harness", "renderers", "scenes")


def install_problem() -> str | None:
    """Why the imported ``harness``/``renderers``/``scenes`` are not raybench's, or None."""
    import base64
    import hashlib
    import importlib.util
    import json
    from importlib import metadata
    from pathlib import Path

    roots = {}
    for name in PACKAGES:
        spec = importlib.util.find_spec(name)
        if spec is None or not spec.origin or not spec.origin.endswith("__init__.py"):
            return (f"raybench: the package {name!r} is missing or not a regular package; "
                    "reinstall raybench (pip install --force-reinstall raybench).")
        roots[name] = Path(spec.origin).resolve().parent.parent
    try:
        dist = metadata.distribution("raybench")
    except metadata.PackageNotFoundError:
        return None
    try:
        editable = json.loads(dist.read_text("direct_url.json") or "{}").get("dir_info", {}).get("editable", False)
    except ValueError:
        editable = False
    if editable:
        if len(set(roots.values())) > 1:
            where = ", ".join(f"{n} from {r}" for n, r in roots.items())
            return (f"raybench: harness, renderers and scenes come from different folders ({where}): "
                    "another project's package of the same name shadows raybench's. Run from a folder "
                    "without such a package, or install raybench in its own virtual environment.")
        return None
    home = Path(dist.locate_file("")).resolve()
    record = {str(f): f.hash for f in (dist.files or [])}

    def matches_record(name: str, root: Path) -> bool:
        want = record.get(f"{name}/__init__.py")
        if want is None or want.mode != "sha256":
            return True
        got = base64.urlsafe_b64encode(hashlib.sha256((root / name / "__init__.py").read_bytes())
                                       .digest()).rstrip(b"=").decode()
        return got == want.value

    # The three from one folder other than the install (a raybench checkout on sys.path, e.g.
    # ``python -m`` run inside the clone it was installed from) are raybench's own when their
    # files are the installed ones; a foreign package of one of the names is not.
    elsewhere = {r for r in roots.values() if r != home}
    checkout = len(set(roots.values())) == 1 and elsewhere and all(matches_record(n, r) for n, r in roots.items())
    # Name the culprit first: a package whose file is not raybench's.
    order = sorted(roots, key=lambda n: (roots[n] == home, matches_record(n, roots[n])))
    for name in order:
        root = roots[name]
        if root != home and not checkout:
            return (f"raybench: the package {name!r} is imported from {root / name}, not from raybench's "
                    f"install in {home}: another project's {name!r} package shadows it. Run from a folder "
                    f"without a {name}/ package, or install raybench in its own virtual environment.")
        if root == home and not matches_record(name, root):
            return (f"raybench: {root / name / '__init__.py'} is not the file raybench installed: another "
                    f"distribution with a top-level {name!r} package overwrote it. Install raybench in "
                    "its own virtual environment (python -m venv), or reinstall it "
                    "(pip install --force-reinstall raybench).")
    return None


def _stop_on_clash() -> None:
    import sys

    problem = install_problem()
    if problem is None:
        return
    main = getattr(sys.modules.get("__main__"), "__file__", "") or ""
    if main.endswith(("/raybench", "\\raybench", "raybench.exe", "raybench-script.py")):
        print(problem, file=sys.stderr)
        raise SystemExit(2)
    raise ImportError(problem)


_stop_on_clash()
