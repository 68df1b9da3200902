"""``raybench run --executor dask`` against a real ``dask.distributed.LocalCluster`` (processes,
loopback only).

One module-wide cluster of two workers keeps the tests quick on a 2-core CI machine: worker A
declares ``bench=1,gpu=1`` and is the only one where the ``only-marked`` test renderer is
available, worker B declares ``bench=1``. The suites are small procedural scenes with
renderers that compile nothing (oracle, embree and test plugins): what is tested is the
executor, not the renderers, which the quick suite and the local runner's tests already cover.
"""
from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed", reason="the dask extra: pip install 'raybench[dask]'")
import dask  # noqa: E402  (installed with distributed)

from harness import registry  # noqa: E402
from harness.errors import UserError  # noqa: E402
from harness.run import config, dask_executor, runner  # noqa: E402
from harness.store import results  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PLUGINS = {"fake-gpu": "tests.harness.plugins:FakeGpu", "slow": "tests.harness.plugins:Slow",
           "kills-worker": "tests.harness.plugins:KillsWorker", "only-marked": "tests.harness.plugins:OnlyWhereMarked"}
# A worker process imports numpy, pandas and the harness before it registers: seconds when idle,
# much longer when the other test processes are compiling kernels on the same two cores.
WORKER_START_S = 300
COMPARED = ["cell_id", "scene", "label", "role", "status", "triangles", "rays", "hits", "shadow_rays",
            "occluded", "hit_mismatch", "occ_mismatch"]


@pytest.fixture(scope="module")
def cluster():
    with pytest.MonkeyPatch.context() as mp, dask.config.set({"distributed.deploy.lost-worker-timeout": "600s"}):
        # lost-worker-timeout: a LocalCluster closes the nanny of a worker that has not come back
        # under its name within it (15 s by default). The tests that SIGKILL a worker rely on the
        # nanny restarting it, which takes longer than that on a loaded 2-core machine; the cluster
        # then shrank to one worker for the tests after them.
        # The environment is set before the workers start: they and their cells import
        # tests.harness.plugins.
        mp.setenv("RAYBENCH_EXTRA_RENDERERS", "")
        mp.setenv("PYTHONPATH", str(ROOT))
        for name, target in PLUGINS.items():
            registry.register_extra(name, target)
        cl = distributed.LocalCluster(n_workers=0, processes=True, host="127.0.0.1", threads_per_worker=1,
                                      dashboard_address=None)
        base = next(iter(cl.new_worker_spec().values()))
        for name, res, env in (("gpu-worker", {"bench": 1, "gpu": 1}, {"RAYBENCH_TEST_MARKED": "1"}),
                               ("cpu-worker", {"bench": 1}, {})):
            cl.worker_spec[name] = {"cls": base["cls"], "options": {**base["options"], "resources": res, "env": env}}
        cl.scale(2)
        client = distributed.Client(cl, set_as_default=False)
        client.wait_for_workers(2, timeout=WORKER_START_S)
        try:
            yield cl, client
        finally:
            client.close()
            cl.close()
    registry.entry_point_table.cache_clear()
    registry.probe.cache_clear()


def suite_of(**over):
    d = {"suite": "d", "repeats": 2, "warmup": 1, "timeout_s": 120, "reference": "oracle", "settle_s": 0,
         "scenes": [{"name": "c", "generator": "cornell"}, {"name": "t", "generator": "tetra", "triangles": 256}],
         "rays": {"primary": {"width": 16, "height": 16}},
         "renderers": [{"name": "oracle"}, {"name": "embree"}, {"name": "fake-gpu"}]}
    d.update(over)
    return config.load_suite(d)


def _workers_by_resource(client):
    info = client.scheduler_info(n_workers=-1)["workers"]
    return {a: w.get("resources") or {} for a, w in info.items()}


def _starts(client, run_cells):
    """(worker address, cell ids) of every group start of ``run_cells``."""
    out = []
    for _, msg in client.get_events(dask_executor.TOPIC):
        if isinstance(msg, dict) and msg.get("event") == "start" and set(msg["cells"]) & run_cells:
            out.append((msg["worker"], msg["cells"]))
    return out


def _table(store):
    df = results.load(store)
    return df[COMPARED].sort_values("cell_id").reset_index(drop=True)


