"""The sweep runner: many closed-loop experiments on ``dask.distributed``, each stored the moment it ends.

:func:`connect` gives a Dask client: on an existing cluster when a scheduler address is given (argument or
``$DASK_SCHEDULER_ADDRESS``), else on a :class:`~distributed.LocalCluster` of worker processes, one per core,
one thread each, with BLAS and torch pinned to one thread (so a worker's numbers do not depend on how many
others run beside it). :func:`run_sweep` sends every configuration (:class:`~tcu_lib.study.config.
ExperimentConfig`) that is not in the cache to the workers and, as each one finishes, writes its row
(``runs/<key>.json``) and its per-second log (``logs/<key>.parquet``, zstd) under the cache folder, each
atomically. The cache key combines the configuration's key (which holds the model's hash) with
:func:`code_hash`, the hash of the library's source: a changed model or a changed line of ``tcu_lib`` makes
every affected run stale. So a killed sweep resumes where it stopped, a repeated one costs seconds, and the
table is the same whatever the number of workers or the order in which runs finish (rows follow the order
of the configurations given; each run is seeded by its configuration alone).

A run that raises is recorded with its error (not cached, so the next sweep tries it again) and the sweep
goes on; :meth:`SweepResult.raise_for_failures` lists them. A worker process that dies mid-run (killed, out
of memory) is replaced by its nanny and the scheduler runs its task again elsewhere.
"""

from __future__ import annotations

import contextlib
import hashlib
import io as _io
import json
import logging
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import pandas as pd

from .. import io
from .config import ExperimentConfig, run_config

#: Environment variable naming an existing Dask scheduler (Dask's own convention).
SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"
#: The environment of a worker, as ``make`` exports it (a test compares both): one thread per numeric library
#: (sums in one order) and AVX2 kernels in numpy, OpenBLAS and torch (AVX-512 ones round differently in the
#: last bit; the README's reproducibility note), so a run gives the same bytes on every worker machine; and
#: the Dask settings below.
PINNED_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
              "OPENBLAS_CORETYPE": "Haswell", "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
              "ATEN_CPU_CAPABILITY": "avx2", "MKL_ENABLE_INSTRUCTIONS": "AVX2",
              "DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED": "False",
              "DASK_DISTRIBUTED__ADMIN__TICK__INTERVAL": "1s"}
#: Dask settings of a worker (the ``DASK_*`` variables above, as Dask reads them): without its statistical
#: profiler (a thread sampling every thread's stack each 10 ms) and with the event loop's blocked-loop check
#: every second instead of every 20 ms. Both only feed the dashboard's diagnostics, and both took the GIL from
#: the run often enough to slow a closed loop by 20-50 % in a worker against the same loop in-process
#: (measured for the sensitivity issue: numpy calls of a few microseconds took 1.5-1.9x as long).
WORKER_DASK_CONFIG = {"distributed.worker.profile.enabled": False, "distributed.admin.tick.interval": "1s"}
_PACKAGE = Path(__file__).resolve().parents[1]
#: The columns of a run's row in the sweep table, after the configuration's (the cache's JSON sorts them).
ROW_COLUMNS = ("tracking", "energy", "total", "fallbacks", "budget_overruns", "programming_errors", "relaxed",
               "near_budget")
#: Columns of a closed-loop log that are wall times of this machine (the rest is the same everywhere).
WALL_TIME_COLUMNS = ("solve_time", "ipopt_time")
#: Columns of a sweep row that depend on this machine's wall time: ``near_budget`` flags a solve slower than
#: half the budget, which a loaded machine can cross while the inputs stay the same.
WALL_TIME_ROW_COLUMNS = ("near_budget",)


