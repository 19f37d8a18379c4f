"""The compiled NN-MPC solver's C code (tcu_lib/control/csrc/nnarx_ip.c) against another revision of it.

A change of the C solver that should only make it faster must give the same bytes and take less time. This
benchmark records every call the compiled solver gets in one closed loop (bench_mpc's reference and plant,
seed 1, on the study's committed NNARX ``models/nnarx.json``, starts one after the other), builds the
source of the working tree and that of a git revision with the same compiler and flags, and replays each
recorded call on both libraries in turn (which one goes first alternates, so that a machine speeding up or
slowing down affects both alike), the best of ``--repeat`` passes per call. Timed: ``nip_solve`` alone (the
C function, none of the Python around it).

Printed and recorded (:mod:`tcu_lib.perf`, ``benchmarks/results/``; ``--no-record``: print only): a
Markdown table (median, mean, p99 and total time per solve for both builds) and the ratios; how
many solves gave other bytes on the two builds (the whole buffer the C code writes: plan, slacks,
multipliers, outputs, status and iteration counts, and the return code), and whether the working tree's
replay gives the bytes the closed loop itself got (a solve that depended on an earlier one through the
solver's memory would not).

Run: ``.venv/bin/python benchmarks/bench_csolver.py [--against REV] [--repeat N]`` (REV defaults to
``HEAD``, so the uncommitted edits of the C file are what is measured; about a minute). The two builds go to
a temporary folder; the closed loop builds the working tree's library into ``build/cache`` as any compiled
MPC does, if it is not there yet.
"""

from __future__ import annotations

import argparse
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_mpc import REFERENCE

from tcu_lib import paths, perf
from tcu_lib.control import MPC, compiled
from tcu_lib.loop.simulate import run_closed_loop
from tcu_lib.models.nnarx import NNARX
from tcu_lib.plant import TCUPlant


def recorded_calls(model: NNARX) -> tuple[MPC, list[tuple[np.ndarray, int, bytes]]]:
    """The buffers ``nip_solve`` received in one closed loop (copies taken just before each call), with what
    the call returned and wrote into the buffer."""
    mpc = MPC(model, solver="compiled", parallel_starts=False)
    calls: list[tuple[np.ndarray, int, bytes]] = []
    for solver in {id(s): s for s in (mpc._solver_cold, mpc._solver_warm) if s is not None}.values():
        lib, buf = solver._lib, solver._buf

        class Recording:  # the library as the solver sees it, with nip_solve recording its buffer
            def __getattr__(self, name, lib=lib):
                return getattr(lib, name)

            def nip_solve(self, handle, ptr, lib=lib, buf=buf):
                before = buf.copy()
                code = lib.nip_solve(handle, ptr)
                calls.append((before, int(code), buf.tobytes()))
                return code

        solver._lib = Recording()
    run_closed_loop(TCUPlant(seed=1, T0=40.0), mpc, REFERENCE, int(REFERENCE.duration), delay="measured",
                    budget_s=3.0)
    return mpc, calls


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", default="HEAD", help="git revision of the baseline C source (default HEAD)")
    ap.add_argument("--repeat", type=int, default=3, help="passes over the recorded solves (best of them)")
    args = perf.add_arguments(ap).parse_args()
    if args.repeat < 1:
        ap.error(f"--repeat must be at least 1, got {args.repeat}")
    report = perf.Report("csolver", f"The C solver's code: working tree against {args.against}", args)
    rel = compiled.SOURCE.relative_to(paths.ROOT).as_posix()
    old_src = subprocess.run(["git", "show", f"{args.against}:{rel}"], cwd=paths.ROOT, check=True,
                             capture_output=True, text=True).stdout
    model = NNARX.load(paths.ROOT / "models" / "nnarx.json")
    mpc, calls = recorded_calls(model)
    ocp = mpc.ocp
    w = ocp.m.weights()
    A, c = (np.ascontiguousarray(v, dtype=float) for v in w.first_layer())
    U0 = np.ascontiguousarray(w.U0, dtype=float)
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "baseline.c").write_text(old_src)
        libs = []
        for name, src in (("baseline", Path(tmp) / "baseline.c"), ("working", compiled.SOURCE)):
            compiled.compile_library(src, Path(tmp) / f"{name}.so")
            libs.append(compiled.load_library(Path(tmp) / f"{name}.so"))
        handles = [lib.nip_create(ocp.m.N, ocp.Np, A.shape[0], A.ctypes.data, c.ctypes.data, U0.ctypes.data,
                                  float(w.b0), float(w.y_scale), float(w.y_bias), float(ocp.lam))
                   for lib in libs]
        best = np.full((2, len(calls)), np.inf)
        differ: set[int] = set()  # solves whose bytes differ between the builds
        unlike_loop: set[int] = set()  # solves whose replay on the working tree differs from the loop's
        for rep in range(args.repeat):
            for k, (buf, code_loop, out_loop) in enumerate(calls):
                outs: list[tuple[int, bytes]] = [(0, b""), (0, b"")]
                for b in ((0, 1) if (k + rep) % 2 == 0 else (1, 0)):
                    out = buf.copy()
                    t0 = time.perf_counter()
                    code = libs[b].nip_solve(handles[b], out.ctypes.data)
                    best[b, k] = min(best[b, k], time.perf_counter() - t0)
                    outs[b] = (int(code), out.tobytes())
                if outs[0] != outs[1]:
                    differ.add(k)
                if outs[1] != (code_loop, out_loop):
                    unlike_loop.add(k)
        for lib, h in zip(libs, handles, strict=True):
            lib.nip_free(h)
    ms = 1e3 * best
    report.table(f"nip_solve alone: {len(calls)} solves of one closed loop, best of {args.repeat}",
                 ["build", "median [ms]", "mean [ms]", "p99 [ms]", "total [ms]"],
                 [(name, np.median(t), t.mean(), np.percentile(t, 99), t.sum())
                  for name, t in ((args.against, ms[0]), ("working tree", ms[1]))],
                 ["", ".4f", ".4f", ".3f", ".1f"])
    report.ratio(f"working tree against {args.against}, total", ms[1].sum() / ms[0].sum(),
                 f"total time of the replayed solves, working tree / {args.against}", ".3f")
    report.ratio(f"working tree against {args.against}, per solve", float(np.median(ms[1] / ms[0])),
                 f"median over the solves of (working tree / {args.against})", ".3f")
    first = f" (the first: solve {min(differ)})" if differ else ""
    report.note(f"solves with other bytes on the two builds: {len(differ)} of {len(calls)}{first}; replays "
                f"of the working tree unlike the closed loop's own solve: {len(unlike_loop)}")
    report.finish()

if __name__ == "__main__":
    main()
