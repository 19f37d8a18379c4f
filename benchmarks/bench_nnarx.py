"""Speed of NNARX training (tcu_lib.nnarx), paper-sized problem: N=8, 10 tanh neurons, 84 x 133 training and
32 x 133 validation subsequences, 1500 epochs.

Data: the small nonlinear thermal test system of tests/test_nnarx.py (copied here so the benchmark runs on its
own), 2 training experiments of 980 rows and a validation experiment of 980 rows at 6 s (the paper's 11 760 s
of training data at 1 s are 1960 rows at 6 s).

Table 1 (per epoch: loss, backward, Adam step; training set only): the hand-written backpropagation through
time of the free run (what train() uses) against the baseline of the same recurrence recorded step by step by
autograd, in the same process; also float32 and the one-step loss. Table 2: complete train() runs with the
defaults (validation in both modes every epoch, checkpointing), their wall time and final losses.

Usage::

    .venv/bin/python benchmarks/bench_nnarx.py            # full (about 1 minute)
    .venv/bin/python benchmarks/bench_nnarx.py --quick    # 150 epochs per full run, not recorded

Prints both tables and records them (:mod:`tcu_lib.perf`, ``benchmarks/results/``; ``--no-record``: print
only).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch

from tcu_lib import paths, perf
from tcu_lib.models import nnarx
from tcu_lib.models.nnarx import losses

sys.path.insert(0, str(paths.ROOT / "tests"))  # the synthetic systems the tests check
from synthetic import nnarx_test_system as simulate_test_system  # noqa: E402

DT = 6.0


def epoch_time(fn, model: nnarx.NNARX, sub: nnarx.Subsequences, epochs: int) -> float:
    """Median wall time [ms] of one full-batch epoch (loss, backward, Adam step) with loss function ``fn``."""
    ys, us = losses._scaled(model, sub)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    times = []
    for _ in range(epochs + 3):  # 3 warm-up epochs
        t0 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        fn(model, ys, us, model.N).backward()
        opt.step()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times[3:]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="150 epochs per full training run (not recorded)")
    args = perf.add_arguments(ap).parse_args()
    full_epochs = 150 if args.quick else 1500
    rep = perf.Report("nnarx", "NNARX training (tcu_lib.models.nnarx)", args, record=not args.quick)

    rng = np.random.default_rng(1)
    train = [simulate_test_system(980, rng), simulate_test_system(980, rng)]
    val = simulate_test_system(980, rng)
    torch.set_num_threads(1)
    model = nnarx.NNARX(seed=0).fit_scaling(train)
    sub = nnarx.sample_subsequences(model._arrays(train, "train"), 84, 133, np.random.default_rng(0))

    rep.note(f"torch {torch.__version__}, intra-op threads 1 unless stated, paper-sized batch 84 x 133")
    variants = [
        ("free run, autograd step by step, float64 (BASELINE)", losses._free_run_reference, torch.float64, 1),
        ("free run, hand-written BPTT, float64 (used by train)", losses._free_run_scaled, torch.float64, 1),
        ("free run, hand-written BPTT, float32", losses._free_run_scaled, torch.float32, 1),
        ("one-step (teacher forced), float64", losses._one_step_scaled, torch.float64, 1),
        ("free run, hand-written BPTT, float64, 2 threads", losses._free_run_scaled, torch.float64, 2),
    ]
    times = []
    for label, fn, dtype, threads in variants:
        torch.set_num_threads(threads)
        m = nnarx.NNARX(seed=0).fit_scaling(train).to(dtype)
        times.append(epoch_time(fn, m, sub, 40))
        print(f"  {label:58s} {times[-1]:9.2f} ms/epoch", flush=True)
    torch.set_num_threads(1)
    base = times[0]
    rep.table("Table 1: one training epoch (training set only; median of 40 after 3 warm-up epochs)",
              ["variant", "ms/epoch", "vs baseline"],
              [(label, ms, base / ms) for (label, *_), ms in zip(variants, times, strict=True)],
              ["", ".2f", ".2f"])
    rep.ratio("hand-written BPTT against autograd", base / times[1], "ms per epoch, autograd step by step / "
              "hand-written backpropagation through time, float64, 1 thread", ".2f")

    rows = []
    for mode in ("free_run", "one_step"):
        t0 = time.perf_counter()
        r = nnarx.train(None, train, val, loss_mode=mode, max_epochs=full_epochs, seed=0, progress=False)
        wall = time.perf_counter() - t0
        s = r.summary
        rmse = np.sqrt(s["val_free_run"]) * float(r.model.y_scale[0])
        rows.append((mode, wall, s["epochs_run"], s["stopped"], s["best_epoch"], s["val_one_step"],
                     s["val_free_run"], rmse, s["stability_residual"]))
    rep.table(f"Table 2: complete train() runs, defaults (max_epochs={full_epochs}, tol=1e-4, Adam lr=3e-3)",
              ["loss_mode", "wall s", "epochs", "stopped", "best", "val 1-step", "val free", "free RMSE degC",
               "nu"], rows, ["", ".1f", "d", "", "d", ".2e", ".2e", ".3f", ".3f"])
    rep.note("Losses: eq. (13) on the 32 validation subsequences, scaled output units (y_scale = "
             f"{float(r.model.y_scale[0]):.2f} degC); 'free RMSE' = open-loop error over 124 steps "
             "(12.4 min), best checkpoint; nu = stability residual (< 0: ISS condition met).")
    rep.finish()

if __name__ == "__main__":
    main()
