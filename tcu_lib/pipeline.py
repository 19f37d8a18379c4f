"""Execute the numbered notebooks in order with papermill (``make paper``, and the notebook tests).

Executed copies go to ``build/`` (never over the sources). The run stops at the first failing notebook and
names it and the failing cell. Wall time is printed per notebook and in total; the full run of the committed
study (every numbered notebook into the repository, not quick) also records them, with the state of the caches
it found, as ``benchmarks/results/paper-<UTC stamp>.json`` (:mod:`tcu_lib.perf`; not with
``$TCU_BENCH_NO_RECORD=1``).

The pipeline sets the study folder of the notebooks it runs (``$TCU_STUDY_ROOT``, :mod:`tcu_lib.paths`):
the repository by default, so that ``make paper`` writes the committed ``data/ models/ figures/ results/``
(and notebook 05 the README's results block), or ``--root DIR``. Parameters are passed with papermill's
syntax, ``-p NAME VALUE`` (values parsed as papermill does: ``True``, ``3``, ``0.5``, else a string); a
name that none of the notebooks declares is an error, before anything runs.

Usage::

    python -m tcu_lib.pipeline                          # the full study into the committed folders
    python -m tcu_lib.pipeline --quick --root /tmp/x    # quick mode, every folder under /tmp/x
    python -m tcu_lib.pipeline --root build/oil -p variant oil     # the study of another unit
    python -m tcu_lib.pipeline notebooks/05_experiments.ipynb --root build/lam10 -p lam 10
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from . import paths, perf

#: The folder parameters a notebook may declare (empty by default: the study folder, :mod:`tcu_lib.paths`).
FOLDER_PARAMETERS = ("data_dir", "models_dir", "figures_dir", "results_dir")
#: The plant variant of the committed study (another one needs its own ``--root``).
COMMITTED_VARIANT = "water"
#: Notebook 07's default ``cache_dir`` (its parameters cell), whose state a full run records.
SWEEP_CACHE = paths.BUILD / "sweep-cache"


def parse_value(text: str):
    """A ``-p`` value as papermill reads it: ``True``/``False``/``None``, an int, a float, else the string."""
    if text in ("True", "False", "None"):
        return {"True": True, "False": False, "None": None}[text]
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


@contextlib.contextmanager
def study_folder(root: Path) -> Iterator[None]:
    """Set ``$TCU_STUDY_ROOT`` to ``root`` for the kernels started inside (restored afterwards)."""
    old = os.environ.get(paths.ENV_ROOT)
    os.environ[paths.ENV_ROOT] = str(root)
    try:
        yield
    finally:
        if old is None:
            del os.environ[paths.ENV_ROOT]
        else:
            os.environ[paths.ENV_ROOT] = old


def numbered_notebooks(folder: Path = paths.NOTEBOOKS) -> list[Path]:
    """The study's notebooks ``NN_*.ipynb`` in their numeric order."""
    return sorted(p for p in folder.glob("[0-9][0-9]_*.ipynb"))


class NotebookFailed(RuntimeError):
    """A notebook raised; the message names the notebook and the cell."""


def run_notebook(nb: Path, out: Path, parameters: dict, timeout_s: int = 1800) -> float:
    """Execute one notebook with papermill; return its wall time [s].

    Only parameters that the notebook declares in its ``parameters`` cell are passed (others are dropped, so
    every notebook can be called with the same folder set).

    Raises
    ------
    NotebookFailed
        With the notebook's name, the failing cell's index and execution count, and the error.
    """
    import papermill as pm
    from papermill.exceptions import PapermillExecutionError

    declared = pm.inspect_notebook(str(nb))
    params = {k: v for k, v in parameters.items() if k in declared}
    out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    try:
        pm.execute_notebook(str(nb), str(out), parameters=params, kernel_name="python3",
                            cwd=str(paths.ROOT), execution_timeout=timeout_s, progress_bar=False)
    except PapermillExecutionError as exc:
        raise NotebookFailed(f"notebook {nb.name} failed in cell {exc.cell_index} (execution count "
                             f"{exc.exec_count}): {exc.ename}: {exc.evalue}\n"
                             f"  executed copy: {out}") from None
    return time.perf_counter() - t0


def check_parameters(notebooks: list[Path], parameters: dict, root: Path) -> None:
    """Refuse, before anything runs, a parameter no notebook of the run declares, and another plant variant
    than the committed study's in the repository's own folders."""
    import papermill as pm

    declared = set()
    for nb in notebooks:
        declared |= set(pm.inspect_notebook(str(nb)))
    unknown = sorted(set(parameters) - declared)
    if unknown:
        names = [nb.name for nb in notebooks]
        raise ValueError(f"unknown parameter(s) {', '.join(unknown)}: none of {names} declares them "
                         f"(declared: {', '.join(sorted(declared))})")
    variant = parameters.get("variant", COMMITTED_VARIANT)
    if root == paths.ROOT and variant != COMMITTED_VARIANT:
        raise ValueError(f"variant {variant!r}: the committed study is of the {COMMITTED_VARIANT!r} unit; "
                         "run another variant into its own folder with --root DIR")


