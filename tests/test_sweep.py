"""The sweep runner on dask.distributed: same results whatever the workers, a cache that resumes and
invalidates, failures recorded, killed workers and killed sweeps survived.

The runs are the quick study profile (14 minutes) with the committed models, about a second each.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time

import pandas as pd
import pytest

from tcu_lib import paths
from tcu_lib.study import config as cf
from tcu_lib.study import sweep

pytestmark = pytest.mark.slow  # Dask clusters of their own

QUICK = cf.Profile(quick=True)
TEXTS = {cf.model_hash(t): t for t in (
    (paths.MODELS / f).read_text() for f in ("linear.json", "linear_deployed.json", "nnarx.json"))}
NN = cf.model_hash((paths.MODELS / "nnarx.json").read_text())
ALS = cf.model_hash((paths.MODELS / "linear_deployed.json").read_text())
CONFIGS = ([cf.ExperimentConfig("PI", Kp=0.4, Ki=0.002, profile=QUICK, seed=s) for s in (1, 2, 3)]
           + [cf.ExperimentConfig("NN-MPC", model=NN, profile=QUICK, seed=s) for s in (1, 2)]
           + [cf.ExperimentConfig(cf.ex.LINEAR_ALS, model=ALS, profile=QUICK, seed=1)])
#: Slower runs for the kill tests (NN-MPC, about a second each).
MANY = [cf.ExperimentConfig("NN-MPC", model=NN, profile=QUICK, seed=s, lam=lam)
        for s in (1, 2) for lam in (10.0, 20.0, 100.0, 200.0)]


def assert_same_rows(table: pd.DataFrame, expected: pd.DataFrame) -> None:
    """Two sweep tables computed in different processes agree in everything but the wall-time flags."""
    wall = list(sweep.WALL_TIME_ROW_COLUMNS)
    pd.testing.assert_frame_equal(table.drop(columns=wall), expected.drop(columns=wall))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The sweep on one worker: the table every other way of running it must reproduce."""
    folder = tmp_path_factory.mktemp("one_worker")
    with sweep.connect(n_workers=1) as client:
        result = sweep.run_sweep(CONFIGS + MANY, TEXTS, folder, client, progress=False)
    assert result.computed == len(CONFIGS + MANY) and result.cached == 0 and result.failures.empty
    return folder, result


def test_one_and_two_workers_give_identical_tables_and_logs(reference, tmp_path):
    folder, one = reference
    two = sweep.run_sweep(CONFIGS, TEXTS, tmp_path, n_workers=2, progress=False)
    assert_same_rows(two.table, one.table.iloc[:len(CONFIGS)])
    for c in CONFIGS:  # every column but the machine's wall times
        pd.testing.assert_frame_equal(*(f.drop(columns=list(sweep.WALL_TIME_COLUMNS), errors="ignore")
                                        for f in (two.logs(c), sweep.RunCache(folder).log(c))))
    assert list(two.table.key) == [c.key() for c in CONFIGS]  # the order given, not of completion


def test_a_repeated_sweep_reads_the_cache(reference):
    folder, one = reference
    again = sweep.run_sweep(list(reversed(CONFIGS)), TEXTS, folder, progress=False)  # no cluster needed
    assert again.computed == 0 and again.cached == len(CONFIGS)
    expected = one.table.iloc[:len(CONFIGS)].iloc[::-1].reset_index(drop=True)
    pd.testing.assert_frame_equal(again.table, expected)


def test_the_rows_are_the_runs_of_run_config(reference):
    """An independent route: the sweep's row of a configuration equals a direct call in this process."""
    folder, one = reference
    row, log = cf.run_config(CONFIGS[3], TEXTS[NN])
    got = one.table.set_index("key").loc[row["key"]]
    assert (got.tracking, got.energy, got.total) == (row["tracking"], row["energy"], row["total"])
    pd.testing.assert_frame_equal(*(f.drop(columns=list(sweep.WALL_TIME_COLUMNS))
                                    for f in (sweep.RunCache(folder).log(CONFIGS[3]), log)))


