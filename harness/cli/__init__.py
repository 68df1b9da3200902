"""The ``raybench`` command line.

    raybench renderers                     every registered renderer and whether it can run here
    raybench render --scene S --renderer R -o out.png [--width W --height H] [--param k=v ...]
    raybench --version

The stage commands (run, list, show, suites, warmup, report, gate, history, check, targets) are registered by their
modules, listed in ``_load_extra_commands``.

A ``UserError`` prints one line (``raybench: <message>``) and exits 2; no traceback.
Subcommands live in their own functions below; each stage module is imported lazily so that
``raybench renderers`` stays fast.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

from harness.errors import UserError


def _parse_kv(items: list[str]) -> dict:
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UserError(f"--param {item!r}: expected key=value (e.g. --param max_depth=8).")
        out[key.strip()] = yaml.safe_load(value)
    return out


def plain_text(text: str) -> str:
    """reStructuredText inline markup as plain text, for ``--help`` and ``renderers -v``.

    The docstrings are written in RST (double backquotes around code, roles such as
    :func:, single backquotes for interpreted text); a terminal would show every quote. Double
    backquotes and single backquotes are dropped around their text, a role and its quotes
    likewise; a lone backquote is kept."""
    import re

    text = re.sub(r"``(.+?)``", r"\1", text)
    text = re.sub(r":[\w:.-]+:`([^`]+)`", r"\1", text)
    return re.sub(r"`([^`\s][^`]*)`_{0,2}", r"\1", text)


def probe_jobs(n: int) -> int:
    """How many renderer probes run at once: twice the cores (a probe's child spends part of
    its time waiting on files and on the driver), at most one per renderer."""
    import os

    return max(1, min(n, 2 * (os.cpu_count() or 1)))


def probe_all(registry, names: list[str], status=None) -> dict:
    """``{name: Availability}`` for ``names``, probed in parallel threads. Each probe is its own
    child process (``python -m harness.probe NAME``) that imports one plugin and its backend,
    so the children overlap on the cores and in their waits, and each answer is what a probe
    on its own gives (``registry.probe`` caches it per name). ``status`` (a ``StatusLine``)
    names the renderers still being probed."""
    from concurrent.futures import ThreadPoolExecutor, as_completed

    names = list(names)
    results: dict = {}

    def show():
        if status is not None:
            waiting = [n for n in names if n not in results]
            status.update(f"probing renderers: {len(results)} of {len(names)} done; "
                          f"waiting for {', '.join(waiting)}")

    show()
    with ThreadPoolExecutor(max_workers=probe_jobs(len(names)), thread_name_prefix="probe") as pool:
        futures = {pool.submit(registry.probe, name): name for name in names}
        for fut in as_completed(futures):
            results[futures[fut]] = fut.result()
            show()
    return {name: results[name] for name in names}


def cmd_renderers(args) -> int:
    from harness import registry
    from harness.cli.status import StatusLine

    names = registry.names()
    with StatusLine() as status:
        avails = probe_all(registry, names, status)
        if args.format == "json":
            import dataclasses
            import json

            status.clear()
            eps = registry.entry_point_table()
            print(json.dumps([dict(name=name, module=eps[name].value, **dataclasses.asdict(avails[name]))
                              for name in names], indent=1))
            return 0
        from rich.console import Console
        from rich.markup import escape
        from rich.table import Table

        table = Table(title="raybench renderers", show_lines=False)
        table.add_column("renderer", style="bold")
        table.add_column("status")
        table.add_column("module")
        for name in names:
            avail = avails[name]
            try:
                target = registry.entry_point_table()[name].value
            except KeyError:  # pragma: no cover - names() and entry_point_table() agree
                target = "?"
            style = "green" if avail.available else "yellow"
            table.add_row(name, f"[{style}]{avail.describe()}[/{style}]", target)
            if args.verbose:
                status.update(f"reading {name}'s docstring (importing its module)")
                table.add_row("", escape(_summary_and_params(registry, name)), "")
        status.clear()
    Console(width=200 if not sys.stdout.isatty() else None).print(table)
    return 0


MAX_IMAGE_SIDE = 1 << 15  # 32768: a larger side is a typo, not an image (the rays alone would need GiBs)


def _check_size(flag: str, value: int | None) -> None:
    if value is not None and not 1 <= value <= MAX_IMAGE_SIDE:
        raise UserError(f"{flag} {value}: give a number of pixels from 1 to {MAX_IMAGE_SIDE}.")


def cmd_render(args) -> int:
    from harness.cli.status import StatusLine, compiling_kernels

    _check_size("--width", args.width)
    _check_size("--height", args.height)
    # On a terminal each step below shows on one ticking line (stderr): a cold kernel cache makes
    # the build and the first trace compile for a minute or more, which would otherwise be silence.
    with StatusLine() as status:
        status.step("loading raybench")
        from harness import pipeline, registry
        from harness.cli.run import max_decompressed_bytes
        from harness.run import bounds
        from scenes import library

        if args.width and args.height:
            bounds.check_rays(args.width * args.height, f"--width {args.width} --height {args.height}")
        status.step(f"loading scene {args.scene}")
        scene = library.from_spec(args.scene, width=args.width, height=args.height,
                                  max_decompressed_bytes=max_decompressed_bytes(args))
        status.step(f"probing {args.renderer}")
        avail = registry.probe(args.renderer)
        if not avail.available:
            raise UserError(f"{args.renderer}: {avail.describe()}")
        status.step(f"loading {args.renderer}")
        renderer = registry.create(args.renderer, _parse_kv(args.param))
        doing = f"building {args.renderer} ({scene.name}, {scene.n_triangles} triangles)"
        status.step(doing)
        with compiling_kernels(status, doing):
            info = renderer.build(scene)
        doing = f"tracing, shading {scene.camera.width}x{scene.camera.height} ({args.renderer})"
        status.step(doing)
        with compiling_kernels(status, doing):
            result = pipeline.render(scene, renderer, offset=args.offset)
        status.step(f"writing {args.output}")
        png, npy = pipeline.save_image(args.output, result.image)
        status.clear()
    hits = int(result.hits.hit.sum())
    print(f"{scene.name}: {scene.n_triangles} triangles, {len(result.primary)} primary rays "
          f"({hits} hit), {len(result.shadows)} shadow rays ({int(result.occluded.sum())} occluded); "
          f"build {info.build_s:.3f} s -> {png} (+ linear {npy.name})")
    ratio = scene.offset_to_extent()
    warning = scene.precision_warning(ratio)
    print(f"precision: {scene.degenerate_f32} triangles degenerate in float32, offset_extent "
          f"{ratio:.3g}" + (f"; {warning}" if warning else ""))
    return 0


def _version() -> str:
    """The installed distribution's version (pyproject.toml's ``version``)."""
    from importlib import metadata

    try:
        return metadata.version("raybench")
    except metadata.PackageNotFoundError:
        return "unknown (not installed: pip install -e . in the checkout)"


def _summary_and_params(registry, name: str) -> str:
    """A renderer's one-paragraph summary (its docstring's first paragraph) and its parameters,
    one line each: ``name (type, default ...): doc``."""
    try:
        cls = registry.load_probed(name)
    except Exception as exc:  # an unimportable plugin still gets listed
        return f"(import failed: {exc})"
    if cls is None:  # its import raised, exited or crashed in the probe's child: not imported here
        return f"(not imported: {registry.probe(name).reason})"
    doc = (cls.__doc__ or "").strip()
    summary = " ".join(doc.split("\n\n", 1)[0].split())
    lines = [plain_text(summary)]
    for key, prm in cls.PARAMS.items():
        lines.append(f"  {key} ({prm.describe_expected()}, default {prm.default!r}): "
                     f"{plain_text(' '.join(prm.doc.split()))}")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="raybench", description=plain_text(__doc__.split("\n")[0]))
    p.add_argument("--version", action="version", version=f"raybench {_version()}")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("renderers", help="list registered renderers and their availability")
    s.add_argument("-v", "--verbose", action="store_true", help="also print each renderer's docstring")
    s.add_argument("--format", choices=["table", "json"], default="table",
                   help="json: name, module, available, reason, fix, detail per renderer")
    s.set_defaults(func=cmd_renderers)

    s = sub.add_parser("render", help="render one scene with one renderer to a PNG (+ linear .npy)")
    s.add_argument("--scene", required=True, help="generator name (cornell, blob, ...) or mesh/NFF file")
    s.add_argument("--renderer", default="oracle")
    s.add_argument("-o", "--output", type=Path, required=True, help="output PNG path")
    s.add_argument("--width", type=int)
    s.add_argument("--height", type=int)
    s.add_argument("--param", action="append", metavar="KEY=VALUE", help="renderer parameter (repeatable)")
    s.add_argument("--offset", default="scale-aware", choices=["scale-aware", "epsilon"],
                   help="shadow-ray origin offset method")
    s.add_argument("--max-decompressed-mb", metavar="MB", type=float,
                   help="the most a compressed mesh (.gz) may inflate to, in MB (default 1024)")
    s.set_defaults(func=cmd_render)

    for register in _EXTRA_COMMANDS:
        register(sub)
    return p


# Stage modules add their subcommands here (run, list, show, report, gate): each entry is a
# function(subparsers) that adds a parser and sets ``func``.
_EXTRA_COMMANDS: list = []


def _load_extra_commands() -> None:
    import importlib

    for mod in ("harness.cli.run", "harness.cli.suites", "harness.cli.warmup", "harness.cli.report",
                "harness.cli.gate", "harness.cli.history", "harness.cli.check", "harness.cli.targets"):
        try:
            m = importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name != mod:
                raise
            continue
        if m.register not in _EXTRA_COMMANDS:
            _EXTRA_COMMANDS.append(m.register)


def main(argv: list[str] | None = None) -> int:
    _load_extra_commands()
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"raybench: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("raybench: interrupted; results written so far are kept.", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