def run_all(notebooks: list[Path], build_dir: Path, quick: bool = False, root: Path | None = None,
            parameters: dict | None = None, echo=print) -> dict[str, float]:
    """Run ``notebooks`` in order in the study folder ``root`` (default: the repository); return wall times
    by notebook name. Stops at the first failure. ``parameters`` go to every notebook that declares them."""
    root = paths.ROOT if root is None else paths.resolve(root)
    params = {**(parameters or {}), "quick": quick} if quick else dict(parameters or {})
    check_parameters(notebooks, params, root)
    for name in FOLDER_PARAMETERS:  # a folder given here is relative to the caller's working directory
        if str(params.get(name, "")).strip():
            params[name] = str(paths.resolve(params[name]))
    times = {}
    with study_folder(root):
        for nb in notebooks:
            echo(f"==> {nb.name}{' (quick)' if quick else ''} -> {root}")
            dt = run_notebook(nb, build_dir / nb.name, params)
            times[nb.name] = dt
            echo(f"    {nb.name}: {dt:6.1f} s")
    return times


def cache_state(parameters: dict) -> dict[str, int | bool]:
    """What the run finds cached: the runs and models of notebook 07's sweep cache (its ``cache_dir``, by
    default ``build/sweep-cache``) and whether the compiled solvers of :mod:`tcu_lib.control` are built."""
    from .control import compiled, linear_qp

    cache = paths.resolve(parameters["cache_dir"]) if str(parameters.get("cache_dir", "")).strip() else \
        SWEEP_CACHE
    return {"sweep_runs": len(list((cache / "runs").glob("*.json"))),
            "sweep_models": len(list((cache / "models").glob("*.json"))),
            "compiled_solvers_built": all(compiled.library_path(src).exists()
                                          for src in (compiled.SOURCE, linear_qp.SOURCE))}


def record_full_run(times: dict[str, float], total: float, context: dict, before: dict, parameters: dict,
                    folder: Path | None = None) -> Path:
    """Write the record of a full run of the committed study (module notes) into ``folder`` (default
    :data:`tcu_lib.perf.RESULTS`): the wall time per notebook and in total, and the caches before and after
    the run (warm: nothing computed into them)."""
    after = cache_state(parameters)
    computed = after["sweep_runs"] - before["sweep_runs"], after["sweep_models"] - before["sweep_models"]
    warm = "warm" if computed == (0, 0) else "cold for those"
    notes = [f"sweep cache ({SWEEP_CACHE.relative_to(paths.ROOT).as_posix()} unless `-p cache_dir`): "
             f"{before['sweep_runs']} runs and {before['sweep_models']} models before, {computed[0]} runs "
             f"and {computed[1]} models computed into it: {warm}",
             "compiled solvers (build/cache): "
             + ("built before the run" if before["compiled_solvers_built"] else "built during the run")]
    if parameters:
        notes.append("parameters: " + ", ".join(f"{k} = {v!r}" for k, v in sorted(parameters.items())))
    table = perf.Table("Wall time per notebook", ("notebook", "wall [s]"),
                       (*((name, dt) for name, dt in times.items()), ("total", total)), ("", ".1f"))
    record = perf.Record("paper", "The study's wall times (`make paper`)", (table,), (), tuple(notes),
                         perf.finish_context(context))
    return perf.write_record(record, perf.RESULTS if folder is None else folder)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("notebooks", nargs="*", help="notebooks to run (default: all numbered ones, in order)")
    ap.add_argument("--quick", action="store_true", help="pass quick=True (short runs, as make test does)")
    ap.add_argument("--root", type=Path, help="study folder: data/ models/ figures/ results/ under it "
                    "(default: the repository's committed folders)")
    ap.add_argument("--build", type=Path, help="folder for executed notebooks (default: build/, or "
                    "ROOT/build with --root)")
    ap.add_argument("-p", "--parameter", nargs=2, action="append", default=[], metavar=("NAME", "VALUE"),
                    help="a notebook parameter, papermill's syntax (repeatable)")
    args = ap.parse_args(argv)
    nbs = [Path(p).resolve() for p in args.notebooks] or numbered_notebooks()
    build = args.build or (paths.BUILD if args.root is None else paths.resolve(args.root) / "build")
    parameters = {name: parse_value(value) for name, value in args.parameter}
    full = not args.notebooks and args.root is None and not args.quick and not perf.recording_disabled()
    if full:  # the committed study: its wall times are recorded
        context = perf.start_context(["-m", "tcu_lib.pipeline", *(sys.argv[1:] if argv is None else argv)])
        before = cache_state(parameters)
    t0 = time.perf_counter()
    try:
        times = run_all(nbs, build, quick=args.quick, root=args.root, parameters=parameters)
    except ValueError as exc:  # a refused parameter: nothing ran
        print(f"\nREFUSED: {exc}", file=sys.stderr)
        return 2
    except NotebookFailed as exc:
        print(f"\nFAILED: {exc}", file=sys.stderr)
        return 1
    total = time.perf_counter() - t0
    print("\nwall time per notebook:")
    for name, dt in times.items():
        print(f"  {name:40s} {dt:7.1f} s")
    print(f"  {'total':40s} {total:7.1f} s")
    if full:
        print(f"record: {record_full_run(times, total, context, before, parameters)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
