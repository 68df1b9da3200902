"""Suite configuration: the YAML file ``raybench run`` reads, validated with pydantic.

Choices and reasons:
- Every model forbids extra keys (``extra="forbid"``), so a typo (``repeat:``) is a one-line
  error naming the YAML path, never a silently applied default; and every model is strict
  (``strict=True``): ``repeats: true`` is not 1, ``triangles: 1e11`` (a string to YAML) is not a
  number, ``warmup: "3"`` is not 3. The one coercion kept is an int where a number is asked.
- The file must be UTF-8 text (a byte-order mark is allowed) of at most ``MAX_SUITE_BYTES``;
  anything else is one line naming the offending byte, not a traceback.
- Errors are ``UserError`` with one line: ``configs/x.yaml: renderers[2].params.max_depth:
  expected int ≥ 0, got -1``. The YAML path is built from pydantic's error location.
- Renderer parameters are validated by the renderer's own ``PARAMS`` (through the registry),
  so the config knows no renderer. A list value is a sweep: every element is validated and the
  runner takes the cartesian product of all swept parameters.
- Relative scene file paths are resolved from the YAML file's folder (so a suite works from any
  working directory); the output folder is resolved from the working directory (results land
  where the user runs raybench, like asv's ``results_dir``).
- A scene file may name a ``fallback`` generator used when the file is absent, so a suite that
  prefers a real mesh still runs without it; the row's ``scene_source`` says which was used.
  Without a fallback a missing file is an error before anything runs.
- ``lod`` levels are fractions of the scene's own triangles rather than counts, so one list
  means the same on a dragon and a bunny; they exclude ``decimate`` (both would decimate, and
  which one names the levels would be a guess).
- A suite is a path or the name of a bundled suite (``quick``, ``paper``, ...: the YAML files of
  the package ``harness.suites``, which is the checkout's configs/ folder; see
  ``configs/__init__.py``). An existing file wins over a name, so a local ``quick`` file is
  never shadowed; anything else is an error listing the bundled names, never a guess.
- A meshes folder (``--meshes DIR`` or ``RAYBENCH_MESHES``) is where a relative scene file is
  looked for first, by its file name: the bundled suites name the real meshes relative to the
  checkout (``../../shared/meshes/...``), which means nothing inside site-packages. Looking the
  name up in one folder was chosen over rewriting paths by prefix, which would tie the rule to
  this checkout's layout.

Every key is documented in ``configs/README.md``.
"""
from __future__ import annotations

import os
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from harness.analyze.quality import DEFAULT_TOLERANCE
from harness.analyze.targets import NAME_RE, CellSelector, Target  # noqa: F401  (suite keys; defined beside their judge)
from harness.errors import UserError

MAX_SUITE_BYTES = 4 << 20  # a suite is a few kB; a larger file is not one (or a YAML bomb)
SUITES_PACKAGE = "harness.suites"  # the package data of configs/ (pyproject.toml maps it)
MESHES_ENV = "RAYBENCH_MESHES"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class Fallback(_Model):
    """Procedural stand-in used when a scene's ``file`` does not exist."""

    generator: str
    triangles: int | None = Field(default=None, ge=1)
    seed: int = 0
    params: dict[str, Any] = Field(default_factory=dict)


