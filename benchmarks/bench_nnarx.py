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
    .venv/bin/python benchmarks/bench_nnarx.py --quick    # 150 epochs per full run
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch

from tcu_lib import paths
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
    ap.add_argument("--quick", action="store_true", help="150 epochs per full training run")
    args = ap.parse_args()
    full_epochs = 150 if args.quick else 1500

    rng = np.random.default_rng(1)
    train = [simulate_test_system(980, rng), simulate_test_system(980, rng)]
    val = simulate_test_system(980, rng)
    torch.set_num_threads(1)
    model = nnarx.NNARX(seed=0).fit_scaling(train)
    sub = nnarx.sample_subsequences(model._arrays(train, "train"), 84, 133, np.random.default_rng(0))

    print(f"torch {torch.__version__}, intra-op threads 1 unless stated, paper-sized batch 84 x 133\n")
    print("Table 1: one training epoch (training set only)")
    print(f"{'variant':58s} {'ms/epoch':>9s} {'vs baseline':>12s}")
    rows = [
        ("free run, autograd step by step, float64 (BASELINE)", losses._free_run_reference, torch.float64),
        ("free run, hand-written BPTT, float64 (used by train)", losses._free_run_scaled, torch.float64),
        ("free run, hand-written BPTT, float32", losses._free_run_scaled, torch.float32),
        ("one-step (teacher forced), float64", losses._one_step_scaled, torch.float64),
    ]
    base = None
    for label, fn, dtype in rows:
        m = nnarx.NNARX(seed=0).fit_scaling(train).to(dtype)
        ms = epoch_time(fn, m, sub, 40)
        base = base or ms
        print(f"{label:58s} {ms:9.2f} {base / ms:11.2f}x")
    torch.set_num_threads(2)
    m = nnarx.NNARX(seed=0).fit_scaling(train)
    ms = epoch_time(losses._free_run_scaled, m, sub, 40)
    print(f"{'free run, hand-written BPTT, float64, 2 threads':58s} {ms:9.2f} {base / ms:11.2f}x")
    torch.set_num_threads(1)

    print(f"\nTable 2: complete train() runs, defaults (max_epochs={full_epochs}, tol=1e-4, Adam lr=3e-3)")
    print(f"{'loss_mode':10s} {'wall s':>7s} {'epochs':>6s} {'stopped':>10s} {'best':>5s} "
          f"{'val 1-step':>11s} {'val free':>10s} {'free RMSE degC':>15s} {'nu':>7s}")
    for mode in ("free_run", "one_step"):
        t0 = time.perf_counter()
        r = nnarx.train(None, train, val, loss_mode=mode, max_epochs=full_epochs, seed=0, progress=False)
        wall = time.perf_counter() - t0
        s = r.summary
        rmse = np.sqrt(s["val_free_run"]) * float(r.model.y_scale[0])
        print(f"{mode:10s} {wall:7.1f} {s['epochs_run']:6d} {s['stopped']:>10s} {s['best_epoch']:5d} "
              f"{s['val_one_step']:11.2e} {s['val_free_run']:10.2e} {rmse:15.3f} "
              f"{s['stability_residual']:7.3f}")
    print("\nLosses: eq. (13) on the 32 validation subsequences, scaled output units (y_scale = "
          f"{float(r.model.y_scale[0]):.2f} degC);\n'free RMSE' = open-loop error over 124 steps (12.4 min), "
          "best checkpoint; nu = stability residual (< 0: ISS condition met).")


if __name__ == "__main__":
    main()