def test_same_cells_and_hits_as_local_and_gpu_cells_only_on_the_gpu_worker(cluster, tmp_path):
    cl, client = cluster
    suite = suite_of()
    runner.run(suite, output=tmp_path / "local")
    rows = dask_executor.run(suite, output=tmp_path / "dask", scheduler=cl.scheduler_address)
    local, dask = _table(tmp_path / "local"), _table(tmp_path / "dask")
    assert (dask["status"] == "ok").all(), dask
    assert local.equals(dask)
    assert len(rows) == len(local) == 6
    # Every row says which machine ran it, and the run lists that machine's facts.
    df = results.load(tmp_path / "dask")
    info = next(iter(results.load_runs(tmp_path / "dask").values()))
    assert info["executor"] == "dask" and set(df["machine_id"]) <= set(info["machines"])
    # Images came back from the workers' scratch stores.
    assert all((tmp_path / "dask" / p).exists() for p in df["image"])
    gpu_workers = {a for a, r in _workers_by_resource(client).items() if r.get("gpu")}
    gpu_cells = set(df.loc[df["renderer"] == "fake-gpu", "cell_id"])
    starts = _starts(client, set(df["cell_id"]))
    assert {c for _, cells in starts for c in cells} == set(df["cell_id"])
    for worker, cells in starts:
        if set(cells) & gpu_cells:
            assert worker in gpu_workers and set(cells) <= gpu_cells  # GPU cells form groups of their own


def test_resume_across_executors(cluster, tmp_path):
    cl, _ = cluster
    suite = suite_of(renderers=[{"name": "oracle"}, {"name": "embree"}])
    store = tmp_path / "s"
    runner.run(suite, output=store, only=lambda c: c.scene.name == "c")
    first = set(results.load(store)["cell_id"])
    rows = dask_executor.run(suite, output=store, resume=True, scheduler=cl.scheduler_address)
    assert {r["scene"] for r in rows} == {"t"} and not first & {r["cell_id"] for r in rows}
    df = results.load(store)
    assert len(df) == 4 and df["cell_id"].is_unique and (df["status"] == "ok").all()


def test_killing_a_worker_mid_group_loses_nothing(cluster, tmp_path):
    cl, client = cluster
    suite = suite_of(scenes=[{"name": "c", "generator": "cornell"}], repeats=3,
                     renderers=[{"name": "oracle"}, {"name": "slow", "params": {"sleep_s": 0.4}},
                                {"name": "embree"}])
    plan_ids = {c.cell_id for c in runner.expand(suite).cells}
    slow_id = next(c.cell_id for c in runner.expand(suite).cells if c.renderer == "slow")
    killed = []

    def kill_when_slow_starts():
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not killed:
            for worker, cells in _starts(client, {slow_id}):
                pid = client.run(os.getpid, workers=[worker]).get(worker)
                time.sleep(1.5)  # inside the group: its cells are set up and timing
                os.kill(pid, signal.SIGKILL)
                killed.append(worker)
                return
            time.sleep(0.2)

    t = threading.Thread(target=kill_when_slow_starts, daemon=True)
    t.start()
    rows = dask_executor.run(suite, output=tmp_path / "s", scheduler=cl.scheduler_address)
    t.join(timeout=5)
    assert killed, "the test never saw the group start"
    df = results.load(tmp_path / "s")
    assert set(df["cell_id"]) == plan_ids and df["cell_id"].is_unique
    assert (df["status"] == "ok").all(), df[["label", "status", "error"]]
    starts = _starts(client, {slow_id})
    assert len(starts) == 2 and starts[0][0] == killed[0] != starts[1][0]  # retried once, elsewhere
    assert len(rows) == len(plan_ids)
    client.wait_for_workers(2, timeout=WORKER_START_S)  # the nanny restarts the killed worker for the next tests


def test_a_group_whose_worker_dies_twice_is_stored_lost(cluster, tmp_path):
    cl, client = cluster
    suite = suite_of(scenes=[{"name": "c", "generator": "cornell"}],
                     renderers=[{"name": "oracle"}, {"name": "kills-worker"}])
    dask_executor.run(suite, output=tmp_path / "s", scheduler=cl.scheduler_address)
    df = results.load(tmp_path / "s").set_index("renderer")
    assert df.loc["oracle", "status"] == "ok"
    assert df.loc["kills-worker", "status"] == "lost" and "died twice" in df.loc["kills-worker", "error"]
    cell = df.loc["kills-worker", "cell_id"]
    workers = [w for w, _ in _starts(client, {cell})]
    assert len(workers) == 3 and len(set(workers[:2])) == 2  # two tries on two workers; the third ran nothing
    client.wait_for_workers(2, timeout=WORKER_START_S)