class SceneSpec(_Model):
    """One scene entry; ``decimate`` with several targets expands into one scene per target, and
    ``lod`` (fractions of the scene's triangles) into one scene per level of detail."""

    name: str = Field(pattern=NAME_RE)
    generator: str | None = None
    file: str | None = None
    triangles: int | None = Field(default=None, ge=1)
    seed: int = 0
    decimate: list[int] | None = None
    lod: list[float] | None = None
    fallback: Fallback | None = None
    params: dict[str, Any] = Field(default_factory=dict)

    @field_validator("decimate", mode="before")
    @classmethod
    def _one_or_list(cls, v):
        return [v] if isinstance(v, int) and not isinstance(v, bool) else v

    @field_validator("decimate")
    @classmethod
    def _positive(cls, v):
        if v is not None:
            if not v:
                raise ValueError("expected at least one triangle target")
            bad = [t for t in v if t < 1]
            if bad:
                raise ValueError(f"expected triangle targets ≥ 1, got {bad[0]}")
        return v

    @field_validator("lod")
    @classmethod
    def _fractions(cls, v):
        if v is not None:
            if not v:
                raise ValueError("expected at least one level, e.g. [1.0, 0.5, 0.25, 0.1, 0.05]")
            for f in v:
                if isinstance(f, bool) or not (0.0 < f <= 1.0):
                    raise ValueError(f"expected fractions of the scene's triangles, 0 < f ≤ 1, got {f!r}; "
                                     "write e.g. [1.0, 0.5, 0.25, 0.1, 0.05]")
            dup = next((f for i, f in enumerate(v) if f in v[:i]), None)
            if dup is not None:
                raise ValueError(f"level {dup!r} is listed twice; list each fraction once")
        return v

    @model_validator(mode="after")
    def _one_source(self):
        if (self.generator is None) == (self.file is None):
            raise ValueError("expected exactly one of 'generator' or 'file'")
        if self.file is not None and self.triangles is not None and self.decimate is not None:
            raise ValueError("for a file, 'triangles' means a decimation target; give 'triangles' or "
                             "'decimate', not both")
        if self.lod is not None and (self.decimate is not None or
                                     (self.file is not None and self.triangles is not None)):
            key = "decimate" if self.decimate is not None else "triangles"
            raise ValueError(f"'lod' and '{key}' both decimate the scene; give one of them (lod: "
                             "fractions of the full mesh, compared with its image)")
        if self.fallback is not None and self.file is None:
            raise ValueError("'fallback' only applies to a scene with 'file'")
        return self


class PrimaryRays(_Model):
    width: int = Field(default=512, ge=1)
    height: int = Field(default=512, ge=1)


RAY_SET_KINDS = ("vertices", "edges", "grazing", "random", "ao")  # harness.run.raysets.KINDS


class RaySetSpec(_Model):
    """One ray set besides the camera's rays (``harness.run.raysets`` documents the kinds)."""

    kind: Literal["vertices", "edges", "grazing", "random", "ao"]
    count: int = Field(ge=1)
    seed: int = 0


class RaySpec(_Model):
    primary: PrimaryRays = Field(default_factory=PrimaryRays)
    shadow: bool = True
    offset: Literal["scale-aware", "epsilon"] = "scale-aware"
    sets: list[RaySetSpec] = Field(default_factory=list)

    @model_validator(mode="after")
    def _one_per_kind(self):
        seen = set()
        for i, s in enumerate(self.sets):
            if s.kind in seen:
                raise ValueError(f"sets[{i}].kind: {s.kind!r} is listed twice; give each kind once "
                                 "(its cells are named by the kind in the ray_set column)")
            seen.add(s.kind)
        return self


def rays_key(rays: RaySpec) -> dict:
    """The ray settings as hashed into scene keys, cell ids and the suite hash. Without ray sets
    the ``sets`` key is left out, so suites that declare none keep the ids they always had
    (their stores, baselines and ``--resume`` stay valid)."""
    out = rays.model_dump(mode="json")
    if not out.get("sets"):
        out.pop("sets", None)
    return out


class RendererSpec(_Model):
    name: str
    params: dict[str, Any] = Field(default_factory=dict)
    max_triangles: int | None = Field(default=None, ge=1)
    timeout_s: float | None = Field(default=None, gt=0)  # overrides the suite's timeout_s
    scenes: list[str] | None = None  # only these scene entries (by name); default: every scene
    label: str | None = Field(default=None, pattern=NAME_RE)


# Suite keys added after stores and baselines recorded suite hashes, with their defaults:
# ``harness.run.runner.suite_hash`` leaves them out while they keep these values.
HASH_NEUTRAL_DEFAULTS: dict[str, Any] = {"tolerance": DEFAULT_TOLERANCE, "max_repeats": None, "targets": [],
                                         "sweep": None, "energy": True, "energy_min_s": 1.0}


