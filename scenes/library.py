"""One front door to every scene: generators by name, mesh/NFF files by path, decimation.

- `GENERATORS`: name -> function(**params) -> Scene (see `scenes.generators`).
- `build_scene(...)`: what a suite config describes (exactly one of ``generator`` or ``file``,
  plus ``triangles``, ``seed``, ``decimate``, resolution and generator parameters). Unknown
  names and parameters are one-line `UserError`s that list the valid ones; nothing falls back.
- `from_spec("cornell" | "blob:100000" | "path/to/mesh.ply")`: what the CLI's ``--scene`` takes.
  A spec names a generator when it is one of `GENERATORS` (optionally ``name:N`` with N the
  triangle count, or ``name:key=value,key=value``), otherwise a file path.
- `decimate(scene, target)`: quadric decimation (fast-simplification), so a user's own dragon
  gives the paper's tiny/small/medium/large variants.
- `level_of_detail(scene, fraction)`: the same decimation to a fraction of the scene's
  triangles; the camera and lights stay the full mesh's, so every level is seen from one view
  and its image can be compared pixel for pixel with the full mesh's.
"""
from __future__ import annotations

import inspect
from pathlib import Path

from scenes.errors import UserError
from scenes import generators, loaders
from scenes.decimate import decimate as _decimate
from scenes.model import Scene

GENERATORS = {
    "cornell": generators.cornell,
    "blob": generators.blob,
    "tetra": generators.tetra,
    "mount": generators.mount,
    "soup": generators.soup,
    "sphere": generators.sphere,
}

decimate = _decimate  # public name: library.decimate(scene, target)

# ``generator: "hardcase:NAME"`` names a case of ``scenes.hardcases`` (configs/hardcases.yaml):
# its scene, and to the harness its own ray set. Parsed here only (``hardcase_name``).
HARDCASE_PREFIX = "hardcase:"

__all__ = ["GENERATORS", "HARDCASE_PREFIX", "build_scene", "check_generator", "decimate", "fixed_triangles", "from_spec",
           "generator_params", "hardcase_name", "level_of_detail"]


def check_lod(fraction, where: str = "lod") -> float:
    """``fraction`` as a float in (0, 1]; a one-line UserError otherwise."""
    if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not (0.0 < fraction <= 1.0):
        raise UserError(f"{where}: expected a fraction of the scene's triangles, 0 < f ≤ 1, got "
                        f"{fraction!r}. Give e.g. 0.25 for a quarter of the triangles.")
    return float(fraction)


def level_of_detail(scene: Scene, fraction: float) -> Scene:
    """``scene`` decimated to ``round(fraction * n_triangles)`` triangles (within decimation's 2 %);
    ``fraction`` 1 returns ``scene`` itself. Camera, lights and name are kept."""
    fraction = check_lod(fraction, f"{scene.name}: lod")
    if fraction == 1.0:
        return scene
    target = max(1, int(round(fraction * scene.n_triangles)))
    return _decimate(scene, target).replace(name=scene.name)


def fixed_triangles(name: str) -> int | None:
    """The triangle count of a generator whose size is not a parameter (the Cornell box's 15
    quads), known without building it; None for the others."""
    if name == "cornell":
        from scenes.generators import CORNELL_TRIANGLES

        return CORNELL_TRIANGLES
    return None


def generator_params(name: str) -> list[str]:
    """Keyword parameters accepted by generator ``name``."""
    return list(inspect.signature(GENERATORS[name]).parameters)


def hardcase_name(generator: str | None) -> str | None:
    """NAME of a ``"hardcase:NAME"`` generator, else None."""
    g = generator or ""
    return g[len(HARDCASE_PREFIX):] if g.startswith(HARDCASE_PREFIX) else None


def check_generator(name: str, params: dict | None = None, triangles: int | None = None) -> None:
    """Raise a one-line UserError when generator ``name`` does not exist or does not take
    ``params`` / ``triangles``; builds nothing (a suite checks every scene before any cell runs)."""
    params = dict(params or {})
    case = hardcase_name(name)
    if case is not None:
        from scenes import hardcases

        if case not in hardcases.HARD_CASES:
            raise UserError(f"scene generator '{name}' names no hard case (known: "
                            f"{', '.join(HARDCASE_PREFIX + k for k in hardcases.HARD_CASES)}). Check the name.")
        extra = sorted(params) + (["triangles"] if triangles is not None else [])
        if extra:
            raise UserError(f"scene generator '{name}': a hard case takes no parameters (got "
                            f"{', '.join(extra)}). Remove them.")
        return
    if name not in GENERATORS:
        raise UserError(f"scene generator '{name}' is unknown (known: {', '.join(GENERATORS)}). "
                        f"Check the name, or give a mesh file instead.")
    accepted = generator_params(name)
    unknown = sorted(set(params) - set(accepted))
    if unknown:
        shown = ", ".join(p for p in accepted if p not in ("width", "height"))
        raise UserError(f"scene generator '{name}': unknown parameter(s) {', '.join(unknown)} "
                        f"(accepted: {shown}). Check the spelling.")
    if triangles is not None and "triangles" not in accepted:
        raise UserError(f"scene generator '{name}' has a fixed size and takes no "
                        f"'triangles' (got {triangles}). Remove it, or use 'decimate'.")


