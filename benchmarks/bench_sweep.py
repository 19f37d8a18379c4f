"""Scaling and overhead of the sweep runner (tcu_lib.study.sweep) on a local Dask cluster.

Run: ``.venv/bin/python benchmarks/bench_sweep.py`` (about a minute). Prints one table and records it
(:mod:`tcu_lib.perf`, ``benchmarks/results/``; ``--no-record``: print only); the sweeps write only to a
temporary cache folder.

* scaling: the same cold sweep (NN-MPC runs of the quick 14-minute study profile with the committed model,
  on the sweep's solver, :data:`tcu_lib.study.sensitivity.SWEEP_SOLVERS`) on 1 and on 2 worker processes;
  the speed-up is against 1 worker, in this process (target >= 1.7x on 2 cores);
* overhead per run: a cold sweep of short PI runs on 1 worker against the same runs called directly in this
  process (:func:`~tcu_lib.study.config.run_config`); the difference per run is what the runner adds
  (scheduling, transfer of the row and the parquet log, the atomic writes; target <= 50 ms). Cluster start-up
  is timed apart;
* warm: the repeated sweep, all runs from the cache.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from tcu_lib import paths, perf
from tcu_lib.study import config as cf
from tcu_lib.study import sweep
from tcu_lib.study.sensitivity import SWEEP_SOLVERS


def configs(n_nn: int, n_pi: int) -> tuple[list[cf.ExperimentConfig], dict[str, str]]:
    text = (paths.MODELS / "nnarx.json").read_text()
    nn = cf.model_hash(text)
    q = cf.Profile(quick=True)
    runs = [cf.ExperimentConfig("NN-MPC", model=nn, profile=q, seed=100 + i, solver=SWEEP_SOLVERS["NN-MPC"])
            for i in range(n_nn)]
    runs += [cf.ExperimentConfig("PI", Kp=0.4, Ki=0.002, profile=q, seed=200 + i) for i in range(n_pi)]
    return runs, {nn: text}


def timed_sweep(runs, texts, workers: int) -> tuple[float, float, float]:
    """(cluster start-up, cold sweep, warm sweep) wall times [s] on a fresh cache."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        with sweep.connect(n_workers=workers) as client:
            client.run(lambda: None)  # workers up and importable
            t1 = time.perf_counter()
            cold = sweep.run_sweep(runs, texts, Path(tmp), client, progress=False)
            t2 = time.perf_counter()
            assert cold.failures.empty and cold.computed == len(runs)
        warm = sweep.run_sweep(runs, texts, Path(tmp), progress=False)
        assert warm.cached == len(runs)
        return t1 - t0, t2 - t1, warm.wall_s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=48, help="NN-MPC runs of the scaling sweep")
    ap.add_argument("--short", type=int, default=40, help="PI runs of the overhead sweep")
    args = perf.add_arguments(ap).parse_args()
    rep = perf.Report("sweep", "The sweep runner on a local Dask cluster (tcu_lib.study.sweep)", args)

    runs, texts = configs(args.runs, 0)
    start1, cold1, warm1 = timed_sweep(runs, texts, 1)
    start2, cold2, warm2 = timed_sweep(runs, texts, 2)

    short, _ = configs(0, args.short)
    t = time.perf_counter()
    for c in short:
        cf.run_config(c)
    direct = time.perf_counter() - t
    _, cold_short, _ = timed_sweep(short, {}, 1)
    overhead_ms = 1e3 * (cold_short - direct) / len(short)

    rep.table(f"{args.runs} NN-MPC runs of 14 simulated minutes; baseline = 1 worker, this process",
              ["workers", "start [s]", "cold [s]", "per run [s]", "speed-up", "warm [s]"],
              [(w, s, c, c / len(runs), cold1 / c, wm)
               for w, s, c, wm in ((1, start1, cold1, warm1), (2, start2, cold2, warm2))],
              ["d", ".2f", ".2f", ".3f", ".2f", ".3f"])
    speedup = rep.ratio("2 workers against 1", cold1 / cold2, f"cold sweep of {args.runs} NN-MPC runs, wall "
                        "time on 1 worker / on 2 workers", ".2f")
    rep.note(f"overhead per run ({args.short} PI runs, 1 worker): sweep {cold_short:.2f} s, direct "
             f"{direct:.2f} s -> {overhead_ms:.1f} ms per run")
    rep.check("scaling: speed-up on 2 workers >= 1.7x", speedup >= 1.7)
    rep.check("overhead per run <= 50 ms", overhead_ms <= 50.0)
    rep.finish()

if __name__ == "__main__":
    main()
