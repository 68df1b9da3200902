"""Suite validation: every mistake is one line naming the YAML path, the problem and the fix."""
import textwrap
from pathlib import Path

import pytest

from harness.run import config
from harness import registry
from harness.errors import UserError

PLUGINS = {"crashes": "tests.harness.plugins:Crashes", "hangs": "tests.harness.plugins:Hangs",
           "raises": "tests.harness.plugins:Raises"}


@pytest.fixture(autouse=True)
def plugins(monkeypatch):
    monkeypatch.setenv("RAYBENCH_EXTRA_RENDERERS", "")
    for name, target in PLUGINS.items():
        registry.register_extra(name, target)
    yield
    monkeypatch.delenv("RAYBENCH_EXTRA_RENDERERS")
    registry.entry_point_table.cache_clear()
    registry.probe.cache_clear()


def write(tmp_path: Path, text: str, name: str = "suite.yaml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


GOOD = """\
    suite: t
    reference: raises
    scenes:
      - {name: c, generator: cornell}
    renderers:
      - {name: raises, params: {depth: [1, 2]}}
    """


def error_of(path_or_dict, **kw) -> str:
    with pytest.raises(UserError) as info:
        config.load_suite(path_or_dict, **kw)
    msg = str(info.value)
    assert "\n" not in msg
    return msg


def test_good_suite_loads_with_defaults(tmp_path):
    suite = config.load_suite(write(tmp_path, GOOD))
    assert suite.suite == "t" and suite.repeats == 5 and suite.warmup == 1
    assert suite.rays.primary.width == 512 and suite.rays.shadow is True
    assert suite.output_dir() == Path("results/t")
    assert suite.base_dir == str(tmp_path)


def test_bad_param_value_names_yaml_path_and_expectation(tmp_path):
    path = write(tmp_path, GOOD.replace("depth: [1, 2]", "depth: [1, -1]"))
    assert error_of(path) == f"{path}: renderers[0].params.depth: expected int ≥ 0, got -1"


def test_bad_param_type(tmp_path):
    path = write(tmp_path, GOOD.replace("depth: [1, 2]", "depth: deep"))
    assert error_of(path) == f"{path}: renderers[0].params.depth: expected int ≥ 0, got 'deep'"


def test_unknown_param_lists_known_ones(tmp_path):
    path = write(tmp_path, GOOD.replace("depth: [1, 2]", "dpeth: 3"))
    msg = error_of(path)
    assert msg.startswith(f"{path}: renderers[0].params.dpeth: unknown parameter of raises (known: depth, message)")


def test_bad_suite_key_type(tmp_path):
    path = write(tmp_path, GOOD + "repeats: many\n")
    assert error_of(path) == f"{path}: repeats: expected int, got 'many'"


def test_negative_repeats(tmp_path):
    path = write(tmp_path, GOOD + "repeats: 0\n")
    assert error_of(path) == f"{path}: repeats: expected int ≥ 1, got 0"


def test_bad_float_bound(tmp_path):
    path = write(tmp_path, GOOD + "timeout_s: -1\n")
    assert error_of(path) == f"{path}: timeout_s: expected a number > 0, got -1"


def test_unknown_key_is_an_error_not_a_default(tmp_path):
    path = write(tmp_path, GOOD + "repeat: 3\n")
    msg = error_of(path)
    assert msg.startswith(f"{path}: repeat: unknown key")


def test_unknown_nested_key(tmp_path):
    path = write(tmp_path, GOOD.replace("generator: cornell}", "generator: cornell, seeed: 2}"))
    assert error_of(path).startswith(f"{path}: scenes[0].seeed: unknown key")


def test_unknown_renderer_lists_known_ones(tmp_path):
    path = write(tmp_path, GOOD + "  - {name: kd-gpu}\n")
    msg = error_of(path)
    assert msg.startswith(f"{path}: renderers[1]: renderer 'kd-gpu' is not registered (known: ")
    for name in ("crashes", "hangs", "raises"):
        assert name in msg


def test_unknown_reference_renderer(tmp_path):
    path = write(tmp_path, GOOD.replace("reference: raises", "reference: nope"))
    assert error_of(path).startswith(f"{path}: reference: renderer 'nope' is not registered (known: ")


def test_missing_mesh_names_resolved_path_and_base(tmp_path):
    (tmp_path / "configs").mkdir()
    path = write(tmp_path / "configs", GOOD.replace("generator: cornell}", "file: ../meshes/gone.ply}"))
    msg = error_of(path)
    resolved = (tmp_path / "meshes" / "gone.ply").resolve()
    assert msg.startswith(f"{path}: scenes[0].file: {resolved} not found (relative paths are resolved "
                          f"from the YAML file's folder {(tmp_path / 'configs').resolve()})")


def test_missing_mesh_with_fallback_is_fine(tmp_path):
    text = GOOD.replace("generator: cornell}",
                        "file: gone.ply, fallback: {generator: blob, triangles: 500}}")
    suite = config.load_suite(write(tmp_path, text))
    assert suite.scenes[0].fallback.generator == "blob"


def test_scene_needs_exactly_one_source(tmp_path):
    path = write(tmp_path, GOOD.replace("generator: cornell}", "generator: cornell, file: x.ply}"))
    assert error_of(path) == f"{path}: scenes[0]: expected exactly one of 'generator' or 'file'"


def test_malformed_yaml_is_one_line_with_line_number(tmp_path):
    path = write(tmp_path, "suite: t\nscenes:\n  - {name: c, generator: cornell\nrenderers: []\n")
    msg = error_of(path)
    assert msg.startswith(f"{path}: line ") and "malformed YAML" in msg


def test_yaml_that_is_not_a_mapping(tmp_path):
    path = write(tmp_path, "- just\n- a list\n")
    assert "expected a mapping" in error_of(path)


def test_missing_suite_file():
    assert "suite file not found" in error_of("nowhere/none.yaml")


def test_dict_suite_resolves_from_base_dir(tmp_path):
    (tmp_path / "m.ply").write_text("ply\n")
    d = {"suite": "d", "scenes": [{"name": "m", "file": "m.ply"}], "renderers": [{"name": "raises"}],
         "reference": None}
    suite = config.load_suite(d, base_dir=tmp_path)
    assert config.resolve_scene_file(suite, "m.ply") == (tmp_path / "m.ply").resolve()
    assert error_of(d).startswith("<suite dict>: scenes[0].file: ")


def test_duplicate_scene_names(tmp_path):
    path = write(tmp_path, GOOD.replace("  - {name: c, generator: cornell}",
                                        "  - {name: c, generator: cornell}\n      - {name: c, generator: tetra}"))
    assert "'c' is used twice" in error_of(path)


@pytest.mark.parametrize("name", ["quick", "paper", "scaling"])
def test_bundled_suites_validate(name):
    path = Path(__file__).resolve().parents[2] / "configs" / f"{name}.yaml"
    if not path.exists():
        pytest.skip(f"{path} not written yet")
    suite = config.load_suite(path)
    assert suite.suite == name


CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def test_quick_suite_runs_every_registered_renderer():
    """Every renderer raybench ships (its entry point in ``renderers/``); an installed third-party
    plugin (CI installs examples/grid-plugin) is not the bundled suite's business."""
    suite = config.load_suite(CONFIGS / "quick.yaml")
    listed = {r.name for r in suite.renderers}
    shipped = {n for n in registry.names() if registry.entry_point_table()[n].value.startswith("renderers.")}
    assert listed == shipped - set(PLUGINS)
    assert all(s.generator is not None for s in suite.scenes), "quick.yaml: procedural scenes only"


def test_paper_suite_works_without_shared_meshes(tmp_path):
    from harness.run import runner

    # From a folder with no ../../shared beside it, every dragon falls back to a blob of its size.
    suite = config.load_suite(CONFIGS / "paper.yaml", base_dir=tmp_path / "a" / "configs")
    plans = {p.name: p for p in runner.expand(suite).scenes}
    assert plans["cornell"].source == "generator:cornell"
    sizes = {name: p.build["triangles"] for name, p in plans.items() if name.startswith("dragon")}
    assert sizes == {"dragon-tiny": 11102, "dragon-small": 47794, "dragon-medium": 202520,
                     "dragon-large": 871414}
    assert all(plans[n].source == "fallback:blob" for n in sizes)


def test_paper_suite_uses_real_dragons_when_present():
    from harness.run import runner

    shared = CONFIGS.parent.parent / "shared" / "meshes" / "dragon_res4.ply.gz"
    if not shared.exists():
        pytest.skip(f"{shared} not here (the project must work without it)")
    plans = {p.name: p for p in runner.expand(config.load_suite(CONFIGS / "paper.yaml")).scenes}
    assert plans["dragon-tiny"].source == "file:../../shared/meshes/dragon_res4.ply.gz"
    assert plans["dragon-tiny"].build["file"] == str(shared.resolve())


@pytest.mark.parametrize("scene, message", [
    ({"name": "x", "generator": "blb"}, r"scenes\[0\]\.generator: scene generator 'blb' is unknown \(known: cornell"),
    ({"name": "x", "generator": "blob", "params": {"amplitud": 1}},
     r"scenes\[0\]\.generator: scene generator 'blob': unknown parameter\(s\) amplitud"),
    ({"name": "x", "generator": "hardcase:edges_cubes"}, r"names no hard case \(known: hardcase:edges_cube"),
    ({"name": "x", "file": "gone.ply", "fallback": {"generator": "blobby"}},
     r"scenes\[0\]\.fallback\.generator: scene generator 'blobby' is unknown"),
])
def test_generators_are_checked_before_anything_runs(scene, message):
    with pytest.raises(UserError, match=message):
        config.load_suite({"suite": "s", "scenes": [scene], "renderers": [{"name": "oracle"}]})


def test_misspelt_generator_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys):
    from harness import cli

    suite = tmp_path / "s.yaml"
    suite.write_text("suite: s\nscenes: [{name: a, generator: cornel}]\nrenderers: [{name: oracle}]\n")
    assert cli.main(["run", str(suite), "-q", "-o", str(tmp_path / "store")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "scene generator 'cornel' is unknown" in err
    assert not (tmp_path / "store").exists()


# --------------------------------------------------------------------------- bundled suites, meshes


def test_bundled_suites_are_the_configs_files():
    assert set(config.bundled_suites()) == {p.stem for p in CONFIGS.glob("*.yaml")}


@pytest.mark.parametrize("spec, stem", [("quick", "quick"), ("quick.yaml", "quick"), ("gpu-depth", "gpu_depth"),
                                        ("gpu_depth", "gpu_depth")])
def test_bundled_suite_is_found_by_name_from_any_folder(tmp_path, monkeypatch, spec, stem):
    monkeypatch.chdir(tmp_path)
    suite = config.load_suite(spec)
    assert Path(suite.source).read_text() == (CONFIGS / f"{stem}.yaml").read_text()


def test_an_existing_file_wins_over_a_bundled_name(tmp_path, monkeypatch):
    write(tmp_path, GOOD, name="quick")
    monkeypatch.chdir(tmp_path)
    assert config.load_suite("quick").suite == "t"


def test_unknown_suite_lists_the_bundled_names(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    names = ", ".join(sorted(p.stem for p in CONFIGS.glob("*.yaml")))
    for spec in ("nope", "configs/quick.yaml"):
        msg = error_of(spec)
        assert msg.startswith(f"{spec}: suite file not found, and not a bundled suite (bundled: {names}).")
        assert "`raybench suites`" in msg


def _paper_plans(tmp_path, **kw):
    from harness.run import runner

    suite = config.load_suite(CONFIGS / "paper.yaml", base_dir=tmp_path / "a" / "configs", **kw)
    return {p.name: p for p in runner.expand(suite).scenes}


def test_meshes_folder_is_searched_by_file_name(tmp_path, monkeypatch):
    monkeypatch.delenv(config.MESHES_ENV, raising=False)
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    (meshes / "dragon_res4.ply.gz").write_bytes(b"")  # planning checks existence; nothing is read
    plans = _paper_plans(tmp_path, meshes=meshes)
    assert plans["dragon-tiny"].source == "file:../../shared/meshes/dragon_res4.ply.gz"
    assert plans["dragon-tiny"].build["file"] == str(meshes.resolve() / "dragon_res4.ply.gz")
    assert plans["dragon-small"].source == "fallback:blob"  # not in the folder: the stand-in, as before
    monkeypatch.setenv(config.MESHES_ENV, str(meshes))
    assert _paper_plans(tmp_path)["dragon-tiny"].build["file"] == str(meshes.resolve() / "dragon_res4.ply.gz")


def test_meshes_folder_that_does_not_exist_is_an_error(tmp_path, monkeypatch):
    monkeypatch.delenv(config.MESHES_ENV, raising=False)
    assert error_of(CONFIGS / "quick.yaml", meshes=tmp_path / "nope").startswith(
        f"--meshes={tmp_path / 'nope'}: not a folder.")
    monkeypatch.setenv(config.MESHES_ENV, str(tmp_path / "nope"))
    assert error_of(CONFIGS / "quick.yaml").startswith(f"RAYBENCH_MESHES={tmp_path / 'nope'}: not a folder.")


def test_missing_file_without_fallback_mentions_the_meshes_folder(tmp_path, monkeypatch):
    monkeypatch.delenv(config.MESHES_ENV, raising=False)
    path = write(tmp_path, """\
        suite: t
        reference: null
        scenes:
          - {name: m, file: ../meshes/bunny.ply}
        renderers:
          - {name: raises}
        """)
    msg = error_of(path, meshes=tmp_path)
    assert f"or in the meshes folder {tmp_path.resolve()}" in msg and "--meshes DIR" in msg


@pytest.mark.parametrize("sets, message", [
    ([{"kind": "vertex", "count": 10}],
     r"^<suite dict>: rays\.sets\[0\]\.kind: expected one of 'vertices', 'edges', 'grazing', 'random' or 'ao', got 'vertex'$"),
    ([{"kind": "edges", "count": 0}], r"^<suite dict>: rays\.sets\[0\]\.count: expected int ≥ 1, got 0$"),
    ([{"kind": "edges", "count": 10}, {"kind": "random"}], r"rays\.sets\[1\]\.count: required key is missing"),
    ([{"kind": "edges", "count": 10}, {"kind": "edges", "count": 5, "seed": 2}],
     r"rays: sets\[1\]\.kind: 'edges' is listed twice; give each kind once"),
    ([{"kind": "edges", "count": 10, "seeds": 2}], r"rays\.sets\[0\]\.seeds: unknown key"),
])
def test_ray_set_mistakes_are_one_line_errors(sets, message):
    with pytest.raises(UserError, match=message):
        config.load_suite({"suite": "s", "scenes": [{"name": "x", "generator": "tetra", "triangles": 16}],
                           "rays": {"sets": sets}, "renderers": [{"name": "oracle"}]})


def test_suite_without_ray_sets_keeps_its_hash_and_cell_ids():
    """Ray sets are a new key: a suite that declares none must hash (suite, scenes, cells) as
    before it existed, or every stored run and --resume would stop matching."""
    import yaml

    from harness.run import runner

    suite = config.load_suite(CONFIGS / "quick.yaml")
    dump = suite.model_dump(mode="json")
    assert dump["rays"].pop("sets") == []
    for key, default in config.HASH_NEUTRAL_DEFAULTS.items():  # keys added later, at their defaults
        assert dump.pop(key, default) == default
    assert runner.suite_hash(suite) == runner._hash(dump, 64)
    with_sets = config.load_suite(dict(yaml.safe_load((CONFIGS / "quick.yaml").read_text()),
                                       rays={"primary": {"width": 128, "height": 128},
                                             "sets": [{"kind": "edges", "count": 5}]}))
    assert runner.suite_hash(with_sets) != runner.suite_hash(suite)