class Suite(_Model):
    """A validated suite. ``base_dir`` is the YAML file's folder (scene paths resolve from it)."""

    suite: str = Field(pattern=NAME_RE)
    output: str | None = None
    repeats: int = Field(default=5, ge=1)
    warmup: int = Field(default=1, ge=0)
    timeout_s: float = Field(default=600.0, gt=0)
    build_repeats: int = Field(default=3, ge=1)
    measure: Literal["rounds", "cells"] = "rounds"
    settle_s: float = Field(default=0.1, ge=0)
    round_warmup: int = Field(default=1, ge=0)
    reference: str | None = "oracle"
    # Fraction of the rays whose hit/miss or occlusion may differ from the reference's before a
    # cell is ``wrong`` (harness.analyze.quality); ``none`` for suites that measure error.
    tolerance: float | None = Field(default=DEFAULT_TOLERANCE, ge=0, le=1)
    # Timed repeats a noisy cell may grow to (harness.analyze.quality); default 3 x repeats.
    max_repeats: int | None = Field(default=None, ge=1)
    # The FLIP (mean, against the full mesh's reference image) a level of detail may reach and
    # still count as good enough; the report names the coarsest level within it per scene.
    lod_flip_budget: float = Field(default=0.05, gt=0, le=1)
    # Energy per trace where the renderer's device has a readable counter (harness.run.energy):
    # read over back-to-back traces lasting at least energy_min_s; false skips it.
    energy: bool = True
    energy_min_s: float = Field(default=1.0, gt=0, le=60)
    scenes: list[SceneSpec] = Field(min_length=1)
    rays: RaySpec = Field(default_factory=RaySpec)
    renderers: list[RendererSpec] = Field(min_length=1)
    # The renderer parameter the suite sweeps, for the report (its sweep tables and charts);
    # unset, the report takes the one numeric parameter a renderer's cells vary.
    sweep: str | None = None
    # Ratios the suite's runs must reach, judged over runs by ``raybench targets``.
    targets: list[Target] = Field(default_factory=list)
    # Not YAML keys: filled by load_suite.
    base_dir: str = Field(default=".", exclude=True)
    source: str = Field(default="<dict>", exclude=True)
    meshes_dir: str | None = Field(default=None, exclude=True)
    max_decompressed_bytes: int | None = Field(default=None, exclude=True)  # --max-decompressed-mb

    @field_validator("tolerance", mode="before")
    @classmethod
    def _tolerance_none(cls, v):
        if isinstance(v, str) and v.strip().lower() == "none":
            return None
        if isinstance(v, bool):  # YAML ``yes``/``true`` is no fraction
            raise ValueError(f"expected a fraction of the rays (0..1) or none, got {v!r}")
        return v

    @model_validator(mode="after")
    def _repeat_cap(self):
        if self.max_repeats is not None and self.max_repeats < self.repeats:
            raise ValueError(f"max_repeats: {self.max_repeats} is below repeats ({self.repeats}); "
                             "give at least as many, or drop the key")
        return self

    @property
    def repeat_cap(self) -> int:
        """Timed repeats a noisy cell may grow to (``max_repeats``, default 3 x ``repeats``)."""
        return self.max_repeats if self.max_repeats is not None else 3 * self.repeats

    @model_validator(mode="after")
    def _unique_scene_names(self):
        seen = set()
        for i, s in enumerate(self.scenes):
            if s.name in seen:
                raise ValueError(f"scenes[{i}].name: {s.name!r} is used twice; scene names must be unique")
            seen.add(s.name)
        if self.sweep is not None and not any(isinstance(r.params.get(self.sweep), list) for r in self.renderers):
            raise ValueError(f"sweep: no renderer sweeps {self.sweep!r} (give a list of values in a "
                             f"renderer's params, e.g. params: {{{self.sweep}: [1, 2, 3]}})")
        names = set()
        for i, t in enumerate(self.targets):
            if t.name in names:
                raise ValueError(f"targets[{i}].name: {t.name!r} is used twice; target names must be unique")
            names.add(t.name)
            for side in ("numerator", "denominator"):
                scene = getattr(t, side).scene
                if scene is not None and scene not in seen:
                    raise ValueError(f"targets[{i}].{side}.scene: no scene named {scene!r} "
                                     f"(scenes: {', '.join(sorted(seen))})")
        for i, r in enumerate(self.renderers):
            for j, name in enumerate(r.scenes or []):
                if name not in seen:
                    raise ValueError(f"renderers[{i}].scenes[{j}]: no scene named {name!r} "
                                     f"(scenes: {', '.join(sorted(seen))})")
        return self

    def output_dir(self) -> Path:
        return Path(self.output or f"results/{self.suite}")


