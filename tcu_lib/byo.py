"""Bring your own TCU: import logs of a real unit and run the identification and MPC design on them.

One command does it, writing everything under its own folder (never into the committed study)::

    python -m tcu_lib.byo LOG.csv [LOG.csv ...] --root build/myunit [--input-scale 100] [--absent u_cool]
    python -m tcu_lib.byo ONE_LOG.csv --root build/myunit [--validation-fraction 0.25] ...

1. Every log is read as a real logger writes it (:func:`tcu_lib.data.load_real_log`): jittered time stamps
   put on a uniform grid of ``--period`` seconds (temperatures interpolated, commands held), gaps longer than
   ``--max-gap`` split a log into separate experiments, inputs in percent converted (``--input-scale``),
   inputs the unit does not have added as zeros (``--absent``). The pieces of the last log (or of
   ``--validation FILE``) are the validation experiments' source: its longest piece validates, all other
   pieces train. *One log* (the common identification experiment: one PRBS or step test) is split in time
   instead: the last ``--validation-fraction`` of its longest piece validates (default
   :data:`VALIDATION_FRACTION`), the part before it and any other pieces train; the manifest's ``split``
   records the fraction, the rows and the split time (:func:`split_log`).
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
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from . import paths
from .data import dataset
from .data.examples import example_log_set
from .data.regrid import load_real_log
from .pipeline import NotebookFailed, run_all
from .settings import MODEL_PERIOD_S

#: Who wrote a data set imported here (its manifest's ``producer``).
PRODUCER = "tcu_lib.byo"
#: The notebooks that run on real logs (05 and 06 need the simulator).
NOTEBOOKS = ("02_linear_model_mle.ipynb", "03_nnarx_training.ipynb", "04_mpc_design.ipynb")
#: Share of one log's longest piece that validates when a single log is imported (its last part). A quarter
#: keeps three quarters for training, about the shares of the example set (2 x 40 min training, 30 min
#: validation: 27 %) and of the usual hold-out of system identification (a third to a quarter).
VALIDATION_FRACTION = 0.25
#: Shortest part of a split log [s]: notebook 03 compares the models' free runs over 70 steps of 6 s after
#: N = 8 steps of history (528 s), notebook 02 filters 10 steps (60 s) before its likelihood; 10 minutes
#: leaves both a window.
MIN_PART_S = 600.0


@dataclass(frozen=True)
class Split:
    """Outcome of :func:`split_log`: one log's training pieces, its validation experiment and the record
    for the manifest (``split``)."""

    train: list[pd.DataFrame]
    validation: pd.DataFrame
    record: dict[str, Any]


def split_log(pieces: list[pd.DataFrame], regrid_record: dict[str, Any], fraction: float, *,
              source: str, min_part_s: float = MIN_PART_S) -> Split:
    """Split one regridded log into training and validation in time.

    The longest piece (the whole log when it has no gap) is cut at the row ``k``, ``k`` the row nearest to
    ``(1 - fraction) n`` that starts a window of :data:`~tcu_lib.settings.MODEL_PERIOD_S` (so the 6 s
    windows of both parts are those of the whole piece): rows ``k..n-1`` validate (their ``t`` starts at 0
    again, as every experiment's), rows ``0..k-1`` and the other pieces train.

    Parameters
    ----------
    pieces : list of DataFrame
        :attr:`tcu_lib.data.Regridded.pieces` of the log.
    regrid_record : dict
        Its :attr:`~tcu_lib.data.Regridded.record` (period, pieces' ``t_offset_s``).
    fraction : float
        Share of the piece's rows that validates, in (0, 1).
    source : str
        The log's name for messages.
    min_part_s : float
        Shortest training and validation part [s].

    Returns
    -------
    Split
        ``record``: ``log``, ``validation_fraction``, ``piece`` (its index), ``rows``, ``train_rows``,
        ``validation_rows``, ``t_split_s`` (the cut in the piece's time) and ``t_split_log_s`` (in the log's
        own time stamps).

    Raises
    ------
    ValueError
        ``fraction`` outside (0, 1), or a piece too short for two parts of ``min_part_s`` (the message names
        the log, its rows and the rows needed).
    """
    if not (isinstance(fraction, int | float) and 0.0 < float(fraction) < 1.0):
        raise ValueError(f"split_log: validation_fraction must be in (0, 1), got {fraction!r}")
    fraction = float(fraction)
    P = float(regrid_record["period_s"])
    j = int(np.argmax([len(p) for p in pieces]))
    piece, n = pieces[j], len(pieces[j])
    m = max(1, round(MODEL_PERIOD_S / P))  # rows of one model period
    k = m * round((1.0 - fraction) * n / m)
    need = math.ceil(min_part_s / P - 1e-9)  # rows of the shortest part
    if min(k, n - k) < need:
        total = m * math.ceil(need / min(fraction, 1.0 - fraction) / m)
        raise ValueError(f"{source}: too short to split into training and validation: its longest piece has "
                         f"{n} rows of {P:g} s ({n * P:g} s); with validation_fraction {fraction:g} each "
                         f"part needs at least {need} rows ({min_part_s:g} s), so at least about {total} "
                         f"rows ({total * P:g} s) are needed (give a longer log or several logs)")
    val = piece.iloc[k:].reset_index(drop=True)
    val["t"] = val["t"] - val["t"].iloc[0]
    train = [*pieces[:j], piece.iloc[:k].reset_index(drop=True), *pieces[j + 1:]]
    offset = float(regrid_record["pieces"][j]["t_offset_s"])
    record = {"log": source, "validation_fraction": fraction, "piece": j, "rows": n, "train_rows": k,
              "validation_rows": n - k, "t_split_s": k * P, "t_split_log_s": offset + k * P}
    return Split(train=train, validation=val, record=record)


def import_logs(files: list[Path], folder: Path, *, validation: Path | None = None, period_s: float = 1.0,
                max_gap_s: float | None = None, input_scale: float | None = None,
                absent: tuple[str, ...] = (), validation_fraction: float | None = None) -> Path:
    """Read real logs and save them as a data set in ``folder`` (steps 1-2 of the module docstring).

    Several logs: the longest piece of ``validation`` (default the last log) validates, every other piece
    trains. One log: :func:`split_log` with ``validation_fraction`` (default :data:`VALIDATION_FRACTION`),
    recorded in the manifest's ``split``.

    Returns the manifest's path.

    Raises
    ------
    ValueError
        A log that cannot be read (the message names the file, column and row), too little data (at least
        one training and one validation experiment are needed; one log too short to split), or a
        ``validation_fraction`` outside (0, 1) or given with several logs.
    """
    files = [paths.resolve(f) for f in files]
    validation = paths.resolve(validation) if validation is not None else files[-1]
    if validation not in files:
        files.append(validation)
    if len(files) == 1:
        return _import_one(files[0], folder, period_s=period_s, max_gap_s=max_gap_s, input_scale=input_scale,
                           absent=absent, fraction=VALIDATION_FRACTION if validation_fraction is None
                           else validation_fraction)
    if validation_fraction is not None:
        raise ValueError(f"import_logs: validation_fraction splits one log; got {len(files)} logs (their "
                         f"validation experiment is the longest piece of {validation})")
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


def _import_one(file: Path, folder: Path, *, period_s: float, max_gap_s: float | None,
                input_scale: float | None, absent: tuple[str, ...], fraction: float) -> Path:
    """:func:`import_logs` of a single log: split in time by :func:`split_log`."""
    if not (isinstance(fraction, int | float) and 0.0 < float(fraction) < 1.0):  # before reading the log
        raise ValueError(f"import_logs: validation_fraction must be in (0, 1), got {fraction!r}")
    got = load_real_log(file, period_s=period_s, max_gap_s=max_gap_s, input_scale=input_scale,
                        absent_inputs=absent)
    split = split_log(list(got.pieces), got.record, fraction, source=str(file))
    meta = {"source": "real logs", "logs": [str(file)], "validation_log": str(file), "regrid": [got.record],
            "absent_inputs": list(absent), "split": split.record}
    return dataset.save_dataset(folder, split.train, split.validation, meta, producer=PRODUCER,
                                log_period_s=period_s)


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
    ap.add_argument("--validation-fraction", type=float, help="one log only: the share of it (its last part) "
                    f"that validates (default {VALIDATION_FRACTION:g})")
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
                               absent=tuple(args.absent), validation_fraction=args.validation_fraction)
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