@cache
def code_hash(package: Path = _PACKAGE) -> str:
    """SHA-256 of the library's source (every ``*.py`` under ``package``, default ``tcu_lib``: relative path
    and bytes, in sorted order). Computed once per process: a sweep sees the code it started with."""
    h = hashlib.sha256()
    for path in sorted(Path(package).rglob("*.py")):
        h.update(path.relative_to(package).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def workers_for_machine() -> int:
    """Worker processes of the default cluster: the cores this process may use."""
    from ..control.starts import available_cpus

    return available_cpus()


@contextlib.contextmanager
def connect(scheduler: str | None = None, n_workers: int | None = None) -> Iterator[Any]:
    """A ``distributed.Client``: on ``scheduler`` (or ``$DASK_SCHEDULER_ADDRESS``) if given, else on a
    fresh local cluster of ``n_workers`` processes (default :func:`workers_for_machine`), closed on exit.

    Start a cluster of your own with ``dask scheduler`` on one machine and ``dask worker tcp://HOST:8786
    --nthreads 1`` on each worker machine (with this repository installed there, ``make env``); across
    machines with TLS (a ``tls://`` address: the certificates in ``$TCU_DASK_CERTS``,
    :mod:`tcu_lib.study.cluster_certs`). The local cluster and its dashboard listen on 127.0.0.1 only.
    """
    from dask.distributed import Client, LocalCluster

    from .cluster_certs import cluster_security

    address = scheduler or os.environ.get(SCHEDULER_ENV) or None
    if address:
        with Client(address, security=cluster_security(address)) as client:
            yield client
        return
    _check_workers("connect", n_workers)
    import dask

    os.environ.update(PINNED_ENV)  # inherited by the worker processes the nannies spawn
    with dask.config.set(WORKER_DASK_CONFIG):  # a nanny hands its worker the configuration it was made with
        cluster = LocalCluster(n_workers=n_workers or workers_for_machine(), threads_per_worker=1,
                               processes=True, dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)
    with cluster, Client(cluster) as client:
        yield client


def _check_workers(caller: str, n_workers: int | None) -> None:
    if n_workers is not None and not (isinstance(n_workers, int) and n_workers >= 1):
        raise ValueError(f"{caller}: n_workers must be an int >= 1, got {n_workers!r}")


class LazyClient:
    """A Dask client that starts (:func:`connect`) when the first job is submitted, and closes on exit.

    A sweep whose runs and models are all in the cache submits nothing, so with this client it starts no
    cluster: a repeated notebook 07 takes seconds instead of the cluster's start-up. :func:`execute` needs
    only :meth:`submit` and :meth:`scatter`; :attr:`client` is the started ``distributed.Client`` or None.
    """

    def __init__(self, scheduler: str | None = None, n_workers: int | None = None):
        _check_workers("LazyClient", n_workers)
        self._args = (scheduler, n_workers)
        self._stack = contextlib.ExitStack()
        self.client: Any = None

    def _started(self) -> Any:
        if self.client is None:
            self.client = self._stack.enter_context(connect(*self._args))
        return self.client

    def submit(self, *args, **kwargs) -> Any:
        return self._started().submit(*args, **kwargs)

    def scatter(self, *args, **kwargs) -> Any:
        return self._started().scatter(*args, **kwargs)

    def describe(self) -> str:
        """Where the jobs ran: the workers and the scheduler's address, or that Dask was not needed."""
        if self.client is None:
            return "Dask: not started (every run and model was in the cache)"
        return (f"Dask: {len(self.client.scheduler_info()['workers'])} worker(s) at "
                f"{self.client.scheduler.address}")

    def close(self) -> None:
        self._stack.close()
        self.client = None

    def __enter__(self) -> LazyClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class SweepResult:
    """The outcome of :func:`run_sweep`.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per configuration that ran (now or earlier), in the order given: the configuration's
        columns (:func:`config_columns`) and its costs.
    failures : pandas.DataFrame
        ``key``, ``controller``, ``error`` of every configuration that raised.
    computed, cached : int
        Runs done now, and runs found in the cache.
    wall_s : float
        Wall time of the sweep [s].
    """

    table: pd.DataFrame
    failures: pd.DataFrame
    computed: int
    cached: int
    wall_s: float
    logs: Callable[[ExperimentConfig], pd.DataFrame] = field(repr=False, default=lambda c: pd.DataFrame())

    def raise_for_failures(self) -> None:
        """Raise RuntimeError listing every failed configuration (nothing is dropped silently)."""
        if len(self.failures):
            raise RuntimeError(f"{len(self.failures)} run(s) of the sweep failed:\n" + "\n".join(
                f"  {r.key} {r.controller}: {r.error}" for r in self.failures.itertuples()))


def config_columns(config: ExperimentConfig) -> dict[str, Any]:
    """Flat columns of a configuration for the sweep table (the model by its first 12 hex digits)."""
    d = config.to_dict()
    profile = d.pop("profile")
    out = {"key": config.key(), "controller": d["controller"], "model": d["model"][:12]}
    out.update({k: d[k] for k in ("lam", "horizon", "Kp", "Ki", "variant", "delay_s", "budget_s", "seed")})
    out["overrides"] = json.dumps(dict(config.overrides), sort_keys=True) if config.overrides else ""
    out.update({f"profile_{k}": v for k, v in profile.items()})
    out["t0_min"], out["t_end_min"] = d["window_min"]
    return out


class RunCache:
    """Rows and logs of finished runs under ``folder`` (``runs/<key>.json``, ``logs/<key>.parquet``).

    The key of a run is the SHA-256 of its configuration's key and :func:`code_hash` (16 hex digits).
    """

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)

    def run_key(self, config: ExperimentConfig) -> str:
        return hashlib.sha256(f"{config.key()}:{code_hash()}".encode()).hexdigest()[:16]

    def _row_path(self, config: ExperimentConfig) -> Path:
        return self.folder / "runs" / f"{self.run_key(config)}.json"

    def _log_path(self, config: ExperimentConfig) -> Path:
        return self.folder / "logs" / f"{self.run_key(config)}.parquet"

    def get(self, config: ExperimentConfig) -> dict[str, Any] | None:
        """The stored row of ``config``, or None (a row without its log counts as absent)."""
        path = self._row_path(config)
        if not (path.exists() and self._log_path(config).exists()):
            return None
        return json.loads(path.read_text())

    def put(self, config: ExperimentConfig, row: dict[str, Any], log_parquet: bytes) -> None:
        """Store a finished run: the log first, then the row (so a row always has its log)."""
        with io.atomic_write(self._log_path(config), "wb") as f:
            f.write(log_parquet)
        io.write_json(self._row_path(config), {**row, "config": config.to_dict()})

    def log(self, config: ExperimentConfig) -> pd.DataFrame:
        """The per-second log of a stored run."""
        path = self._log_path(config)
        if not path.exists():
            raise FileNotFoundError(f"{path}: no stored log for configuration {config.key()} (run the sweep)")
        return pd.read_parquet(path)