# --------------------------------------------------------------------------- errors


def _loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _pydantic_message(err: dict) -> str:
    kind, msg, value = err["type"], err["msg"], err.get("input")
    ctx = err.get("ctx") or {}
    if kind == "extra_forbidden":
        return "unknown key; remove it or check its spelling (see configs/README.md)"
    if kind == "missing":
        return "required key is missing"
    if kind in ("greater_than_equal", "greater_than", "less_than_equal", "less_than"):
        sym = {"greater_than_equal": "≥", "greater_than": ">", "less_than_equal": "≤",
               "less_than": "<"}[kind]
        bound = next(iter(ctx.values()), "?")
        kind_name = "int" if isinstance(bound, int) and not isinstance(bound, bool) else "a number"
        return f"expected {kind_name} {sym} {bound:g}, got {value!r}" if isinstance(bound, (int, float)) \
            else f"expected {kind_name} {sym} {bound}, got {value!r}"
    if kind.startswith("int_"):
        return f"expected int, got {value!r}"
    if kind.startswith("float_"):
        return f"expected number, got {value!r}"
    if kind.startswith("bool_"):
        return f"expected true or false, got {value!r}"
    if kind.startswith("string_pattern"):
        return f"expected a name of letters, digits and _.@+- (starting with a letter or digit), got {value!r}"
    if kind.startswith("string_"):
        return f"expected string, got {value!r}"
    if kind == "literal_error":
        return f"expected one of {ctx.get('expected', '?')}, got {value!r}"
    if kind in ("list_type", "dict_type", "model_type"):
        want = {"list_type": "a list", "dict_type": "a mapping", "model_type": "a mapping"}[kind]
        return f"expected {want}, got {value!r}"
    if kind == "too_short":
        return "expected at least one entry"
    if kind == "value_error":
        return msg.removeprefix("Value error, ")
    return f"{msg}, got {value!r}"


def _first_error(exc: ValidationError) -> tuple[str, str]:
    err = exc.errors()[0]
    # Union members appear in the location as their type names ("int", "list[int]"); drop them.
    loc = tuple(p for p in err["loc"] if not (isinstance(p, str) and ("[" in p or p in ("int", "str", "none"))))
    return _loc(loc), _pydantic_message(err)


# --------------------------------------------------------------------------- loading


def bundled_suites() -> dict[str, Path]:
    """Bundled suite name (the file stem: ``quick``, ``gpu_depth``) -> its YAML file, sorted."""
    root = resources.files(SUITES_PACKAGE)
    return {Path(p.name).stem: Path(os.fspath(p))
            for p in sorted(root.iterdir(), key=lambda p: p.name) if p.name.endswith(".yaml")}


def resolve_suite(spec: str | Path) -> Path:
    """The YAML file of ``spec``: an existing file, else a bundled suite of that name.

    ``quick`` and ``quick.yaml`` name the bundled file; ``gpu-depth`` (its ``suite:`` key) names
    ``gpu_depth.yaml``. Raises UserError listing the bundled names when neither matches.
    """
    path = Path(spec)
    if path.is_file():
        return path
    bundled = bundled_suites()
    name = path.name.removesuffix(".yaml").removesuffix(".yml") if path.parent == Path(".") else None
    if name is not None:
        if name in bundled:
            return bundled[name]
        if name.replace("-", "_") in bundled:
            return bundled[name.replace("-", "_")]
    names = ", ".join(bundled) or "none"
    raise UserError(f"{spec}: suite file not found, and not a bundled suite (bundled: {names}). "
                    "Give the path of a suite YAML, or one of those names (`raybench suites` lists them).")


def meshes_folder(meshes: str | Path | None = None, environ=None) -> Path | None:
    """The meshes folder: ``meshes`` (``--meshes``), else ``$RAYBENCH_MESHES``, else None."""
    environ = os.environ if environ is None else environ
    where = "--meshes"
    if meshes is None:
        meshes, where = environ.get(MESHES_ENV) or None, MESHES_ENV
    if meshes is None:
        return None
    folder = Path(meshes).expanduser()
    if not folder.is_dir():
        raise UserError(f"{where}={meshes}: not a folder. Point it at the folder that holds the mesh "
                        "files the suite names (e.g. dragon_res2.ply.gz), or unset it.")
    return folder.resolve()


