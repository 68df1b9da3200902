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


def cmd_renderers(args) -> int:
    from rich.console import Console
    from rich.table import Table

    from harness import registry

    if args.format == "json":
        import dataclasses
        import json

        eps = registry.entry_point_table()
        print(json.dumps([dict(name=name, module=eps[name].value, **dataclasses.asdict(registry.probe(name)))
                          for name in registry.names()], indent=1))
        return 0
    table = Table(title="raybench renderers", show_lines=False)
    table.add_column("renderer", style="bold")
    table.add_column("status")
    table.add_column("module")
    for name in registry.names():
        avail = registry.probe(name)
        try:
            target = registry.entry_point_table()[name].value
        except KeyError:  # pragma: no cover - names() and entry_point_table() agree
            target = "?"
        style = "green" if avail.available else "yellow"
        table.add_row(name, f"[{style}]{avail.describe()}[/{style}]", target)
        if args.verbose:
            from rich.markup import escape

            table.add_row("", escape(_summary_and_params(registry, name)), "")
    Console(width=200 if not sys.stdout.isatty() else None).print(table)
    return 0


MAX_IMAGE_SIDE = 1 << 15  # 32768: a larger side is a typo, not an image (the rays alone would need GiBs)


def _check_size(flag: str, value: int | None) -> None:
    if value is not None and not 1 <= value <= MAX_IMAGE_SIDE:
        raise UserError(f"{flag} {value}: give a number of pixels from 1 to {MAX_IMAGE_SIDE}.")


def cmd_render(args) -> int:
    from harness import pipeline, registry
    from harness.cli.run import max_decompressed_bytes
    from harness.run import bounds
    from scenes import library

    _check_size("--width", args.width)
    _check_size("--height", args.height)
    if args.width and args.height:
        bounds.check_rays(args.width * args.height, f"--width {args.width} --height {args.height}")
    scene = library.from_spec(args.scene, width=args.width, height=args.height,
                              max_decompressed_bytes=max_decompressed_bytes(args))
    avail = registry.probe(args.renderer)
    if not avail.available:
        raise UserError(f"{args.renderer}: {avail.describe()}")
    renderer = registry.create(args.renderer, _parse_kv(args.param))
    info = renderer.build(scene)
    result = pipeline.render(scene, renderer, offset=args.offset)
    png, npy = pipeline.save_image(args.output, result.image)
    hits = int(result.hits.hit.sum())
    print(f"{scene.name}: {scene.n_triangles} triangles, {len(result.primary)} primary rays "
          f"({hits} hit), {len(result.shadows)} shadow rays ({int(result.occluded.sum())} occluded); "
          f"build {info.build_s:.3f} s -> {png} (+ linear {npy.name})")
    warning = scene.precision_warning()
    print(f"precision: {scene.degenerate_f32} triangles degenerate in float32, offset_extent "
          f"{scene.offset_to_extent():.3g}" + (f"; {warning}" if warning else ""))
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
    lines = [summary]
    for key, prm in cls.PARAMS.items():
        lines.append(f"  {key} ({prm.describe_expected()}, default {prm.default!r}): {' '.join(prm.doc.split())}")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="raybench", description=__doc__.split("\n")[0])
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