def _pin_threads() -> None:
    """One thread per run in a worker: torch's, and no parallel starts of the compiled NN-MPC (the workers
    occupy every CPU already; the plans are the same either way), unless the environment says otherwise."""
    import torch

    from ..control.starts import PARALLEL_ENV

    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)
    os.environ.setdefault(PARALLEL_ENV, "0")


def run_task(config: dict[str, Any], model_text: str = "") -> tuple[dict[str, Any], bytes]:
    """What a worker runs: one configuration (as its dict) -> its row (with the run's wall time ``wall_s``,
    kept in the cache but not in the sweep's table) and its log as zstd parquet."""
    _pin_threads()
    t0 = time.perf_counter()
    row, log = run_config(ExperimentConfig.from_dict(config), model_text)
    buf = _io.BytesIO()
    log.to_parquet(buf, compression="zstd", index=False)
    return {**row, "wall_s": time.perf_counter() - t0}, buf.getvalue()


def execute(client, jobs: Sequence[tuple[str, Callable, tuple]], store: Callable[[str, Any], None],
            progress: bool = True, desc: str = "runs", total: int | None = None, done: int = 0
            ) -> dict[str, str]:
    """Run ``jobs`` (name, function, arguments) on ``client``; ``store(name, result)`` as each ends.

    Returns the errors by job name (``"TypeName: message"``); a job that raised is not stored. Large
    arguments that several jobs share (model texts) are sent to the cluster once.
    """
    from dask.distributed import as_completed
    from tqdm.auto import tqdm

    shared: dict[str, Any] = {}

    def once(arg):
        if isinstance(arg, str) and len(arg) > 1000:
            if arg not in shared:
                # hash=False: a key of its own. With the default content hash, a model scattered again by a
                # later sweep on the same client gets the earlier sweep's key, and the release of the earlier
                # future (garbage collected after its sweep) can delete the data under the new runs, which
                # Dask then reports as cancelled (seen once in make test: 4 NN-MPC runs of notebook 07)
                shared[arg] = client.scatter(arg, broadcast=False, hash=False)
            return shared[arg]
        return arg

    futures = {client.submit(fn, *[once(a) for a in args], key=f"{desc}-{name}", pure=False): name
               for name, fn, args in jobs}
    errors: dict[str, str] = {}
    bar = tqdm(total=total if total is not None else len(jobs), initial=done, desc=desc, disable=not progress,
               unit="run")
    try:
        for fut in as_completed(futures):
            name = futures[fut]
            if fut.status != "finished":  # raised, or lost (a worker killed too often, cancelled)
                exc = fut.exception() if fut.status == "error" else None
                errors[name] = f"{type(exc).__name__}: {exc}" if exc is not None else f"run {fut.status}"
            else:
                store(name, fut.result())
            fut.release()
            bar.update(1)
    finally:
        bar.close()
    return errors