def _read_yaml(path: Path) -> Any:
    try:
        size = path.stat().st_size
        if size > MAX_SUITE_BYTES:
            raise UserError(f"{path}: {size / 2**20:.1f} MiB is not a suite (at most {MAX_SUITE_BYTES >> 20} MiB "
                            "of YAML). Check the path.")
        raw = path.read_bytes()
    except FileNotFoundError:
        raise UserError(f"{path}: suite file not found. Check the path, or give the name of a bundled "
                        "suite (`raybench suites` lists them).") from None
    except OSError as exc:
        raise UserError(f"{path}: cannot read the suite ({exc.strerror}). Check the path and its "
                        "permissions.") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise UserError(f"{path}: line {line}: byte 0x{raw[exc.start]:02x} is not UTF-8 text. Save the suite "
                        "as UTF-8.") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "somewhere"
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise UserError(f"{path}: {where}: malformed YAML ({problem}). Fix the syntax at that line.") from None


def _validate_renderer_params(src: str, i: int, spec: RendererSpec) -> None:
    from harness import registry

    where = f"{src}: renderers[{i}]"
    # Imported here only after its probe's child imported it (an import that exits or crashes
    # must not end the validation); a plugin that does not import is recorded by the runner as
    # unavailable with the probe's reason, and its parameters cannot be checked without the class.
    cls = registry.load_probed(spec.name, where=where)
    if cls is None:
        return
    known = cls.PARAMS
    for key, value in spec.params.items():
        if key not in known:
            names = ", ".join(sorted(known)) or "none"
            raise UserError(f"{where}.params.{key}: unknown parameter of {spec.name} (known: {names}). "
                            "Check the spelling; `raybench renderers -v` lists each renderer's parameters.")
        values = value if isinstance(value, list) else [value]
        if not values:
            raise UserError(f"{where}.params.{key}: an empty list sweeps nothing; give at least one value.")
        for v in values:
            try:
                known[key].validate(v)
            except ValueError as exc:
                raise UserError(f"{where}.params.{key}: {exc}") from None


def _probe_renderers(suite: Suite) -> None:
    """Probe every registered renderer the suite names, side by side (each probe is a child
    process importing its backend; ``registry.probe`` caches them for the run that follows)."""
    from concurrent.futures import ThreadPoolExecutor

    from harness import registry

    known = set(registry.names())
    names = list(dict.fromkeys(r.name for r in suite.renderers if r.name in known))
    if len(names) > 1:
        with ThreadPoolExecutor(max_workers=min(8, len(names))) as pool:
            list(pool.map(registry.probe, names))


def _check_files(suite: Suite) -> None:
    """Every scene file exists (or has a fallback), is a regular file, and, when compressed,
    does not say it inflates past the cap (its gzip trailer; the loader enforces the cap while
    inflating, whatever the trailer says)."""
    from scenes import validate

    base = Path(suite.base_dir)
    cap = suite.max_decompressed_bytes or validate.DEFAULT_MAX_DECOMPRESSED_BYTES
    for i, s in enumerate(suite.scenes):
        if s.file is None:
            continue
        path = resolve_scene_file(suite, s.file)
        if path.exists() or path.is_symlink():
            try:
                validate.check_regular_file(path)
                _check_inflated_size(path, cap)
            except UserError as exc:
                raise UserError(f"{suite.source}: scenes[{i}].file: {exc}") from None
            continue
        if s.fallback is not None:
            continue
        if not path.exists():
            also = f" or in the meshes folder {suite.meshes_dir}" if suite.meshes_dir else ""
            raise UserError(
                f"{suite.source}: scenes[{i}].file: {path} not found (relative paths are resolved from "
                f"the YAML file's folder {base.resolve()}{also}). Fix the path, pass --meshes DIR "
                "(or set RAYBENCH_MESHES), or add a 'fallback' generator.")


