"""Speed and accuracy of the simulated TCU (tcu_lib.plant), exact discretization vs a plain RK4 baseline.

Run: ``.venv/bin/python benchmarks/bench_plant.py`` (about 30 s). Prints one table and records it
(:mod:`tcu_lib.perf`, ``benchmarks/results/``; ``--no-record``: print only).

* speed: wall time for 3600 simulated seconds (random binary inputs, noise and drift on), best of
  ``--repeats``; the ratio is against RK4 at the same h = 0.1 s on the same parameters, in this process;
* accuracy: max |T_feed| deviation over 600 s of random switching (deterministic plant) from an RK4
  reference at h = 0.025 s, whose own error is ~1e-10 K;
* cold start: building the cached discretization (matrix exponential) on first use of a parameter set.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from tcu_lib import perf
from tcu_lib.plant import LONG_CIRCUIT, OIL, WATER, TCUParams, TCUPlant, balances, integrators


def wall_time(params: TCUParams, method: str, inputs: np.ndarray, repeats: int) -> float:
    """Best-of-``repeats`` wall time [s] to step a fresh plant through ``inputs``."""
    best = np.inf
    for _ in range(repeats):
        plant = TCUPlant(params, seed=0, method=method)
        step = plant.step
        t0 = time.perf_counter()
        for uh, uc in inputs:
            step(uh, uc)
        best = min(best, time.perf_counter() - t0)
    return best


def feed_trace(params: TCUParams, method: str, inputs: np.ndarray) -> np.ndarray:
    plant = TCUPlant(params.deterministic(), seed=0, method=method)
    return np.array([plant.step(uh, uc)[0] for uh, uc in inputs])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=int, default=3600, help="simulated seconds per timing run")
    ap.add_argument("--repeats", type=int, default=3, help="timing repeats (best is reported)")
    args = perf.add_arguments(ap).parse_args()
    rep = perf.Report("plant", "Plant: exact discretization against RK4 (tcu_lib.plant)", args)

    rng = np.random.default_rng(0)
    inputs = [tuple(int(v) for v in row) for row in rng.integers(0, 2, size=(args.seconds, 2))]
    acc_inputs = [tuple(int(v) for v in row) for row in rng.integers(0, 2, size=(600, 2))]

    cases = [("water", WATER, "exact"), ("water", WATER, "rk4"),
             ("long_circuit", LONG_CIRCUIT, "exact"), ("long_circuit", LONG_CIRCUIT, "rk4"),
             ("oil", OIL, "rk4")]
    baseline = {name: wall_time(p, "rk4", inputs, args.repeats) for name, p, _ in cases if _ == "rk4"}

    rows = []
    for name, p, method in cases:
        integrators._exact_disc.cache_clear()
        balances._layout.cache_clear()
        t0 = time.perf_counter()
        TCUPlant(p, method=method)
        cold = time.perf_counter() - t0
        wall = baseline[name] if method == "rk4" else wall_time(p, method, inputs, args.repeats)
        ref = feed_trace(dataclasses.replace(p, h=0.025), "rk4", acc_inputs)
        err = np.abs(feed_trace(p, method, acc_inputs) - ref).max()
        n_states = 2 * p.hose_cells + 6   # element, tank, cooler, hose cells, 2 sensors, valve
        rows.append((name, method, n_states, wall, 1e6 * wall / args.seconds, args.seconds / wall,
                     baseline[name] / wall, err, 1e3 * cold))
    rep.table(f"{args.seconds} simulated s per run, best of {args.repeats}; baseline = RK4, h = 0.1 s",
              ["variant", "method", "states", "wall [s]", "us/step", "x realtime", "vs RK4", "max|dT| [K]",
               "cold [ms]"], rows, ["", "", "d", ".3f", ".1f", ".0f", ".1f", ".2e", ".1f"])
    for name, method, *_, vs_rk4, _, _ in rows:
        if method == "exact":
            rep.ratio(f"exact against RK4, {name}", vs_rk4, "RK4 wall time / exact wall time, same "
                      f"parameters, h = 0.1 s, {args.seconds} simulated s", ".1f")
    w = wall_time(WATER, "exact", inputs, 1)
    rep.note(f"`make paper` plant share (~30000 s of WATER): about {30000 / args.seconds * w:.2f} s")
    rep.check("plant: <= 0.5 s per 3600 simulated s (water, exact)", w <= 0.5 * args.seconds / 3600)
    rep.finish()

if __name__ == "__main__":
    main()