def test_a_failing_configuration_is_recorded_and_the_sweep_goes_on(tmp_path):
    bad_text = TEXTS[NN].replace('"hidden": 10', '"hidden": 11')
    bad = {**TEXTS, NN: bad_text}  # the text no longer has the hash the configurations name
    result = sweep.run_sweep(CONFIGS, bad, tmp_path, n_workers=2, progress=False)
    assert list(result.failures.controller) == ["NN-MPC", "NN-MPC"]
    assert result.failures.error.str.contains("model text does not have the SHA-256").all()
    assert len(result.table) == len(CONFIGS) - 2 and result.computed == len(CONFIGS) - 2
    with pytest.raises(RuntimeError, match=r"2 run\(s\) of the sweep failed:\n  [0-9a-f]{16} NN-MPC: "
                                           r"ValueError: run_config"):
        result.raise_for_failures()
    # a failure is not cached: with the right model the next sweep runs exactly the failed ones
    fixed = sweep.run_sweep(CONFIGS, TEXTS, tmp_path, n_workers=1, progress=False)
    assert fixed.computed == 2 and fixed.cached == len(CONFIGS) - 2 and fixed.failures.empty


def test_a_configuration_without_its_model_is_refused_before_anything_runs(tmp_path):
    with pytest.raises(ValueError, match=r"run_sweep: no model text for hash\(es\) \['" + NN[:12]):
        sweep.run_sweep(CONFIGS, {ALS: TEXTS[ALS]}, tmp_path, progress=False)
    assert not tmp_path.joinpath("runs").exists()


def test_the_cache_is_invalidated_when_the_code_or_a_model_changes(tmp_path, monkeypatch):
    cache = sweep.RunCache(tmp_path)
    cache.put(CONFIGS[0], {"key": CONFIGS[0].key(), "total": 1.0}, b"parquet bytes")
    assert cache.get(CONFIGS[0])["total"] == 1.0
    # another model is another configuration (its hash is part of the key)
    assert cache.get(CONFIGS[3].replace(model=ALS)) is None
    # a changed line of the library changes the code hash, and with it every run's cache key
    src = tmp_path / "pkg"
    src.mkdir()
    (src / "a.py").write_text("x = 1\n")
    before = sweep.code_hash(src)
    (src / "a.py").write_text("x = 2\n")
    sweep.code_hash.cache_clear()
    assert sweep.code_hash(src) != before
    monkeypatch.setattr(sweep, "code_hash", lambda: "another version of tcu_lib")
    assert cache.get(CONFIGS[0]) is None


def test_a_killed_worker_is_replaced_and_the_sweep_completes(reference, tmp_path):
    """Kill one worker process while the sweep runs: its nanny starts a new one, the scheduler reruns the
    task, and the table is the one-worker table."""
    folder, one = reference
    with sweep.connect(n_workers=2) as client:
        pids = list(client.run(os.getpid).values())
        killed = []

        def kill_when_running():
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                if any((tmp_path / "runs").glob("*.json")):
                    os.kill(pids[0], signal.SIGKILL)
                    killed.append(pids[0])
                    return
                time.sleep(0.05)

        t = threading.Thread(target=kill_when_running)
        t.start()
        result = sweep.run_sweep(MANY, TEXTS, tmp_path, client, progress=False)
        t.join()
    assert killed, "the sweep ended before a worker could be killed"
    assert result.failures.empty and result.computed == len(MANY)
    assert_same_rows(result.table, one.table.iloc[len(CONFIGS):].reset_index(drop=True))