def load_suite(source: str | Path | dict, base_dir: str | Path | None = None,
               meshes: str | Path | None = None, max_decompressed_bytes: int | None = None) -> Suite:
    """Validate a suite from a YAML path, a bundled suite name or an already parsed dict.

    ``base_dir`` (default: the YAML file's folder, or the working directory for a dict) is where
    relative scene file paths are resolved from; ``meshes`` (default ``$RAYBENCH_MESHES``) is a
    folder searched first for them by file name; ``max_decompressed_bytes`` caps what a
    compressed mesh may inflate to (default ``scenes.validate.DEFAULT_MAX_DECOMPRESSED_BYTES``).
    Raises UserError with one line on any mistake.
    """
    meshes_dir = meshes_folder(meshes)
    if isinstance(source, dict):
        data, src = source, "<suite dict>"
        base = Path(base_dir) if base_dir is not None else Path.cwd()
    else:
        path = resolve_suite(source)
        data, src = _read_yaml(path), str(path)
        base = Path(base_dir) if base_dir is not None else path.parent
    if not isinstance(data, dict):
        raise UserError(f"{src}: expected a mapping with keys suite, scenes, renderers, ..., got "
                        f"{type(data).__name__}. See configs/README.md.")
    try:
        suite = Suite(**data, base_dir=str(base), source=src,
                      meshes_dir=None if meshes_dir is None else str(meshes_dir),
                      max_decompressed_bytes=max_decompressed_bytes)
    except ValidationError as exc:
        loc, msg = _first_error(exc)
        raise UserError(f"{src}: {loc}: {msg}" if loc else f"{src}: {msg}") from None
    except TypeError as exc:  # keys that are not strings
        raise UserError(f"{src}: {exc}") from None
    if suite.reference is not None:
        from harness import registry

        if suite.reference not in registry.names():
            raise UserError(registry.unknown_message(suite.reference, where=f"{src}: reference"))
    _probe_renderers(suite)
    for i, r in enumerate(suite.renderers):
        _validate_renderer_params(src, i, r)
    _check_generators(suite)
    _check_files(suite)
    return suite


def _check_inflated_size(path: Path, cap: int) -> None:
    """UserError when a ``.gz`` file's trailer says it inflates past ``cap`` bytes (the trailer
    holds the size modulo 2**32 of the last member: a lower bound, good enough to stop before
    work; the loader's own cap is the guarantee)."""
    if not path.name.lower().endswith(".gz"):
        return
    size = path.stat().st_size
    if size < 18:
        return
    with open(path, "rb") as fh:
        fh.seek(-4, os.SEEK_END)
        inflated = int.from_bytes(fh.read(4), "little")
    if inflated > cap:
        raise UserError(f"{path}: inflates to {inflated / 2**20:,.0f} MiB (its gzip trailer), more than the cap "
                        f"on a compressed mesh ({cap / 2**20:,.0f} MiB). If the mesh is that large, raise the "
                        "cap with --max-decompressed-mb.")


def _check_generators(suite: Suite) -> None:
    """Every generator name and its parameters, checked before any cell runs (a misspelt
    generator would otherwise fail every cell of its scene and the run exit 0)."""
    from scenes import library

    for i, s in enumerate(suite.scenes):
        checks = []
        if s.generator is not None:
            checks.append((f"scenes[{i}].generator", s.generator, s.params, s.triangles))
        if s.fallback is not None:
            fb = s.fallback
            checks.append((f"scenes[{i}].fallback.generator", fb.generator, fb.params, fb.triangles))
        for where, name, params, triangles in checks:
            try:
                library.check_generator(name, params, triangles)
            except UserError as exc:
                raise UserError(f"{suite.source}: {where}: {exc}") from None


def resolve_scene_file(suite: Suite, file: str) -> Path:
    """Absolute path of scene ``file``: as given if absolute, else ``meshes_dir/<file name>`` when
    that exists, else relative to the suite's ``base_dir`` (which may not exist: fallbacks)."""
    p = Path(file)
    if p.is_absolute():
        return p
    if suite.meshes_dir is not None and (Path(suite.meshes_dir) / p.name).is_file():
        return Path(suite.meshes_dir) / p.name
    return (Path(suite.base_dir) / p).resolve()