def test_a_cell_unavailable_on_one_worker_is_offered_to_the_other(cluster, tmp_path):
    cl, client = cluster
    suite = suite_of(renderers=[{"name": "oracle"}, {"name": "only-marked"}])
    dask_executor.run(suite, output=tmp_path / "s", scheduler=cl.scheduler_address)
    df = results.load(tmp_path / "s")
    assert (df["status"] == "ok").all(), df[["scene", "label", "status", "error"]]
    marked = {a for a, r in _workers_by_resource(client).items() if r.get("gpu")}
    for cell in df.loc[df["renderer"] == "only-marked", "cell_id"]:
        workers = [w for w, _ in _starts(client, {cell})]
        # Placed by the scheduler on either worker; from the unmarked one it moved to the marked one.
        assert workers[-1] in marked and len(workers) == (1 if workers[0] in marked else 2)


def test_no_gpu_worker_means_unavailable_not_a_hang(cluster, tmp_path, monkeypatch):
    cl, _ = cluster
    # Pretend the GPU worker is gone: the client sees only workers without the gpu resource.
    real = dask_executor._workers
    monkeypatch.setattr(dask_executor, "_workers",
                        lambda client: {a: r for a, r in real(client).items() if not r.get("gpu")})
    suite = suite_of(scenes=[{"name": "c", "generator": "cornell"}],
                     renderers=[{"name": "oracle"}, {"name": "fake-gpu"}])
    dask_executor.run(suite, output=tmp_path / "s", scheduler=cl.scheduler_address)
    df = results.load(tmp_path / "s").set_index("renderer")
    assert df.loc["oracle", "status"] == "ok"
    assert df.loc["fake-gpu", "status"] == "unavailable" and "gpu=1" in df.loc["fake-gpu", "error"]


def test_no_bench_worker_stops_after_worker_wait_with_a_one_line_error(cluster, tmp_path, monkeypatch):
    cl, _ = cluster
    monkeypatch.setattr(dask_executor, "_workers", lambda client: {})  # no worker declares bench=1
    t0 = time.monotonic()
    with pytest.raises(UserError, match=r"after 0\.5 s; start workers with .* --worker-wait SECONDS") as exc:
        dask_executor.run(suite_of(), output=tmp_path / "s", scheduler=cl.scheduler_address, worker_wait_s=0.5)
    assert time.monotonic() - t0 < dask_executor.WORKER_WAIT_S / 2
    assert "\n" not in str(exc.value)
    with pytest.raises(UserError, match="--worker-wait -1.0: give a number of seconds"):
        dask_executor.run(suite_of(), output=tmp_path / "s", scheduler="tcp://127.0.0.1:9", worker_wait_s=-1.0)


def test_unreachable_scheduler_and_missing_dask_are_one_line_user_errors(tmp_path, monkeypatch):
    monkeypatch.setattr(dask_executor, "CONNECT_TIMEOUT_S", 1.0)
    with pytest.raises(UserError, match="cannot reach the Dask scheduler") as exc:
        dask_executor.run(suite_of(), output=tmp_path / "s", scheduler="tcp://127.0.0.1:9")
    assert "\n" not in str(exc.value)
    import builtins

    real_import = builtins.__import__

    def no_distributed(name, *a, **k):
        if name == "distributed" or name.startswith("distributed."):
            raise ImportError(name)
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_distributed)
    with pytest.raises(UserError, match=r"pip install 'raybench\[dask\]'"):
        dask_executor.run(suite_of(), output=tmp_path / "s", scheduler="tcp://127.0.0.1:9")


def test_cli_scheduler_needs_the_dask_executor(tmp_path, capsys):
    from harness import cli

    assert cli.main(["run", "quick", "-o", str(tmp_path), "--scheduler", "tcp://127.0.0.1:9"]) == 2
    assert "--executor dask" in capsys.readouterr().err
    assert cli.main(["run", "quick", "-o", str(tmp_path), "--worker-wait", "600"]) == 2
    assert "--worker-wait is for --executor dask" in capsys.readouterr().err