def test_a_killed_sweep_resumes_where_it_stopped(reference, tmp_path):
    """Kill the whole sweep (driver and cluster) once a few runs are stored; the next sweep runs only the
    rest, and the table is the one-worker table."""
    folder, one = reference
    (tmp_path / "configs.json").write_text(json.dumps([c.to_dict() for c in MANY]))
    script = textwrap.dedent(f"""
        import json
        from tcu_lib import paths
        from tcu_lib.study import config as cf, sweep
        if __name__ == "__main__":
            with open({str(tmp_path / "configs.json")!r}) as f:
                configs = [cf.ExperimentConfig.from_dict(d) for d in json.load(f)]
            texts = {{cf.model_hash(t): t for t in [(paths.MODELS / "nnarx.json").read_text()]}}
            sweep.run_sweep(configs, texts, {str(tmp_path)!r}, n_workers=2, progress=False)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=paths.ROOT, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    runs = tmp_path / "runs"
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and proc.poll() is None:
        if runs.exists() and len(list(runs.glob("*.json"))) >= 2:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = len(list(runs.glob("*.json")))
    assert 2 <= done < len(MANY), f"kill came too late or too early: {done} of {len(MANY)} runs stored"
    for row in runs.glob("*.json"):  # nothing half-written: every stored row parses and has its log
        assert json.loads(row.read_text())["key"]
        assert len(pd.read_parquet(tmp_path / "logs" / f"{row.stem}.parquet")) == 840
    result = sweep.run_sweep(MANY, TEXTS, tmp_path, n_workers=2, progress=False)
    assert result.cached == done and result.computed == len(MANY) - done
    assert_same_rows(result.table, one.table.iloc[len(CONFIGS):].reset_index(drop=True))


def test_the_workers_environment_is_makes():
    """A LocalCluster worker gets what the Makefile exports for every run (threads and CPU kernels): one
    list in each place, compared here, so that a notebook run outside make sweeps with the same bytes."""
    exported = dict(re.findall(r"^export (\w+) := (.*)$", (paths.ROOT / "Makefile").read_text(), re.M))
    assert {k: exported.get(k) for k in sweep.PINNED_ENV} == sweep.PINNED_ENV
    assert {k for k in exported if k != "PYTHONHASHSEED"} == set(sweep.PINNED_ENV)


def test_a_run_in_a_worker_has_no_parallel_starts_unless_asked(monkeypatch):
    """run_task (what a worker runs) turns the compiled NN-MPC's parallel starts off, since the workers
    occupy every CPU; a value the environment sets is kept."""
    import torch

    from tcu_lib.control.starts import PARALLEL_ENV, parallel_by_default

    monkeypatch.setenv(PARALLEL_ENV, "")  # recorded, so that the teardown restores the variable as it was
    monkeypatch.delenv(PARALLEL_ENV)
    monkeypatch.setattr(torch, "set_num_threads", lambda n: None)  # the test process keeps its threads
    sweep._pin_threads()
    assert os.environ[PARALLEL_ENV] == "0" and not parallel_by_default()
    monkeypatch.setenv(PARALLEL_ENV, "1")
    sweep._pin_threads()
    assert os.environ[PARALLEL_ENV] == "1"


def _worker_settings() -> tuple[dict[str, str | None], dict[str, object]]:
    import dask

    return ({k: os.environ.get(k) for k in sweep.PINNED_ENV},
            {k: dask.config.get(k) for k in sweep.WORKER_DASK_CONFIG})


def test_the_workers_dask_settings_are_the_exported_ones():
    """WORKER_DASK_CONFIG is what Dask reads from the DASK_* variables of PINNED_ENV (so a worker started by
    `make worker` gets the same), and a LocalCluster worker runs with both the variables and the settings."""
    import dask

    dask_env = {k: v for k, v in sweep.PINNED_ENV.items() if k.startswith("DASK_")}
    assert len(dask_env) == len(sweep.WORKER_DASK_CONFIG)
    read = dask.config.collect(paths=[], env=dask_env)
    for key, value in sweep.WORKER_DASK_CONFIG.items():
        node = read
        for part in key.split("."):
            node = node[part]
        assert node == value, key
    # in a process with Dask's defaults (make exports the variables, so this process may already have them)
    defaults = {"distributed.worker.profile.enabled": True, "distributed.admin.tick.interval": "20ms"}
    with dask.config.set(defaults):
        with sweep.connect(n_workers=1) as client:
            (env, config), = client.run(_worker_settings).values()
    assert env == sweep.PINNED_ENV and config == sweep.WORKER_DASK_CONFIG


def test_a_lazy_client_starts_dask_only_for_runs_to_compute(reference, tmp_path):
    """All runs in the cache: no cluster, the same table. One run missing: the cluster starts, and it is
    closed on exit."""
    folder, one = reference
    with sweep.LazyClient(n_workers=1) as lazy:
        warm = sweep.run_sweep(CONFIGS, TEXTS, folder, lazy, progress=False)
        assert lazy.client is None and warm.cached == len(CONFIGS)
        pd.testing.assert_frame_equal(warm.table, one.table.iloc[:len(CONFIGS)])
        assert lazy.describe() == "Dask: not started (every run and model was in the cache)"
        cold = sweep.run_sweep(CONFIGS[:1], TEXTS, tmp_path, lazy, progress=False)
        assert lazy.client is not None and cold.computed == 1
        assert lazy.describe().startswith("Dask: 1 worker(s) at tcp://")
        client = lazy.client
    assert lazy.client is None and client.status == "closed"
    with pytest.raises(ValueError, match=r"LazyClient: n_workers must be an int >= 1, got 0"):
        sweep.LazyClient(n_workers=0)
    with pytest.raises(ValueError, match=r"connect: n_workers must be an int >= 1, got 1.5"):
        with sweep.connect(n_workers=1.5):  # type: ignore[arg-type]
            pass