def _call_generator(name: str, params: dict) -> Scene:
    case = hardcase_name(name)
    check_generator(name, {k: v for k, v in params.items() if case is None or k not in ("width", "height")})
    if case is not None:
        from scenes import hardcases

        scene = hardcases.get_case(case).scene
        w, h = params.get("width"), params.get("height")
        if w is not None and h is not None:
            scene = scene.replace(camera=scene.camera.with_resolution(w, h))
        return scene
    return GENERATORS[name](**params)


def build_scene(name: str | None = None, generator: str | None = None, file: str | Path | None = None,
                triangles: int | None = None, seed: int = 0, base_dir: str | Path | None = None,
                decimate: int | None = None, width: int | None = None, height: int | None = None,
                lod: float | None = None, max_decompressed_bytes: int | None = None, **params) -> Scene:
    """Build one scene.

    name : scene name in results (default: the generator's or file's own name).
    generator : a key of `GENERATORS`; file : mesh/NFF path (exactly one of the two).
    triangles : requested triangle count (generators; for a file it means ``decimate=triangles``).
    seed : random seed for the generators that use one.
    base_dir : directory relative ``file`` paths are resolved from (a config's folder; default cwd).
    decimate : target triangle count for quadric decimation of the result.
    width, height : image size override (NFF files keep their view; only the resolution changes).
    lod : level of detail, a fraction 0 < lod ≤ 1 of the built scene's triangles (quadric
        decimation after the scene is built and framed, so the camera is the full mesh's).
    max_decompressed_bytes : cap on what a compressed mesh file may inflate to
        (``scenes.validate.DEFAULT_MAX_DECOMPRESSED_BYTES`` when None).
    params : further generator parameters (e.g. ``amplitude`` for blob, ``sf`` for tetra).
    """
    if (generator is None) == (file is None):
        raise UserError(f"scene{f' {name!r}' if name else ''}: give exactly one of 'generator' or "
                        f"'file' (got generator={generator!r}, file={file!r}).")
    if lod is not None and (decimate is not None or (file is not None and triangles is not None)):
        raise UserError(f"scene{f' {name!r}' if name else ''}: 'lod' and a decimation target both "
                        "decimate the scene. Give one of them.")
    if lod is not None:
        check_lod(lod, f"scene{f' {name!r}' if name else ''}: lod")
    if generator is not None:
        check_generator(generator, params, triangles)
        kw = dict(params)
        if hardcase_name(generator) is None:
            kw["seed"] = seed
            if triangles is not None:
                kw["triangles"] = triangles
        if width is not None:
            kw["width"] = width
        if height is not None:
            kw["height"] = height
        scene = _call_generator(generator, kw)
    else:
        if params:
            raise UserError(f"scene file {file}: unknown parameter(s) {', '.join(sorted(params))} "
                            f"(a file scene accepts name, triangles/decimate, width, height). Check the spelling.")
        if triangles is not None:
            # For a file, a triangle count can only be reached by decimation: same meaning.
            if decimate is not None and decimate != triangles:
                raise UserError(f"scene file {file}: triangles={triangles} and decimate={decimate} "
                                f"disagree. Give one of them.")
            decimate = triangles
        path = Path(file).expanduser()
        if not path.is_absolute():
            root = Path(base_dir) if base_dir is not None else Path.cwd()
            resolved = (root / path).resolve()
            if not resolved.exists():
                raise UserError(f"{resolved}: mesh file not found (given as '{file}'; relative paths "
                                f"are resolved from base_dir {root}). Check the path.")
            path = resolved
        scene = loaders.load_mesh(path, width=width, height=height, max_decompressed_bytes=max_decompressed_bytes)
    if decimate is not None:
        scene = _decimate(scene, decimate)
    if lod is not None:
        scene = level_of_detail(scene, lod)
    if name:
        scene = scene.replace(name=str(name))
    return scene


def _parse_value(text: str):
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def from_spec(spec: str, width: int | None = None, height: int | None = None,
              max_decompressed_bytes: int | None = None) -> Scene:
    """Scene from a CLI spec: ``cornell``, ``blob:100000``, ``tetra:sf=5`` or a file path."""
    spec = str(spec)
    head, sep, tail = spec.partition(":")
    if head in GENERATORS and not Path(spec).exists():
        params: dict = {}
        if sep:
            for item in tail.split(","):
                key, eq, val = item.partition("=")
                if eq:
                    params[key.strip()] = _parse_value(val.strip())
                else:
                    try:
                        params["triangles"] = int(item)
                    except ValueError:
                        raise UserError(f"--scene {spec}: expected '{head}:N' (triangle count) or "
                                        f"'{head}:key=value,...', got {item!r}.") from None
        triangles = params.pop("triangles", None)
        seed = params.pop("seed", 0)
        return build_scene(generator=head, triangles=triangles, seed=seed, width=width,
                           height=height, **params)
    if not loaders.is_mesh_path(spec) and not Path(spec).exists():
        raise UserError(f"--scene {spec}: neither a scene generator (known: {', '.join(GENERATORS)}) "
                        f"nor a mesh file ({', '.join(loaders.SUPPORTED_EXTENSIONS)}).")
    return loaders.load_mesh(spec, width=width, height=height, max_decompressed_bytes=max_decompressed_bytes)
