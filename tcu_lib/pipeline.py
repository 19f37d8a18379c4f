"""Execute the numbered notebooks in order with papermill (``make paper``, and the notebook tests).

Executed copies go to ``build/`` (never over the sources). The run stops at the first failing notebook and
names it and the failing cell. Wall time is printed per notebook and in total.

Usage::

    python -m tcu_lib.pipeline                  # the full study, writing data/, models/, figures/, results/
    python -m tcu_lib.pipeline --quick --root /tmp/x   # quick mode, every folder under /tmp/x
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from . import paths

#: The folder parameters a notebook may declare; each is redirected under ``--root`` when given.
FOLDER_PARAMETERS = ("data_dir", "models_dir", "figures_dir", "results_dir")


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


def run_all(notebooks: list[Path], build_dir: Path, quick: bool = False, root: Path | None = None,
            echo=print) -> dict[str, float]:
    """Run ``notebooks`` in order; return wall times by notebook name. Stops at the first failure."""
    parameters: dict = {"quick": quick}
    if root is not None:
        for name in FOLDER_PARAMETERS:
            parameters[name] = str(Path(root) / name.removesuffix("_dir"))
        parameters["update_readme"] = False  # the README shows the committed results only
    times = {}
    for nb in notebooks:
        echo(f"==> {nb.name}{' (quick)' if quick else ''}")
        dt = run_notebook(nb, build_dir / nb.name, parameters)
        times[nb.name] = dt
        echo(f"    {nb.name}: {dt:6.1f} s")
    return times


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("notebooks", nargs="*", help="notebooks to run (default: all numbered ones, in order)")
    ap.add_argument("--quick", action="store_true", help="pass quick=True (short runs, as make test does)")
    ap.add_argument("--root", type=Path, help="redirect data/models/figures/results under this folder")
    ap.add_argument("--build", type=Path, default=paths.BUILD, help="folder for executed notebooks")
    args = ap.parse_args(argv)
    nbs = [Path(p).resolve() for p in args.notebooks] or numbered_notebooks()
    t0 = time.perf_counter()
    try:
        times = run_all(nbs, args.build, quick=args.quick, root=args.root)
    except NotebookFailed as exc:
        print(f"\nFAILED: {exc}", file=sys.stderr)
        return 1
    total = time.perf_counter() - t0
    print("\nwall time per notebook:")
    for name, dt in times.items():
        print(f"  {name:40s} {dt:7.1f} s")
    print(f"  {'total':40s} {total:7.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
