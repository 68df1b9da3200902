"""Tests of harness/publish/ (report, charts, paper_data) and the report CLI, on
small synthetic stores written through harness.store.results (the runner's own writer)."""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from harness.publish import charts, paper_data, report
from harness.store import results
from harness.cli import main as cli_main
from harness.errors import UserError

PIXELS = 64 * 64


def _png(path: Path, seed: int) -> None:
    import matplotlib.image

    rng = np.random.default_rng(seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    matplotlib.image.imsave(path, rng.random((8, 8, 3)))


def _row(run_id, machine, scene, triangles, renderer, params, status="ok", **values):
    row = {"suite": "synthetic", "scene": scene, "triangles": triangles, "renderer": renderer,
           "params": json.dumps(params, sort_keys=True), "status": status, "run_id": run_id,
           "machine": machine, "device": "cpu", "role": values.pop("role", "cell"),
           "cell_id": f"{scene}|{renderer}|{json.dumps(params, sort_keys=True)}", "width": 64, "height": 64,
           "rays": PIXELS, "shadow_rays": PIXELS // 2, "error": values.pop("error", "")}
    row.update(values)
    return row


def _ok(run_id, machine, scene, n, renderer, params, trace_s, store, seed, **extra):
    img, flip = f"images/{seed}.png", f"images/{seed}_flip.png"
    _png(store / img, seed)
    _png(store / flip, seed + 1000)
    values = dict(build_s=1e-6 * n, trace_s=trace_s, render_s=trace_s * 1.5,
                  mrays_per_s=(PIXELS * 1.5) / trace_s / 1e6, accel_bytes=40 * n, nodes_per_ray=10.0,
                  tris_per_ray=3.0, hit_mismatch=0, t_rel_p99=1e-7, occ_mismatch=0, psnr=60.0,
                  flip_mean=0.001, image=img, flip_map=flip)
    values.update(extra)
    return _row(run_id, machine, scene, n, renderer, params, **values)


SCENES = [("cornell", 36), ("dragon_res4", 11_102), ("blob-100000", 100_000)]


def make_store(root: Path, machine: str = "Test CPU x2", run_id: str = "run1", speed: float = 1.0,
               cpu_model: str = "Test CPU 9000", scenes=SCENES, depths=range(1, 16),
               opencl_devices=(), gpus=()) -> Path:
    """A store with every status, a kd-cpu max_depth sweep and a naive renderer whose trace time
    is exactly proportional to N (so its fitted slope is 1)."""
    rows, seed = [], abs(hash((machine, run_id))) % 10_000 * 100
    for scene, n in scenes:
        seed += 10
        rows.append(_ok(run_id, machine, scene, n, "oracle", {}, 2e-7 * n * speed, root, seed, role="reference"))
        rows.append(_ok(run_id, machine, scene, n, "naive", {}, 1e-7 * n * speed, root, seed + 1))
        rows.append(_ok(run_id, machine, scene, n, "embree", {}, 1e-4 * np.log2(n + 1) * speed, root, seed + 2,
                        hit_mismatch=2, flip_mean=0.002, device="embreex 4.4",
                        notes="counters unsupported: nodes_per_ray is null"))
        for depth in depths:
            t = 1e-3 * (1 + (depth - 8) ** 2 / 10) * speed * np.log10(n + 10)
            rows.append(_ok(run_id, machine, scene, n, "kd-cpu", {"split": "median", "max_depth": depth},
                            t, root, seed + 3 if depth == 8 else seed + 3, hit_mismatch=depth % 3))
        rows.append(_row(run_id, machine, scene, n, "opencl", {}, status="unavailable",
                         error="opencl: unavailable: no OpenCL platform found; install pocl-opencl-icd."))
    (s0, n0), (s1, n1), (s2, n2) = (list(scenes) * 3)[:3]
    rows.append(_row(run_id, machine, s0, n0, "opencl-kd", {}, status="failed",
                     error="ValueError: kernel build failed (CL_BUILD_PROGRAM_FAILURE)",
                     stderr_tail="Traceback ...\nValueError: kernel build failed"))
    rows.append(_row(run_id, machine, s1, n1, "opencl-kd", {}, status="timeout",
                     error="timed out after 600 s"))
    rows.append(_row(run_id, machine, s2, n2, "mitsuba", {}, status="skipped",
                     error="skipped: mitsuba not installed"))
    results.append(root, rows)
    results.write_run(root, run_id, {"label": machine, "cpu_model": cpu_model, "cores": 2,
                                     "os": "Linux-test", "packages": {"numpy": np.__version__},
                                     "git_commit": "abc123", "opencl_devices": list(opencl_devices), "gpus": list(gpus),
                                     "suite": "synthetic", "suite_hash": "deadbeef"})
    return root


@pytest.fixture(scope="module")
def one_report(tmp_path_factory):
    base = tmp_path_factory.mktemp("report")
    store = make_store(base / "results" / "synthetic")
    # Through the CLI, so `raybench report RESULTS -o DIR` itself is what the tests below check.
    assert cli_main(["report", str(store), "-o", str(base / "out")]) == 0
    index = base / "out" / "index.html"
    return index, index.read_text(encoding="utf-8"), (index.parent / "README.md").read_text(encoding="utf-8")


def test_report_writes_html_markdown_charts_and_images(one_report):
    index, html, md = one_report
    out = index.parent
    for name in ("depth_sweep", "time_vs_triangles", "build_vs_triangles", "throughput",
                 "speed_vs_hit_mismatch", "speed_vs_flip_mean"):
        assert (out / "charts" / f"{name}.png").stat().st_size > 1000, name
        assert (out / "charts" / f"{name}.svg").exists(), name
        # index.html embeds the PNG (data URI) and links the SVG beside it; README.md links both
        assert f"charts/{name}.svg" in html and f"charts/{name}.png" in md
    assert list((out / "images").glob("*.png"))


def test_republishing_from_a_store_without_images_keeps_the_published_ones(tmp_path):
    store = make_store(tmp_path / "s", scenes=SCENES[:1], depths=[8])
    out = tmp_path / "out"
    report.build_report([store], out)
    first = sorted(p.name for p in (out / "images").glob("*.png"))
    assert first
    # One image the previous report wrote and this one will not (listed in its manifest), and one
    # somebody else put there: the first goes, the second is not the report's to remove.
    manifest = json.loads((out / report.MANIFEST).read_text())
    (out / "images" / "stale_image.png").write_bytes(b"written by an earlier report, linked by no cell now")
    (out / report.MANIFEST).write_text(json.dumps(dict(manifest, files=manifest["files"] + ["images/stale_image.png"])))
    (out / "images" / "holiday.jpg").write_bytes(b"somebody's photo")
    for png in store.rglob("*.png"):  # a published store ships without its images
        png.unlink()
    report.build_report([store], out)
    assert sorted(p.name for p in (out / "images").glob("*.png")) == first
    assert (out / "images" / "holiday.jpg").read_bytes() == b"somebody's photo"
    assert "images/stale_image.png" not in json.loads((out / report.MANIFEST).read_text())["files"]
    html = (out / "index.html").read_text(encoding="utf-8")
    md = (out / "README.md").read_text(encoding="utf-8")
    # the published images are reused: README.md links them, index.html embeds them
    assert f"images/{first[0]}" in md and "not found in" not in html and "data:image/png;base64," in html
    assert not (out / ".images-published").exists()
    # Without a published copy either, the tile says what is missing instead of linking nothing.
    report.build_report([store], tmp_path / "fresh")
    assert "not found in" in (tmp_path / "fresh" / "index.html").read_text(encoding="utf-8")


def test_a_report_failing_while_it_copies_images_keeps_the_published_ones(tmp_path, monkeypatch):
    store = make_store(tmp_path / "s", scenes=SCENES[:1], depths=[8])
    out = tmp_path / "out"
    report.build_report([store], out)
    first = sorted(p.name for p in (out / "images").glob("*.png"))
    for png in store.rglob("*.png"):  # a published store ships without its images
        png.unlink()

    def half_copied(df, machines, out_dir, published):
        (out_dir / "images").mkdir()
        (out_dir / "images" / "half.png").write_bytes(b"a copy cut short")
        raise RuntimeError("disk full")

    monkeypatch.setattr(report, "image_grids", half_copied)
    with pytest.raises(RuntimeError, match="disk full"):
        report.build_report([store], out)
    assert sorted(p.name for p in (out / "images").glob("*.png")) == first
    assert not (out / ".images-published").exists()
    monkeypatch.undo()
    report.build_report([store], out)  # and the next report still finds them
    assert sorted(p.name for p in (out / "images").glob("*.png")) == first


def test_report_shows_every_status_with_its_error(one_report):
    _, html, md = one_report
    for text in ("unavailable", "failed", "timeout", "skipped",
                 "kernel build failed (CL_BUILD_PROGRAM_FAILURE)", "timed out after 600 s",
                 "no OpenCL platform found"):
        assert text in html, text
        assert text in md, text
    assert "Cells that did not run ok (6)" in md  # 3 unavailable + failed + timeout + skipped


def test_report_shows_cell_notes_and_devices(one_report):
    _, html, md = one_report
    assert "note: counters unsupported: nodes_per_ray is null" in md and "counters unsupported" in html
    devices = md.split("### Where each renderer ran")[1].split("###")[0]
    assert re.search(r"^\| embree \| embreex 4\.4 \|", devices, re.M), devices


def _md_table(md: str, heading: str) -> dict[str, dict[str, str]]:
    """The first Markdown table after ``heading``: {first cell: {column header: cell}}."""
    lines = [ln for ln in md.split(heading, 1)[1].split("\n### ", 1)[0].splitlines() if ln.startswith("|")]
    cells = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in lines]
    header, body = cells[0], cells[2:]
    return {row[0]: dict(zip(header, row)) for row in body}


def test_report_puts_paper_numbers_beside_ours(one_report):
    _, html, md = one_report
    # The paper's numbers in their own cells: Table 1, Tiny Dragon at depth 7 = 143 ms; Table 2,
    # Naive on the Small Dragon 2,832,750 ms and KD-tree on the Large Dragon 1,115,250 ms.
    t1 = _md_table(md, "### Table 1")
    assert t1["7"]["dragon_res4 (11,102 tris) ≙ Tiny Dragon · paper ms"] == "143", t1["7"]
    assert t1["15"]["Medium Dragon (paper only) · paper ms"] == "12,923", t1["15"]
    t2 = _md_table(md, "### Table 2")
    assert t2["naive"]["Small Dragon (paper only) · paper ms"] == "2,832,750", t2["naive"]
    assert t2["kd-cpu best max_depth"]["Large Dragon (paper only) · paper ms"] == "1,115,250"
    assert t2["naive"]["paper's row"] == "Naive" and t2["opencl-kd"]["paper's row"] == "GPU + KD-tree"
    assert "dragon_res4 (11,102 tris) ≙ Tiny Dragon" in md
    assert "Medium Dragon (paper only)" in md
    assert "Table 1: render time by KD-tree max depth — kd-cpu" in md
    table1 = md.split("### Table 1")[1].split("### ")[0]
    # our depth-7 row on cornell: render_s * 1000 of the synthetic value
    t7 = 1e-3 * (1 + 1 / 10) * np.log10(36 + 10) * 1.5 * 1000
    assert re.search(r"^\| 7 \| 62 \| " + re.escape(report.fmt(t7)) + r" \|", table1, re.M), table1
    table2 = md.split("### Table 2")[1].split("### ")[0]
    assert "kd-cpu best max_depth" in table2 and "@d8" in table2


def test_report_lists_machine_versions_and_suite(one_report):
    _, html, md = one_report
    for text in ("Test CPU 9000", "synthetic", "deadbeef", "abc123", np.__version__):
        assert text in html and text in md, text


def test_slope_fit_is_exact_on_linear_data():
    n = np.array([10, 100, 1000, 10_000, 100_000])
    fit = charts.fit_loglog(n, 3.5e-6 * n)
    assert fit.slope == pytest.approx(1.0, abs=1e-9)
    assert charts.fit_loglog(n, 2.0 * np.sqrt(n)).slope == pytest.approx(0.5, abs=1e-9)
    assert charts.fit_loglog([5, 5], [1, 2]) is None


def test_report_labels_naive_slope_one(one_report):
    _, _, md = one_report
    slopes = md.split("### Fitted slopes: trace time per ray against N")[1].split("###")[0]
    assert re.search(r"^\| naive \| Test CPU x2 \| 1\.00 \| 3 \|", slopes, re.M), slopes


def test_pareto_front_marks_undominated_points():
    speed = [10, 5, 8, 1]
    error = [0.1, 0.0, 0.1, 0.5]
    assert charts.pareto_front(speed, error).tolist() == [True, True, False, False]


def test_merged_stores_from_two_machines_get_one_column_group_each(tmp_path):
    small = dict(scenes=SCENES[:2], depths=range(1, 5))
    a = make_store(tmp_path / "a", machine="Alpha CPU x2", run_id="ra", cpu_model="Alpha CPU", **small)
    b = make_store(tmp_path / "b", machine="Beta CPU x64", run_id="rb", speed=0.1, cpu_model="Beta CPU", **small)
    index = report.build_report([a, b], tmp_path / "out")
    html = index.read_text(encoding="utf-8")
    md = (tmp_path / "out" / "README.md").read_text(encoding="utf-8")
    main = md.split("### Speed, memory and work per ray")[1].split("###")[0]
    header = main.splitlines()[4]
    assert header.count("Alpha CPU x2 · traverse Mrays/s") == 1 and header.count("Beta CPU x64 · traverse Mrays/s") == 1
    n = len(report.MAIN_COLUMNS)
    assert re.search(rf'<th colspan="{n}" class="group">Alpha CPU x2</th>', html)
    assert re.search(rf'<th colspan="{n}" class="group">Beta CPU x64</th>', html)
    assert "Alpha CPU" in md and "Beta CPU" in md


def test_same_cpu_with_a_gpu_is_another_machine_named_by_its_gpu(tmp_path):
    small = dict(scenes=SCENES[:1], depths=range(1, 2))
    a = make_store(tmp_path / "a", machine="Xeon x16", run_id="ra",
                   opencl_devices=["Portable Computing Language: cpu-haswell-Xeon"], **small)
    b = make_store(tmp_path / "b", machine="Xeon x16", run_id="rb", speed=0.1,
                   opencl_devices=["Portable Computing Language: cpu-haswell-Xeon",
                                   "NVIDIA CUDA: NVIDIA H100 80GB HBM3"], **small)
    report.build_report([a, b], tmp_path / "out")
    md = (tmp_path / "out" / "README.md").read_text(encoding="utf-8")
    header = md.split("### Speed, memory and work per ray")[1].split("###")[0].splitlines()[4]
    assert "| Xeon x16 · traverse Mrays/s |" in header and "| Xeon x16 + NVIDIA H100 80GB HBM3 · traverse Mrays/s |" in header


def test_gpus_from_nvidia_smi_name_the_machine_once_with_their_count(tmp_path):
    small = dict(scenes=SCENES[:1], depths=range(1, 2))
    a = make_store(tmp_path / "a", machine="Xeon x128", run_id="ra",
                   gpus=["NVIDIA H100 80GB HBM3, 550.54.15, 81559 MiB"] * 8,
                   opencl_devices=["NVIDIA CUDA: NVIDIA H100 80GB HBM3"] * 8, **small)
    report.build_report([a], tmp_path / "out")
    md = (tmp_path / "out" / "README.md").read_text(encoding="utf-8")
    assert "machine(s): Xeon x128 + 8x NVIDIA H100 80GB HBM3." in md
    assert "550.54.15" in md  # the machines table keeps nvidia-smi's full line


def test_copied_store_with_the_same_run_id_keeps_its_own_run(tmp_path):
    small = dict(scenes=SCENES[:1], depths=range(1, 2))
    a = make_store(tmp_path / "a", machine="Xeon x16", run_id="same", **small)
    b = make_store(tmp_path / "b", machine="Xeon x16", run_id="same", speed=0.1,
                   opencl_devices=["NVIDIA CUDA: NVIDIA H100 80GB HBM3"], **small)
    report.build_report([str(a) + "/", b], tmp_path / "out")
    md = (tmp_path / "out" / "README.md").read_text(encoding="utf-8")
    header = md.split("### Speed, memory and work per ray")[1].split("###")[0].splitlines()[4]
    assert "| Xeon x16 · traverse Mrays/s |" in header and "| Xeon x16 + NVIDIA H100 80GB HBM3 · traverse Mrays/s |" in header


def test_missing_store_is_a_one_line_user_error(tmp_path):
    with pytest.raises(UserError, match=r"no cells\.parquet found; run raybench run <suite> first"):
        report.build_report([tmp_path / "nothing"], tmp_path / "out")


def test_empty_store_is_a_user_error(tmp_path):
    store = make_store(tmp_path / "s")
    df = results.load(store).iloc[0:0]
    df.to_parquet(store / "cells.parquet")
    with pytest.raises(UserError, match="has no cells"):
        report.build_report([store], tmp_path / "out")


def test_cli_report_missing_store_exits_2_with_one_line(tmp_path, capsys):
    assert cli_main(["report", str(tmp_path / "x"), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no cells.parquet found" in err


def test_html_is_self_contained(one_report):
    index, html, md = one_report
    refs = re.findall(r"""(?:src|href)\s*=\s*["']([^"'#]+)["']""", html)
    assert refs
    assert any(ref.startswith("data:image/png;base64,") for ref in refs)  # charts and images embedded
    for ref in refs:
        if ref.startswith("data:image/"):
            continue
        assert not re.match(r"[a-z]+:", ref) and not ref.startswith("/"), ref
        assert (index.parent / ref).is_file(), ref
    assert "http://" not in html and "https://" not in html
    assert "url(" not in html and "<link" not in html and "@import" not in html  # CSS stays inline
    md_refs = re.findall(r"\]\(([^)]+)\)", md) + re.findall(r'<img src="([^"]+)"', md)
    assert any("images/" in r for r in md_refs) and any("charts/" in r for r in md_refs)
    for ref in md_refs:
        assert (index.parent / ref).is_file(), ref


def test_html_escapes_cell_text(tmp_path):
    store = tmp_path / "s"
    results.append(store, [_row("r", "M x1", "cornell", 36, "naive", {}, status="failed",
                                error="<script>alert(1)</script>")])
    html = report.build_report([store], tmp_path / "out").read_text(encoding="utf-8")
    assert "<script>alert(1)</script>" not in html and "&lt;script&gt;alert(1)&lt;/script&gt;" in html


def test_store_without_sweep_or_sizes_skips_charts_with_a_note(tmp_path):
    store = tmp_path / "s"
    results.append(store, [_ok("r", "M x1", "cornell", 36, "naive", {}, 1e-3, store, 1)])
    html = report.build_report([store], tmp_path / "out").read_text(encoding="utf-8")
    assert "Skipped: no renderer was run with a max_depth sweep" in html
    assert "Skipped: needs ok cells with trace times at two or more triangle counts" in html
    assert "run the paper suite to fill this table" in html


@pytest.mark.parametrize("scene,triangles,expected", [
    ("cornell", 36, "Cornell Box"), ("cornell_box", 36, "Cornell Box"),
    ("dragon_res4", 11_102, "Tiny Dragon"), ("dragon_res3", None, "Small Dragon"),
    ("dragon_res2", 202_520, "Medium Dragon"), ("dragon-11k", 11_000, "Tiny Dragon"),
    ("dragon-50000", 50_000, "Small Dragon"), ("dragon_large", None, "Large Dragon"),
    ("dragon-3000", 3_000, None), ("bunny", 69_451, None), ("blob-100000", 100_000, None),
])
def test_paper_scene_mapping(scene, triangles, expected):
    assert paper_data.paper_scene(scene, triangles) == expected


def test_paper_tables_are_transcribed_completely():
    assert sorted(paper_data.TABLE1_MS) == list(range(1, 16))
    assert all(set(row) == set(paper_data.TABLE1_SCENES) for row in paper_data.TABLE1_MS.values())
    assert paper_data.TABLE1_MS[8]["Medium Dragon"] == 2208.0
    assert set(paper_data.TABLE2_MS) == set(paper_data.RENDERER_ROWS.values())
    assert paper_data.TABLE2_MS["Naive"]["Medium Dragon"] is None
    assert paper_data.TABLE2_MS["GPU + KD-tree"]["Large Dragon"] == 10234.0


def test_stand_in_scene_is_labelled_as_such(tmp_path):
    store = tmp_path / "s"
    results.append(store, [_ok("r", "M x1", "dragon-large", 871_414, "naive", {}, 1.0, store, 7,
                               scene_source="fallback:blob")])
    md = report.build_report([store], tmp_path / "out").with_name("README.md").read_text(encoding="utf-8")
    assert "dragon-large (871,414 tris) [stand-in: blob] ≙ Large Dragon" in md


@pytest.mark.parametrize("label,base", [
    ("kd-cpu[split=median,max_depth=8]", "kd-cpu[split=median]"),
    ("opencl-kd[max_depth=2]", "opencl-kd"),
    ("kd-cpu[split=sah]", "kd-cpu[split=sah]"),
    ("mine", "mine"),
])
def test_runner_labels_lose_only_max_depth_in_the_sweep_name(label, base):
    assert report._strip_sweep(label) == base


def test_two_suites_with_the_same_scene_names_are_kept_apart(tmp_path):
    a, b = tmp_path / "quick", tmp_path / "paper"
    results.append(a, [_ok("r1", "M x1", "cornell", 36, "naive", {}, 1e-3, a, 1)])
    row = _ok("r2", "M x1", "cornell", 36, "naive", {}, 5e-3, b, 2)
    row.update(suite="paper", width=500, height=500)
    results.append(b, [row])
    md = report.build_report([a, b], tmp_path / "out").with_name("README.md").read_text(encoding="utf-8")
    main = md.split("### Speed, memory and work per ray")[1].split("###")[0]
    assert "| cornell (synthetic) | 36 | naive |" in main and "| cornell (paper) | 36 | naive |" in main
    assert "cornell (paper) (36 tris) ≙ Cornell Box" in md


def test_one_label_on_two_parameter_sets_keeps_both_rows(tmp_path):
    store = tmp_path / "s"
    results.append(store, [_ok("r", "M x1", "cornell", 36, "kd-cpu", {"split": s}, 1e-3, store, i, label="mine")
                           for i, s in enumerate(("median", "sah"))])
    md = report.build_report([store], tmp_path / "out").with_name("README.md").read_text(encoding="utf-8")
    main = md.split("### Speed, memory and work per ray")[1].split("###")[0]
    assert "| cornell | 36 | mine #1 |" in main and "| cornell | 36 | mine #2 |" in main


def test_long_labels_get_distinct_image_files(tmp_path):
    store = tmp_path / "s"
    long = "a-very-long-renderer-label-that-runs-past-the-slug-limit-of-sixty-characters"
    results.append(store, [_ok("r", "M x1", "cornell", 36, "naive", {"k": i}, 1e-3, store, i, label=f"{long}-{i}")
                           for i in range(2)])
    html = report.build_report([store], tmp_path / "out", linked=True).read_text(encoding="utf-8")
    srcs = re.findall(r'<img src="(images/[^"]+)"', html)
    assert len(srcs) == 4 and len(set(srcs)) == 4, srcs


def test_cli_report_defaults_to_reports_slash_store_name(tmp_path, monkeypatch):
    store = tmp_path / "results" / "tiny"
    results.append(store, [_row("r", "M x1", "cornell", 36, "naive", {}, status="skipped", error="skipped")])
    monkeypatch.chdir(tmp_path)
    assert cli_main(["report", "results/tiny"]) == 0
    assert (tmp_path / "reports" / "tiny" / "index.html").is_file()


def test_report_reads_the_checked_in_schema_0_store(tmp_path):
    old = Path(__file__).resolve().parents[1] / "data" / "old_store"
    if not (old / "cells.parquet").exists():
        pytest.skip(f"{old} is not in this checkout")
    md = report.build_report([old], tmp_path / "out").with_name("README.md").read_text(encoding="utf-8")
    assert "3 cells (2 ok, 1 skipped)" in md


def _set_rows(root: Path, closed: bool = False) -> list[dict]:
    """kd-cpu fast and robust and embree on two ray sets of one scene, with known leaks. Stored
    as rows before ``leak`` existed (false misses), or with ``closed`` as a closed mesh's rows
    are: every leak hits the far wall, so no ray is a false miss and the leaks show in ``leak``."""
    rows = []
    for rs, n in (("edges", 1000), ("random", 4000)):
        def cell(renderer, params, speed, fm, fh=0.0, role="cell", **extra):
            errors = (dict(hit_mismatch=fh, false_miss=0.0, leak=fm, closest_mismatch=fm + fh) if closed
                      else dict(hit_mismatch=fm + fh, false_miss=fm))
            return _row("run1", "Test CPU x2", "dragon", 202_520, renderer, params, role=role, ray_set=rs,
                        cell_id=f"{rs}|{renderer}|{json.dumps(params, sort_keys=True)}", rays=n, shadow_rays=0,
                        n_rays=n, traverse_mrays_per_s=speed, mrays_per_s=speed, traverse_s=n / speed / 1e6,
                        trace_s=n / speed / 1e6, false_hit=fh, **errors, **extra)
        rows += [cell("oracle", {}, 0.5, 0.0, role="reference"),
                 cell("kd-cpu", {"robust": False}, 8.0, 0.004 if rs == "edges" else 0.0,
                      nodes_per_ray=40.0, tris_per_ray=6.0),
                 cell("kd-cpu", {"robust": True}, 5.0, 0.0, nodes_per_ray=41.0, tris_per_ray=6.5),
                 cell("embree", {"robust": True}, 20.0, 0.001 if rs == "edges" else 0.0)]
    return rows


@pytest.mark.parametrize("closed", [False, True], ids=["false-misses", "leaks-through-a-closed-mesh"])
def test_report_opens_with_the_answer_and_shows_fronts_and_the_cost_of_robustness(tmp_path, closed):
    store = make_store(tmp_path / "store", scenes=[("dragon", 202_520)], depths=[8])
    results.append(store, _set_rows(store, closed))
    report.build_report([store], tmp_path / "out")
    md = (tmp_path / "out" / "README.md").read_text(encoding="utf-8")
    assert md.index("## The answer") < md.index("## Machines, versions and suites")
    answer = md[md.index("## The answer"):md.index("## Machines")]
    edges = next(line for line in answer.splitlines() if line.startswith("| dragon | edges |"))
    # In the fixture (_set_rows) embree is fastest with false misses, kd-cpu robust the most accurate.
    # The fixture stores medians only: the margin has no interval, so the winner is undecided.
    assert "| embree[robust=True] (undecided) | 20 | kd-cpu[robust=False] | 8 | 2.50× (medians only" in edges
    assert "| kd-cpu[robust=True] (0) |" in edges
    assert "embree[robust=True], kd-cpu[robust=True]" in edges  # the Pareto set; kd-cpu fast is dominated
    assert "41 nodes and 6.5 triangles per ray" in edges
    robust = md[md.index("### Cost of robustness"):]
    row = next(line for line in robust.splitlines() if line.startswith("| dragon | edges | kd-cpu |"))
    assert "| 8 | 5 | 1.60× | 0.004 | 0 | 4 |" in row  # 0.004 of 1,000 rays: 4 leaks removed
    assert (tmp_path / "out" / "charts" / "fronts.png").is_file()
    # The camera-ray tables keep one row per renderer: the ray sets do not leak into them.
    main = md[md.index("### Speed, memory and work per ray"):md.index("### Where each renderer ran")]
    assert "robust=True" not in main


def test_report_without_ray_sets_has_no_fronts_section(one_report):
    _, _, md = one_report
    assert "## Speed against error per ray set" not in md
    assert md.index("## The answer") < md.index("## Machines, versions and suites")


def test_rows_of_one_distributed_run_take_the_machine_of_their_worker(tmp_path):
    # One run, two workers with the same CPU: the GPU host's rows are its own machine.
    store = tmp_path / "s"
    results.append(store, [_row("r", "Xeon x16", "cornell", 32, "kd-cpu", {}, machine_id="m-cpu"),
                           _row("r", "Xeon x16", "cornell", 32, "embree", {}, machine_id="m-gpu")])
    gpu = {"label": "Xeon x16", "gpus": ["NVIDIA H100 80GB HBM3, 550.54.15, 81559 MiB"]}
    results.write_run(store, "r", {"run_id": "r", "suite": "synthetic", "machine": {"label": "Xeon x16"},
                                   "machines": {"m-cpu": {"label": "Xeon x16"}, "m-gpu": gpu}})
    df, runs = report.load_store(store)
    cells, machines, _ = report.prepare([df], runs)
    keys = dict(zip(cells["renderer"], cells["machine_key"]))
    assert keys == {"kd-cpu": "Xeon x16", "embree": "Xeon x16 + NVIDIA H100 80GB HBM3"}


def test_traversal_timed_by_the_device_clock_is_marked_dev(tmp_path):
    store = tmp_path / "clock"
    rows = [_ok("run1", "Test CPU x2", "cornell", 36, "oracle", {}, 1e-3, store, 1, role="reference",
                traverse_s=1e-3, traverse_clock="host"),
            _ok("run1", "Test CPU x2", "cornell", 36, "opencl", {}, 2e-3, store, 2,
                traverse_s=2.5e-4, traverse_wall_s=9e-4, traverse_clock="device",
                traverse_mrays_per_s=PIXELS * 1.5 / 2.5e-4 / 1e6),
            _ok("run1", "Test CPU x2", "cornell", 36, "naive", {}, 3e-3, store, 3,
                traverse_s=3e-3, traverse_clock="host")]
    results.append(store, rows)
    results.write_run(store, "run1", {"label": "Test CPU x2", "cpu_model": "Test CPU", "cores": 2})
    assert cli_main(["report", str(store), "-o", str(tmp_path / "out")]) == 0
    md = (tmp_path / "out" / "README.md").read_text(encoding="utf-8")
    main = md.split("Speed, memory and work per ray", 1)[1].split("\n## ", 1)[0]
    opencl = next(ln for ln in main.splitlines() if "| opencl |" in ln)
    naive = next(ln for ln in main.splitlines() if "| naive |" in ln)
    assert "0.25 (dev)" in opencl and "(dev)" not in naive
    t2 = _md_table(md, "### Table 2")
    assert t2["opencl"]["cornell (36 tris) ≙ Cornell Box · ours traverse ms"] == "0.25 (dev)"
    assert t2["naive"]["cornell (36 tris) ≙ Cornell Box · ours traverse ms"] == "3"
    assert "(dev): traverse timed by the device's own clock" in md


def test_cells_timed_under_cpu_steal_are_named_in_a_note(tmp_path):
    root = tmp_path / "s"
    rows = [_ok("r", "M x2", "cornell", 36, "oracle", {}, 1e-3, root, 1, role="reference", steal_frac=0.0),
            _ok("r", "M x2", "cornell", 36, "naive", {}, 2e-3, root, 2, steal_frac=0.31),
            _ok("r", "M x2", "cornell", 36, "embree", {}, 1e-3, root, 3, steal_frac=0.02)]
    results.append(root, rows)
    results.write_run(root, "r", {"label": "M x2", "cpu_model": "M", "cores": 2, "suite": "synthetic"})
    report.build_report([root], tmp_path / "out")
    md = (tmp_path / "out" / "README.md").read_text(encoding="utf-8")
    note = next(line for line in md.splitlines() if "CPU steal" in line)
    assert "1 of 3 cells" in note and "cornell / naive (31%)" in note and "embree" not in note
    # a store without the column (or with no busy cell) says nothing of it
    make_store(tmp_path / "plain", scenes=SCENES[:1], depths=range(1, 3))
    report.build_report([tmp_path / "plain"], tmp_path / "out2")
    assert "CPU steal" not in (tmp_path / "out2" / "README.md").read_text(encoding="utf-8")
