r"""A compiled interior-point solver for the lifted NNARX problem of eq. (16): ``MPC(solver="compiled")``.

IPOPT solves the lifted NNARX problem (:mod:`tcu_lib.control.ocp`) in a few iterations from the warm start,
but each call spends about a millisecond before its first iteration (problem set-up, MUMPS's symbolic
analysis) and another per iteration on a sparse factorisation of a 150-row KKT system. The problem itself is
small: 44 free inputs, 30 predicted outputs that follow from them, 8 terminal rows. This module solves the
same problem with a primal-dual interior-point method written for its structure, in C
(``csrc/nnarx_ip.c``), compiled once with the system's C compiler and cached on disk.

Method (the same KKT point as IPOPT's; the tests compare both from several states):

* **Outputs eliminated.** Each iterate simulates :math:`\bar y_{i+1} = \eta(\bar x_i, \bar u_i)` (eq. 6)
  from the inputs, so the dynamics rows always hold and only the terminal rows
  :math:`\bar y_{N_p-N+j} - y^{eq}_j = s^+_j - s^-_j` remain as constraints.
* **Exact Newton step.** The Hessian of the Lagrangian is condensed onto the free inputs with the forward
  sensitivities :math:`S = \partial \bar y / \partial \bar u` and the adjoints :math:`\mu_i` of the dynamics
  rows (the lifted Newton method):

  .. math::  W = \sum_i \mu_i \, Z_i^\top \nabla^2 \eta(z_i) Z_i + 2 w \sum_{k} S_k^\top S_k, \qquad
             \nabla^2 \eta(z) = y_s A^\top \mathrm{diag}(U_0 \odot \tanh''(A z + c)) A

  with :math:`Z_i = \partial z_i / \partial \bar u` (eqs. 7, 9-10). The slacks are eliminated from the
  barrier KKT system, which leaves one dense positive definite system in the free inputs (a Cholesky
  factorisation; when it is not positive definite a multiple of the identity is added, 1e-4 first, grown by
  100 and then by 8 until it is, starting from a third of the last one if the previous iteration needed one:
  IPOPT's schedule, except that IPOPT remembers the last correction across iterations without one).
  Near a solution both slacks of a terminal row go to zero and the eliminated system would carry a huge
  :math:`J^\top D^{-1} J`; it is solved instead in an equivalent form with a bounded
  :math:`G = \min(D^{-1}, 10^6)` and two steps of iterative refinement on the unmodified system.
* **IPOPT's rules elsewhere**, so that both stop at the same point: the gradient-based scaling of the
  objective (by :math:`\min(1, 100 / \|\nabla f(x_0)\|_\infty)`, 0.01 for :math:`\rho = 10^4`), the
  monotone barrier update (:math:`\kappa_\mu = 0.2`, :math:`\theta_\mu = 1.5`,
  :math:`\kappa_\epsilon = 10`), fraction to the boundary :math:`\tau = \max(0.99, 1 - \mu)`, the
  bound-multiplier safeguard :math:`\kappa_\Sigma = 10^{10}`, and the scaled optimality error for
  termination (Waechter & Biegler 2006, eq. 5, its scaling taken over the terminal and bound multipliers)
  with the MPC's ``tol``.
  Globalisation by backtracking on the l1 merit function with one second-order correction of the full
  step, instead of IPOPT's filter; no restoration phase.

A solve that does not converge (iteration limit, line search, a stalled warm start, a non-finite model
output) is reported as a failure; :class:`~tcu_lib.control.mpc.MPC` then solves the same problem again, a
warm solve from the same plan with cold multipliers on this solver, a cold one with IPOPT, so the fallback
policy of the controller is unchanged.

Speed (``benchmarks/bench_mpc.py``, closed loop of 400 ticks, 2026-12-22): ticks about 6x faster than
IPOPT's in the median; warm solves take IPOPT's number of iterations or fewer in the median
(``benchmarks/bench_compiled.py``); an iteration cost 0.15-0.2 ms on these machines before the changes of
2026-12-23 and about 0.1 ms after them, about half of it the condensed Hessian (perf, by hand). Where a
sum's order allows it, the dense linear algebra runs several independent sums side by side in short vectors
(the Hessian's kernel; :math:`K^{-1} J^\top` for all terminal rows in one pass; the :math:`J^\top G J` term
of K column block by column block), and an iteration's derivatives reuse the forward pass of the line
search's accepted point instead of simulating it again: on 2026-12-23 those took 24 % off the time spent in
C over the 420 solves of a closed loop, with the same bytes out (``benchmarks/bench_csolver.py --against
c9a525f``: the same solves replayed on both builds, interleaved, in one process); the Hessian's update of W
eight columns at a time with AVX (instead of four) another 5-11 % (``--against 599e246``).

A warm solve whose optimality error has not fallen tenfold in :data:`STALL_ITERS` iterations stops
(``ip_warm_start_stalled``): started near the end of the central path with a wrong guess of the active
bounds, an interior-point method can jam, its steps cut to a few 1e-3 by the fraction to the boundary; the
MPC then solves again from the same plan with cold multipliers (IPOPT's cold-start rules), on this
solver.

Build: ``gcc -O3 -fPIC -shared -ffp-contract=off -std=c99``, plus ``-mavx2`` on a CPU with AVX2 (no fused
multiply-adds and no reassociation, so the results do not depend on the CPU's instruction set: builds with
``-O2``, ``-O3``, ``-O3 -mavx2`` and ``-O3 -march=native`` gave identical bytes on the benchmark's solves,
and ``tests/test_compiled.py`` compares the builds with and without AVX2), into ``build/cache/`` under a
name made of the hash of the source, the flags and the compiler (its command, with any arguments of
``$CC``, and its ``--version`` line); written to a
temporary file and renamed, so concurrent test workers never load a half-written library.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import re
import shlex
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..paths import BUILD
from .ocp import OCP

SOURCE = Path(__file__).with_name("csrc") / "nnarx_ip.c"


def cpu_flags(cpuinfo: str | None = None) -> tuple[str, ...]:
    """``("-mavx2",)`` on an x86-64 CPU with AVX2 (the ``flags`` line of ``/proc/cpuinfo``), else ``()``:
    the short-vector loops (the Hessian's kernel, K and :math:`K^{-1} J^\top`) then run on four doubles
    instead of two (same bytes; for the kernel alone ~15 % less time per solve)."""
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return ()
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return ()
    return ("-mavx2",) if re.search(r"^flags\s*:.*\bavx2\b", cpuinfo, re.MULTILINE) else ()


#: Compiler flags: optimised, position independent, no contraction into FMA (CPU-independent results),
#: AVX2 where the CPU has it (:func:`cpu_flags`).
CFLAGS = ("-O3", "-fPIC", "-shared", "-ffp-contract=off", "-std=c99", *cpu_flags())
#: Folder of the compiled library (git-ignored; ``$TCU_CACHE_DIR`` overrides).
CACHE = BUILD / "cache"
#: Status of the C solver -> the MPC's status string (IPOPT's names where the meaning is the same).
STATUS = {0: "Solve_Succeeded", 1: "Maximum_Iterations_Exceeded", 2: "Invalid_Number_Detected",
          3: "ip_line_search_failed", 4: "ip_factorization_failed", 5: "ip_warm_start_stalled"}
#: Iteration limit of one compiled solve (a warm solve takes 1-30, a cold one 15-90).
MAX_ITER = 200
#: A warm solve whose optimality error has not fallen tenfold in this many iterations stops as
#: ``ip_warm_start_stalled`` (the MPC then solves again from the same plan with cold multipliers). The
#: successful warm solves of bench_mpc's closed loop cut it tenfold every few iterations; the stalled ones
#: (about 1 in 50) ran to the iteration limit with steps of a few 1e-3.
STALL_ITERS = 20

_lib: Any = None


def compiler() -> tuple[str, ...]:
    """The C compiler's command: ``$CC`` (split like a shell would, so ``CC="gcc -m64"`` works) or gcc, its
    program resolved on PATH; a clear error when there is none."""
    cc = os.environ.get("CC", "gcc")
    try:
        words = shlex.split(cc)
    except ValueError as exc:  # an unbalanced quote
        raise RuntimeError(f"MPC(solver='compiled'): CC={cc!r} is not a command line ({exc})") from None
    path = shutil.which(words[0]) if words else None
    if path is None:
        raise RuntimeError(f"MPC(solver='compiled') needs a C compiler: {cc!r} was not found on PATH "
                           f"(install gcc, or set CC); solver='ipopt' needs none")
    return (path, *words[1:])


@functools.cache
def compiler_identity(command: tuple[str, ...]) -> str:
    """The command and the first line of ``<command> --version`` (name and version; part of the cache key,
    so that another compiler, an upgraded one or other arguments in ``$CC`` build their own library)."""
    res = subprocess.run([*command, "--version"], capture_output=True, text=True, check=False)
    lines = res.stdout.strip().splitlines()
    return f"{' '.join(command)}: {lines[0] if lines else ''} (exit {res.returncode})"


def library_path(source: Path = SOURCE) -> Path:
    """Where the compiled ``source`` lives: ``<cache>/<stem>-<hash of source, flags, machine, compiler>.so``
    (``nnarx_ip-...so`` for this module's solver; :mod:`tcu_lib.control.linear_qp` builds its own)."""
    cache = Path(os.environ.get("TCU_CACHE_DIR", "") or CACHE)
    key = hashlib.sha256(source.read_bytes() + " ".join(CFLAGS).encode() + platform.machine().encode()
                         + compiler_identity(compiler()).encode())
    return cache / f"{source.stem}-{key.hexdigest()[:16]}.so"


def build(force: bool = False, source: Path = SOURCE) -> Path:
    """Compile ``source`` (default ``csrc/nnarx_ip.c``) into the cache unless it is there already; returns
    the library's path."""
    target = library_path(source)
    if target.exists() and not force:
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{source.stem}-", suffix=".so.tmp")
    os.close(fd)
    try:
        compile_library(source, Path(tmp))
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target


def compile_library(source: Path, target: Path) -> None:
    """``source`` (a C file of ``csrc/``) compiled into the shared library ``target`` with
    :func:`compiler` and :data:`CFLAGS`; a clear error with the compiler's messages when that fails."""
    cmd = [*compiler(), *CFLAGS, "-o", str(target), str(source), "-lm"]
    res = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise RuntimeError(f"building {source.name} failed ({' '.join(cmd)}):\n{res.stderr}")


def load() -> Any:
    """The compiled library (built on first use), with the argument types of its functions."""
    global _lib
    if _lib is None:
        _lib = load_library(build())
    return _lib


def load_library(path: Path) -> Any:
    """The library at ``path`` (a build of ``csrc/nnarx_ip.c``) with the argument types of its functions."""
    lib = ctypes.CDLL(str(path))
    i, d, p = ctypes.c_int, ctypes.c_double, ctypes.c_void_p
    lib.nip_create.restype = p
    lib.nip_create.argtypes = [i, i, i, p, p, p, d, d, d, d]
    lib.nip_free.restype = None
    lib.nip_free.argtypes = [p]
    lib.nip_solve.restype = i
    lib.nip_solve.argtypes = [p, p]
    lib.nip_simulate.restype = i
    lib.nip_simulate.argtypes = [p, p, p, p]
    lib.nip_derivatives.restype = i
    lib.nip_derivatives.argtypes = [p, p, d, d, p, p, p, p, i, p, p, p]
    lib.nip_buffer_size.restype = i
    lib.nip_buffer_size.argtypes = [i, i]
    return lib


class BufferLayout:
    """Named fields laid one after the other in one buffer of doubles, as a C solver reads them: ``slices``
    (name -> slice, in order) and the length ``n``."""

    def __init__(self, sizes: list[tuple[str, int]]):
        self.slices: dict[str, slice] = {}
        n = 0
        for name, size in sizes:
            self.slices[name] = slice(n, n + size)
            n += size
        self.n = n


class Layout(BufferLayout):
    """Offsets of the one buffer :func:`nip_solve` reads and writes (the order of ``csrc/nnarx_ip.c``)."""

    def __init__(self, N: int, Np: int):
        super().__init__([("x0", 3 * N), ("scalars", 4), ("yeq", N), ("ulb", 2 * Np), ("uub", 2 * Np),
                          ("U", 2 * Np), ("sp", N), ("sm", N), ("lamx", 2 * Np + 2 * N), ("nu", N), ("Y", Np),
                          ("lamdyn", Np), ("opts", 7), ("info", 7)])


class CompiledSolver:
    r"""The lifted NNARX problem of ``ocp`` on the compiled interior-point solver, called like CasADi's
    ``nlpsol`` of ``ocp.nlp``: ``solver(x0=, p=, lbx=, ubx=, lbg=, ubg=[, lam_x0=, lam_g0=])`` returns a dict
    with ``x``, ``f``, ``lam_x``, ``lam_g`` and, so that the MPC need not unpack and evaluate the plan again,
    ``U`` (the plan, Np x 2), ``y`` (:math:`\bar y_0..\bar y_{N_p}`), ``x_N``, ``stage`` and ``penalty``
    (:attr:`OCP.evaluate`'s outputs);
    :meth:`stats` gives ``return_status``, ``iter_count``, ``success`` and ``t_wall_total``.

    Parameters
    ----------
    ocp : OCP
        A lifted NNARX problem (``formulation="lifted"``).
    tol : float
        Tolerance of the scaled optimality error (IPOPT's ``tol``).
    warm : bool
        Start from the given multipliers near the end of the central path (barrier parameter ``mu_warm``
        and bound pushes of 1e-9, as the MPC's warm IPOPT), else IPOPT's cold start (mu 0.1, pushes 1e-2).
    max_iter : int
        Iteration limit (:data:`MAX_ITER`; the MPC's ``max_iter``, ``max_wall_time`` and ``ipopt_options``
        apply to its IPOPT solves only). The call's ``lbg``/``ubg`` are accepted and ignored: the problem's
        constraints are equalities.
    mu_warm : float
        Initial barrier parameter of a warm solve.
    stall_iters : int
        :data:`STALL_ITERS`: a warm solve stops when its optimality error has not fallen tenfold in this many
        iterations.
    verbose : bool
        Print one line per iteration to stderr (barrier parameter, infeasibilities, step sizes).
    """

    def __init__(self, ocp: OCP, tol: float = 1e-8, warm: bool = False, max_iter: int = MAX_ITER,
                 mu_warm: float = 1e-9, verbose: bool = False, stall_iters: int = STALL_ITERS):
        if not ocp.lifted:
            raise ValueError("CompiledSolver: only the lifted NNARX problem (MPC(model=NNARX, formulation="
                             f"'lifted')) has a compiled solver, got {ocp.m.kind} / {ocp.formulation!r}")
        for name, val in (("max_iter", max_iter), ("stall_iters", stall_iters)):
            if not (isinstance(val, int) and val >= 1):
                raise ValueError(f"CompiledSolver: {name} must be an integer >= 1, got {val!r}")
        self.ocp, self.warm = ocp, bool(warm)
        m = ocp.m
        wts = m.weights()
        # eta(z) = yb + ys (U0 tanh(A z + c) + b0), z in plant units (the scaling folded in, eq. 10)
        A, c = (np.ascontiguousarray(v, dtype=float) for v in wts.first_layer())
        U0 = np.ascontiguousarray(wts.U0, dtype=float)
        self._lib = load()
        self._handle = self._lib.nip_create(m.N, ocp.Np, A.shape[0], A.ctypes.data, c.ctypes.data,
                                            U0.ctypes.data, float(wts.b0), float(wts.y_scale),
                                            float(wts.y_bias), float(ocp.lam))
        if not self._handle:
            raise MemoryError("CompiledSolver: nip_create returned NULL")
        self.layout = Layout(m.N, ocp.Np)
        if self._lib.nip_buffer_size(m.N, ocp.Np) != self.layout.n:  # the C side reads the same offsets
            raise RuntimeError(f"CompiledSolver: Layout has {self.layout.n} entries, csrc/nnarx_ip.c reads "
                               f"{self._lib.nip_buffer_size(m.N, ocp.Np)}: the two disagree")
        self._buf = np.zeros(self.layout.n)
        self._v = {name: self._buf[sl] for name, sl in self.layout.slices.items()}  # views into the buffer
        self._v["opts"][:] = [tol, float(max_iter), mu_warm if warm else 0.1, 1e-9 if warm else 1e-2,
                              1.0 if warm else 0.0, 1.0 if verbose else 0.0, float(stall_iters)]
        self.opts = self._v["opts"]
        self._ptr = self._buf.ctypes.data
        self._sim = (np.zeros(3 * m.N), np.zeros(2 * ocp.Np), np.zeros(ocp.Np))
        V, G = ocp.V, ocp.G
        self._su, self._ssp, self._ssm = V.slices["U"], V.slices["sp"], V.slices["sm"]
        self._sy, self._sdyn, self._sterm = V.slices["Y"], G.slices["dyn"], G.slices["term"]
        # the buffer holds U, sp, sm one after the other (and their bound multipliers likewise): one gather
        # from the NLP's variables and one scatter back (_iw: their indices in w)
        sl = self.layout.slices
        idx = np.arange(V.n)
        self._iw = np.concatenate([idx[self._su], idx[self._ssp], idx[self._ssm]])
        self._bw = slice(sl["U"].start, sl["sm"].stop)
        if not self._bw.stop - self._bw.start == sl["lamx"].stop - sl["lamx"].start == len(self._iw):
            raise RuntimeError("CompiledSolver: the buffer's U, sp, sm and lamx do not match the NLP's")
        self._stats: dict = {}

    def __del__(self):
        handle, lib = getattr(self, "_handle", None), getattr(self, "_lib", None)
        if handle and lib is not None:
            lib.nip_free(handle)
            self._handle = None

    def outputs(self, x: np.ndarray, U: np.ndarray) -> np.ndarray:
        r""":math:`\bar y_1..\bar y_{N_p}` of the model from state ``x`` (eq. 7) under the plan ``U``
        (Np, 2): :attr:`OCP.rollout` and :attr:`OCP.outputs` in one compiled call (NaN if not finite)."""
        xb, ub, yb = self._sim
        xb[:] = x
        ub[:] = np.asarray(U, dtype=float).ravel()
        if self._lib.nip_simulate(self._handle, xb.ctypes.data, ub.ctypes.data, yb.ctypes.data):
            return np.full(self.ocp.Np, np.nan)
        return yb.copy()

    def derivatives(self, x: np.ndarray, r: float, U: np.ndarray, nu: np.ndarray, lbu: np.ndarray,
                    ubu: np.ndarray, cost_weight: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        r"""What the C solver's Newton step is built from, at the plan ``U`` (Np, 2) with terminal multipliers
        ``nu`` (N) and input bounds ``lbu``, ``ubu`` (Np, 2): the outputs :math:`\bar y_1..\bar y_{N_p}`, the
        gradient of the objective of eq. (16a) and the condensed Hessian of :math:`f + \nu^\top c` in the
        free inputs (those with ``lbu < ubu``, in the order of ``U.ravel()``). For checking against an
        independent route (``tests/test_compiled.py``)."""
        Np = self.ocp.Np
        arrs = [np.ascontiguousarray(a, dtype=float).ravel() for a in (x, lbu, ubu, U, nu)]
        nv = int(np.sum(arrs[2] > arrs[1]))
        Y, W, g = np.zeros(Np), np.zeros(nv * nv), np.zeros(nv)
        n = self._lib.nip_derivatives(self._handle, arrs[0].ctypes.data, float(r), float(cost_weight),
                                      arrs[1].ctypes.data, arrs[2].ctypes.data, arrs[3].ctypes.data,
                                      arrs[4].ctypes.data, 1, Y.ctypes.data, W.ctypes.data, g.ctypes.data)
        if n < 0:
            raise ValueError("CompiledSolver.derivatives: the model's outputs are not finite along the plan")
        return Y, g, W.reshape(nv, nv)

    def __call__(self, *, x0, p, lbx, ubx, lbg=0.0, ubg=0.0, lam_x0=None, lam_g0=None) -> dict:
        t0 = time.perf_counter()
        ocp, v, b = self.ocp, self._v, self._buf
        Np, N, nx = ocp.Np, ocp.m.N, ocp.m.nx
        w0, p = np.asarray(x0, dtype=float).ravel(), np.asarray(p, dtype=float).ravel()
        lbx, ubx = np.asarray(lbx, dtype=float).ravel(), np.asarray(ubx, dtype=float).ravel()
        su, iw, bw = self._su, self._iw, self._bw
        v["x0"][:] = p[:nx]
        r, rho, wc = float(p[nx]), float(p[2 * nx + 1]), float(p[2 * nx + 2])
        soft = bool((ubx[self._ssp] > 0.0).all())
        lbu, ubu = lbx[su], ubx[su]
        # IPOPT's gradient-based scaling of the objective at the initial point (nlp_scaling_max_gradient
        # 100; fixed variables left out): the solver runs on sigma * f, whose multipliers are sigma times
        # the problem's, with the same tolerance and barrier parameters as IPOPT's scaled problem. The
        # tracking term's largest entry is 2 wc max|y - r| (rounding is monotone: for a finite 2 wc the same
        # number as the largest of the products; the MPC's cost weights are 0 or 1)
        grad = max(rho if soft else 0.0, wc * ocp.lam if (ubu > lbu).any() else 0.0,
                   2.0 * wc * float(np.abs(w0[self._sy][:Np - 1] - r).max(initial=0.0)))
        sigma = min(1.0, 100.0 / grad) if grad > 0.0 else 1.0
        v["scalars"][:] = (r, sigma * rho, sigma * wc, 1.0 if soft else 0.0)
        v["yeq"][:] = p[nx + 1:2 * nx + 1][ocp.soft]
        v["ulb"][:], v["uub"][:], b[bw] = lbu, ubu, w0[iw]
        if lam_x0 is not None and lam_g0 is not None:
            lx, lg = np.asarray(lam_x0, dtype=float).ravel(), np.asarray(lam_g0, dtype=float).ravel()
            np.multiply(lx[iw], sigma, out=v["lamx"])
            np.multiply(lg[self._sterm], sigma, out=v["nu"])
        else:
            v["lamx"][:] = 0.0
            v["nu"][:] = 0.0
        # outputs of a solve that stops before its first iteration (a non-finite model output at the guess)
        v["info"][:] = (np.nan, 0.0, np.nan, np.nan, np.nan, 0.0, 0.0)
        v["Y"][:], v["lamdyn"][:] = np.nan, np.nan
        code = self._lib.nip_solve(self._handle, self._ptr)
        U, Y, sp, sm, info = v["U"], v["Y"], v["sp"], v["sm"], v["info"]
        w = np.empty(ocp.V.n)
        w[iw], w[self._sy] = b[bw], Y
        lam_x = np.zeros(ocp.V.n)
        lam_x[iw] = v["lamx"] / sigma
        lam_g = np.empty(ocp.G.n)
        lam_g[self._sdyn], lam_g[self._sterm] = v["lamdyn"] / sigma, v["nu"] / sigma
        # the plan's outputs, terminal state and cost parts (OCP.evaluate), from the simulated outputs
        y = np.empty(Np + 1)
        y[0], y[1:] = p[nx - 3], Y
        Um = U.reshape(Np, 2)
        stage = float(((y[:Np] - r) ** 2).sum() + ocp.lam * Um.sum())
        last = np.empty((N, 3))  # eq. (7): [y, u_heat, u_cool] of each of the last N stages
        last[:, 0], last[:, 1:] = Y[Np - N:], Um[Np - N:]
        x_N = last.ravel()
        status = STATUS.get(int(code), "unknown")
        self._stats = {"return_status": status, "success": code == 0, "iter_count": int(info[1]),
                       "mu": float(info[2]), "dual_inf": float(info[3]), "primal_inf": float(info[4]),
                       "inertia_corrections": int(info[5]), "second_order_corrections": int(info[6]),
                       "obj_scale": sigma,
                       "t_wall_total": time.perf_counter() - t0}
        return {"x": w, "f": float(info[0]) / sigma, "lam_x": lam_x, "lam_g": lam_g, "U": Um.copy(), "y": y,
                "x_N": x_N, "stage": stage, "penalty": float(rho * (sp.sum() + sm.sum()))}

    def stats(self) -> dict:
        """Statistics of the last call (IPOPT's keys where they exist)."""
        return dict(self._stats)