def run_sweep(configs: Sequence[ExperimentConfig], models: Mapping[str, str], cache_dir: str | Path,
              client=None, *, scheduler: str | None = None, n_workers: int | None = None,
              progress: bool = True) -> SweepResult:
    """Run every configuration not yet in the cache on Dask; return the table of all of them.

    Parameters
    ----------
    configs : sequence of ExperimentConfig
        The runs (duplicates run once).
    models : mapping
        Model file text by SHA-256: every ``config.model`` must be in it.
    cache_dir : path
        The cache folder (:class:`RunCache`).
    client : distributed.Client, optional
        A client to use; else one from :func:`connect` (``scheduler``, ``n_workers``) for this sweep.
    progress : bool
        Show a progress bar (runs done / total and the time left).
    """
    start = time.perf_counter()
    cache = RunCache(cache_dir)
    unique = list(dict.fromkeys(configs))
    missing = sorted({c.model for c in unique if c.model and c.model not in models})
    if missing:
        raise ValueError(f"run_sweep: no model text for hash(es) {[m[:12] for m in missing]}")
    rows: dict[ExperimentConfig, dict[str, Any]] = {}
    todo = []
    for c in unique:
        hit = cache.get(c)
        if hit is not None:
            rows[c] = hit
        else:
            todo.append(c)
    errors: dict[str, str] = {}
    by_key = {c.key(): c for c in todo}
    if todo:

        def store(key: str, result: tuple[dict[str, Any], bytes]) -> None:
            row, blob = result
            cache.put(by_key[key], row, blob)
            rows[by_key[key]] = row

        jobs = [(c.key(), run_task, (c.to_dict(), models.get(c.model, ""))) for c in todo]
        with contextlib.ExitStack() as stack:
            if client is None:
                client = stack.enter_context(connect(scheduler, n_workers))
            errors = execute(client, jobs, store, progress=progress, total=len(unique),
                             done=len(unique) - len(todo))
    # the table holds what the run computed, not where or how fast (wall_s stays in the cache's row file)
    table = pd.DataFrame([{**config_columns(c), **{k: rows[c][k] for k in ROW_COLUMNS}}
                          for c in unique if c in rows])
    failures = pd.DataFrame([{"key": k, "controller": by_key[k].controller, "error": e}
                             for k, e in errors.items()], columns=["key", "controller", "error"])
    return SweepResult(table, failures, computed=len(todo) - len(errors), cached=len(unique) - len(todo),
                       wall_s=time.perf_counter() - start, logs=cache.log)
