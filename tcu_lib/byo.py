"""Bring your own TCU: import logs of a real unit and run the identification and MPC design on them.

One command does it, writing everything under its own folder (never into the committed study)::

    python -m tcu_lib.byo LOG.csv [LOG.csv ...] --root build/myunit [--input-scale 100] [--absent u_cool]

1. Every log is read as a real logger writes it (:func:`tcu_lib.data.load_real_log`): jittered time stamps
   put on a uniform grid of ``--period`` seconds (temperatures interpolated, commands held), gaps longer than
   ``--max-gap`` split a log into separate experiments, inputs in percent converted (``--input-scale``),
   inputs the unit does not have added as zeros (``--absent``). The pieces of the last log (or of
   ``--validation FILE``) are the validation experiments' source: its longest piece validates, all other
   pieces train.
2. The experiments are saved as a data set under ``ROOT/data`` with a manifest that records the files, their
   SHA-256, every regridding choice and that the data come from a real unit (``source: real logs``).
3. The pipeline runs notebooks 02-04 in ``ROOT`` (:mod:`tcu_lib.pipeline`): the linear model by maximum
   likelihood (an input that is zero throughout is treated as absent; a heat-loss term where the
   likelihood-ratio test wants one, ``--loss-term``), the NNARX, the MPC design.
   Notebooks 05 and 06 need the simulated unit (closed-loop experiments, faults) and say so.

``python -m tcu_lib.byo --example DIR`` writes a set of example logs of a heater-only unit to try it with
(the simulator's unit, written as a real logger would: jittered stamps, inputs in percent, a logger stall).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from . import paths
from .data import dataset
from .data.examples import example_log_set
from .data.regrid import load_real_log
from .pipeline import NotebookFailed, run_all

#: Who wrote a data set imported here (its manifest's ``producer``).
PRODUCER = "tcu_lib.byo"
#: The notebooks that run on real logs (05 and 06 need the simulator).
NOTEBOOKS = ("02_linear_model_mle.ipynb", "03_nnarx_training.ipynb", "04_mpc_design.ipynb")


def import_logs(files: list[Path], folder: Path, *, validation: Path | None = None, period_s: float = 1.0,
                max_gap_s: float | None = None, input_scale: float | None = None,
                absent: tuple[str, ...] = ()) -> Path:
    """Read real logs and save them as a data set in ``folder`` (steps 1-2 of the module docstring).

    Returns the manifest's path.

    Raises
    ------
    ValueError
        A log that cannot be read (the message names the file, column and row), or too little data: at least
        one training and one validation experiment are needed.
    """
    files = [paths.resolve(f) for f in files]
    validation = paths.resolve(validation) if validation is not None else files[-1]
    if validation not in files:
        files.append(validation)
    train, records, val = [], [], None
    for f in files:
        got = load_real_log(f, period_s=period_s, max_gap_s=max_gap_s, input_scale=input_scale,
                            absent_inputs=absent)
        records.append(got.record)
        pieces = list(got.pieces)
        if f == validation:
            k = int(np.argmax([len(p) for p in pieces]))
            val = pieces.pop(k)
        train += pieces
    if val is None or not train:
        raise ValueError(f"import_logs: need at least one training and one validation experiment; got "
                         f"{len(train)} training piece(s) from {len(files)} log(s) (give more logs, or split "
                         f"a long one at a gap with --max-gap)")
    meta = {"source": "real logs", "logs": [str(f) for f in files], "validation_log": str(validation),
            "regrid": records, "absent_inputs": list(absent)}
    return dataset.save_dataset(folder, train, val, meta, producer=PRODUCER, log_period_s=period_s)


def write_example(folder: Path, seed: int = 0) -> list[Path]:
    """Example logs of the simulated heater-only unit, written as its logger would (three logs of 40, 40 and
    30 minutes, PI control with random steps between 35 and 75 degC, a 40 s logger stall in the first)."""
    refs, val = dataset.identification_references(seed, 2, 2400, 1800, 35.0, 75.0, 120.0, 600.0)
    files, _ = example_log_set(paths.resolve(folder), np.random.default_rng(seed), [*refs, val],
                               dataset.experiment_seeds(seed, 3), variant="heater_only",
                               stalls=[(900.0, 40.0)])
    return files


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tcu_lib.byo", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("logs", nargs="*", type=Path, help="CSV logs of the unit (columns t, T_feed, T_return, "
                    "u_heat[, u_cool])")
    ap.add_argument("--root", type=Path, help="folder of this unit's study (data/ models/ figures/ under it)")
    ap.add_argument("--validation", type=Path, help="the log whose longest piece validates (default: last)")
    ap.add_argument("--period", type=float, default=1.0, help="log period to regrid to [s] (default 1)")
    ap.add_argument("--max-gap", type=float, help="split a log at a gap longer than this [s] "
                    "(default 2.5 periods)")
    ap.add_argument("--input-scale", type=float, help="inputs are logged in 0..SCALE (100 for percent)")
    ap.add_argument("--absent", nargs="*", default=[], help="inputs the unit does not have (e.g. u_cool)")
    ap.add_argument("--loss-term", default="test", choices=("paper", "loss", "test"),
                    help="eq. (4) with a heat-loss term: decided by the likelihood-ratio test (default), "
                    "always (loss) or never (paper); notebook 02's loss_term")
    ap.add_argument("--quick", action="store_true", help="short runs of the notebooks (as make test does)")
    ap.add_argument("--example", type=Path, metavar="DIR", help="only write example logs of a heater-only "
                    "unit to DIR")
    args = ap.parse_args(argv)
    if args.example is not None:
        for p in write_example(args.example):
            print(f"wrote {p}")
        return 0
    if not args.logs or args.root is None:
        ap.error("give the logs and --root (or --example DIR)")
    root = paths.resolve(args.root)
    if root == paths.ROOT:
        ap.error("--root must be a folder of its own, not the repository (the committed study)")
    try:
        manifest = import_logs(args.logs, root / "data", validation=args.validation, period_s=args.period,
                               max_gap_s=args.max_gap, input_scale=args.input_scale,
                               absent=tuple(args.absent))
    except (ValueError, FileNotFoundError) as exc:
        print(f"REFUSED: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {manifest}")
    nbs = [paths.NOTEBOOKS / nb for nb in NOTEBOOKS]
    try:
        run_all(nbs, root / "build", quick=args.quick, root=root, parameters={"loss_term": args.loss_term})
    except NotebookFailed as exc:  # the notebook's own message, with the failing cell
        print(f"\nFAILED: {exc}", file=sys.stderr)
        return 1
    print(f"\nthe study of your unit is in {root}: models/, figures/; executed notebooks in {root / 'build'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
