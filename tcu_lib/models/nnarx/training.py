r"""Training of the NNARX as in Section III-D: TBPTT subsequences, eq. (13), validation stop and checkpoint.

:math:`N_t = 84` random subsequences of :math:`N_s = 133` steps from the training experiments,
:math:`N_v = 32` from a separate validation experiment, the MSE of eq. (13) after a washout, full batch per
epoch; stop when the validation criterion is below ``tol`` = 1e-4 (scaled output units) or after
``max_epochs``; the best checkpoint by validation loss is kept. The default reading of eq. (13) is the free
run (:func:`train` says why).

Determinism: :func:`train` runs with a fixed number of torch threads (default 1) and deterministic algorithms,
draws the subsequences from ``np.random.default_rng(seed)`` and initialises the weights from a private torch
Generator seeded with ``seed``; torch's global random state is left as it was. The same seed gives
bit-identical weights on the same machine and library versions.
"""

from __future__ import annotations

import copy
import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from tqdm.auto import tqdm

from ...checks import settings_or_keywords
from .losses import (
    LOSS_MODES,
    _check_washout,
    _free_run_scaled,
    _one_step_scaled,
    _scaled,
    stability_penalty,
)
from .model import NNARX
from .sampling import Subsequences, _array_sha256, sample_subsequences


@dataclass
class TrainResult:
    """Outcome of :func:`train`.

    Attributes
    ----------
    model : NNARX
        The model with the best checkpoint (lowest validation criterion) loaded.
    history : dict of lists
        Per epoch: ``epoch``; ``train_loss`` (eq. 13 in the training mode, before that epoch's update);
        ``objective`` (train_loss plus the stability penalty, if enabled); ``val_loss`` (the stopping
        criterion: validation eq. 13 in the training mode, after the update); ``val_one_step`` and
        ``val_free_run`` (both validation criteria, after the update); ``stability_residual``. All losses in
        scaled output units (multiply the square root by ``y_scale`` for degC RMSE).
    settings : dict
        Everything needed to repeat the run (JSON-ready; stored by :meth:`save`): :meth:`TrainSettings.record`
        with the SHA-256 of the data, the subsequence windows drawn and torch's version.
    best_epoch : int
    stopped : str
        "tolerance" (validation criterion below ``tol``) or "max_epochs".
    elapsed_s : float
        Wall time of the epoch loop [s] (not part of ``history``, which is deterministic).
    train_subsequences, val_subsequences : Subsequences
    """

    model: NNARX
    history: dict
    settings: dict
    best_epoch: int
    stopped: str
    elapsed_s: float
    train_subsequences: Subsequences
    val_subsequences: Subsequences
    summary: dict = field(default_factory=dict)

    def to_frame(self) -> pd.DataFrame:
        """History as a DataFrame (one row per epoch), with degC RMSE columns for one output."""
        df = pd.DataFrame(self.history)
        if self.model.n_y == 1:
            s = float(self.model.y_scale[0])
            for c in ("val_one_step", "val_free_run"):
                df[f"{c}_rmse_degC"] = np.sqrt(df[c]) * s
        return df

    def save(self, path: str | Path, data_files: Sequence[str | Path] | None = None) -> Path:
        """Save the model with the training settings and summary (:meth:`NNARX.save`)."""
        training = {**self.settings, "summary": self.summary}
        return self.model.save(path, data_files=data_files, training=training)


def _make_model(model_or_config, seed: int) -> NNARX:
    if isinstance(model_or_config, NNARX):
        return model_or_config
    if model_or_config is None:
        model_or_config = {}
    if not isinstance(model_or_config, dict):
        raise ValueError(f"train: model_or_config must be an NNARX or a dict of its arguments, got "
                         f"{type(model_or_config).__name__}")
    allowed = {"N", "hidden", "n_y", "n_u", "output_names", "input_names", "dt"}
    unknown = sorted(set(model_or_config) - allowed)
    if unknown:
        raise ValueError(f"train: model_or_config has unknown key(s) {unknown}; allowed {sorted(allowed)}")
    return NNARX(**model_or_config, seed=seed)


@dataclass(frozen=True)
class TrainSettings:
    r"""The settings of :func:`train` (Section III-D), validated on construction; the model file records them.

    :meth:`record` turns them into the ``training`` entry of the model file (:meth:`TrainResult.save`,
    :func:`~tcu_lib.models.nnarx.serialization.save`), which :func:`train` completes with what the run drew
    and read (the data's SHA-256, the windows, torch's version). The fields keep the values given (the record
    converts them as it always has), so that a model file is the same whichever form built the settings.

    Attributes
    ----------
    loss_mode : {"free_run", "one_step"}
        Reading of eq. (13) used for training *and* for the stopping criterion. Default "free_run": the
        model serves as a 30-step predictor in the MPC and is judged by 70-step open-loop predictions
        (Fig. 5), which is the simulation error; eq. (13)'s washout only makes sense for simulation; and the
        cited implementation (``ssnet``) trains in free run. "one_step" is the literal "one-step prediction".
    n_train, n_val, seq_len : int
        :math:`N_t` = 84, :math:`N_v` = 32, :math:`N_s` = 133 (rows per subsequence; at least N + 2, checked
        by :func:`train` against the model).
    washout : int, optional
        :math:`N_w`: predictions of :math:`y_{k+1}` count from :math:`k = N_w` on (row index within the
        subsequence). Default and minimum: N (the first state uses rows 0..N; checked by :func:`train`).
    max_epochs : int
        Upper limit on the epochs (the paper reports about 1500).
    tol : float
        Stop when the validation criterion (scaled output units) is below ``tol`` (paper: 1e-4).
    lr : float
        Learning rate. Default 3e-3 for Adam, chosen on the test system of benchmarks/bench_nnarx.py (1500
        epochs, free run): with 1e-2 the training loss oscillated (4.9e-4 at epoch 500, 1.0e-3 at 1000);
        1e-3 ended at a validation loss of 1.1e-3 against 7.7e-4 with 3e-3.
    optimizer : {"adam", "rmsprop"}
        Adam (default betas), or RMSprop with ssnet's settings (alpha 0.9, momentum 0.1, centered).
    stability_regularizer : bool or dict
        Add :func:`stability_penalty` of the residual (dict = its keyword arguments). Off by default (the
        paper does not say it enforced the condition). When on, only checkpoints with residual < 0 count.
    grad_clip : float, optional
        Clip the gradient norm to this value (off by default).
    seed : int
        Seeds the weight initialisation (dict config; a private ``torch.Generator``) and the subsequence
        sampler (``np.random.default_rng``). Nothing draws from torch's global generator, which is left as it
        was.
    threads : int
        torch intra-op threads during training (restored afterwards). Default 1: the matrices are tiny, so a
        single thread is fastest, and a fixed count makes the floating-point reductions repeatable.
    input_bounds : (lo, hi), optional
        Passed to :meth:`NNARX.fit_scaling` (scale the inputs by fixed bounds instead of the data range);
        recorded in the ``scaling`` entry.

    Examples
    --------
    >>> TrainSettings(max_epochs=30, input_bounds=(0.0, 1.0)).record(washout=8)["scaling"]
    'minmax on the training experiments; inputs by the bounds [0.0, 1.0]'
    """

    loss_mode: str = "free_run"
    n_train: int = 84
    n_val: int = 32
    seq_len: int = 133
    washout: int | None = None
    max_epochs: int = 1500
    tol: float = 1e-4
    lr: float = 3e-3
    optimizer: str = "adam"
    stability_regularizer: bool | dict = False
    grad_clip: float | None = None
    seed: int = 0
    threads: int = 1
    input_bounds: tuple | None = None

    def __post_init__(self) -> None:
        if self.loss_mode not in LOSS_MODES:
            raise ValueError(f"train: loss_mode must be one of {LOSS_MODES}, got {self.loss_mode!r}")
        if self.optimizer not in ("adam", "rmsprop"):
            raise ValueError(f"train: optimizer must be 'adam' or 'rmsprop', got {self.optimizer!r}")
        for name, lo in (("n_train", 1), ("n_val", 1), ("max_epochs", 1), ("threads", 1), ("seed", 0)):
            v = getattr(self, name)
            if not isinstance(v, int | np.integer) or isinstance(v, bool) or v < lo:
                raise ValueError(f"train: {name} must be an integer >= {lo}, got {v!r}")
        # seq_len and washout are checked against the model's N by train(); here only their type
        if not isinstance(self.seq_len, int | np.integer) or isinstance(self.seq_len, bool):
            raise ValueError(f"train: seq_len must be an integer >= N + 2, got {self.seq_len!r}")
        w = self.washout
        if w is not None and (not isinstance(w, int | np.integer) or isinstance(w, bool)):
            raise ValueError(f"train: washout must be None or an integer in [N, seq_len-2], got {w!r}")
        for name in ("lr", "tol"):
            x = getattr(self, name)
            if not (isinstance(x, int | float) and math.isfinite(x) and x > 0):
                raise ValueError(f"train: {name} must be a finite number > 0, got {x!r}")
        g = self.grad_clip
        if g is not None and not (isinstance(g, int | float) and g > 0):
            raise ValueError(f"train: grad_clip must be None or > 0, got {g!r}")
        reg = self.stability_regularizer
        if isinstance(reg, dict):
            object.__setattr__(self, "stability_regularizer", dict(reg))  # a copy: the settings are frozen
        elif reg is not True and reg is not False:
            raise ValueError(f"train: stability_regularizer must be a bool or a dict, got {reg!r}")

    @property
    def regularizer(self) -> dict | None:
        """Keyword arguments of :func:`stability_penalty`, or None when the regulariser is off."""
        reg = self.stability_regularizer
        return dict(reg) if isinstance(reg, dict) else ({} if reg is True else None)

    def record(self, washout: int) -> dict:
        """The settings as the model file records them (JSON-ready), with the ``washout`` in effect (N when
        :attr:`washout` is None; :func:`train` resolves it against the model)."""
        return {
            "loss_mode": self.loss_mode, "n_train": int(self.n_train), "n_val": int(self.n_val),
            "seq_len": int(self.seq_len), "washout": washout, "max_epochs": int(self.max_epochs),
            "tol": float(self.tol), "lr": float(self.lr), "optimizer": self.optimizer,
            "stability_regularizer": self.regularizer, "grad_clip": self.grad_clip, "seed": int(self.seed),
            "threads": int(self.threads), "scaling": "minmax on the training experiments" + (
                "" if self.input_bounds is None
                else f"; inputs by the bounds {np.asarray(self.input_bounds).tolist()}"),
        }


def train(model_or_config: NNARX | dict | None, train_experiments, val_experiment, *,
          settings: TrainSettings | None = None, fit_scaling: bool | None = None, progress: bool = True,
          **options: Any) -> TrainResult:
    r"""Train an NNARX as in Section III-D: TBPTT subsequences, eq. (13), validation stop and checkpoint.

    Parameters
    ----------
    model_or_config : NNARX or dict or None
        A model to train in place (its weights are the initial guess), or the arguments of :class:`NNARX`
        (None = the paper's defaults), which is then initialised with ``seed``.
    train_experiments : DataFrame or list of DataFrames
        Resampled training experiments (columns ``t``, outputs, inputs; period 6 s).
    val_experiment : DataFrame or list of DataFrames
        The separate validation experiment.
    settings : TrainSettings, optional
        The training's settings (loss, subsequences, epochs, optimizer, seed, ...); default
        ``TrainSettings(**options)``.
    fit_scaling : bool, optional
        Fit the scaling on the training experiments. Default: only if the model's scaling is not fitted yet.
    progress : bool
        Show a tqdm bar over the epochs.
    **options
        The fields of :class:`TrainSettings` as keywords (``loss_mode=``, ``n_train=``, ``max_epochs=``,
        ``seed=``, ...), instead of ``settings``.

    Returns
    -------
    TrainResult
        Its ``settings`` are :meth:`TrainSettings.record` with the data's SHA-256, the windows drawn and
        torch's version.

    Raises
    ------
    ValueError
        Invalid settings (naming the field), both ``settings`` and keywords, a bad config or data.
    """
    s = settings_or_keywords(TrainSettings, settings, options, "train")
    reg_kwargs = s.regularizer

    model = _make_model(model_or_config, s.seed)
    if model.W1.dtype != torch.float64:
        raise ValueError(f"train: the model must be float64 (got {model.W1.dtype}); call model.double()")
    if not isinstance(s.seq_len, int | np.integer) or s.seq_len < model.N + 2:
        raise ValueError(f"train: seq_len must be an integer >= N + 2 = {model.N + 2}, got {s.seq_len!r}")
    washout = _check_washout(model, s.seq_len, s.washout)
    train_arrays = model._arrays(train_experiments, "train_experiments")
    val_arrays = model._arrays(val_experiment, "val_experiment")
    if fit_scaling or (fit_scaling is None and not model.scaling_fitted):
        model.fit_scaling(train_arrays, input_bounds=s.input_bounds)

    rng = np.random.default_rng(s.seed)
    sub_t = sample_subsequences(train_arrays, s.n_train, s.seq_len, rng)
    sub_v = sample_subsequences(val_arrays, s.n_val, s.seq_len, rng)
    record = {
        **s.record(washout),
        "train_data_sha256": [_array_sha256(y, u) for y, u in train_arrays],
        "val_data_sha256": [_array_sha256(y, u) for y, u in val_arrays],
        "train_windows": [[int(e), int(st)] for e, st in zip(sub_t.experiment, sub_t.start, strict=True)],
        "val_windows": [[int(e), int(st)] for e, st in zip(sub_v.experiment, sub_v.start, strict=True)],
        "torch": torch.__version__.split("+")[0],
    }

    prev_threads, prev_det = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(int(s.threads))
    torch.use_deterministic_algorithms(True)
    history: dict[str, list[float]] = {k: [] for k in ("epoch", "train_loss", "objective", "val_loss",
                                                        "val_one_step", "val_free_run", "stability_residual")}
    best_val, best_epoch, best_state = math.inf, 0, None
    stopped = "max_epochs"
    train_fn = _free_run_scaled if s.loss_mode == "free_run" else _one_step_scaled
    t0 = time.perf_counter()
    try:
        with torch.no_grad():
            ys_t, us_t = _scaled(model, sub_t)
            ys_v, us_v = _scaled(model, sub_v)
        params = list(model.parameters())
        opt: torch.optim.Optimizer
        if s.optimizer == "adam":
            opt = torch.optim.Adam(params, lr=s.lr)
        else:
            opt = torch.optim.RMSprop(params, lr=s.lr, alpha=0.9, momentum=0.1, centered=True)
        bar = tqdm(range(1, s.max_epochs + 1), disable=not progress, desc="NNARX", unit="epoch")
        for epoch in bar:
            opt.zero_grad(set_to_none=True)
            mse = train_fn(model, ys_t, us_t, washout)  # eq. (13) on the N_t subsequences
            objective = mse
            if reg_kwargs is not None:
                objective = mse + stability_penalty(model._stability_residual_tensor(), **reg_kwargs)
            objective.backward()
            if s.grad_clip is not None:
                torch.nn.utils.clip_grad_norm_(params, s.grad_clip)
            opt.step()
            with torch.no_grad():
                v1 = float(_one_step_scaled(model, ys_v, us_v, washout))
                vf = float(_free_run_scaled(model, ys_v, us_v, washout))
                nu = float(model._stability_residual_tensor())
            val = vf if s.loss_mode == "free_run" else v1
            for k, value in (("epoch", epoch), ("train_loss", mse.item()), ("objective", objective.item()),
                             ("val_loss", val), ("val_one_step", v1), ("val_free_run", vf),
                             ("stability_residual", nu)):
                history[k].append(value)
            if not math.isfinite(val):
                raise FloatingPointError(f"train: validation loss is {val} at epoch {epoch}; lower lr")
            eligible = reg_kwargs is None or nu < 0
            if eligible and val < best_val:
                best_val, best_epoch = val, epoch
                best_state = copy.deepcopy(model.state_dict())
            if progress and (epoch % 25 == 0 or epoch == 1):
                bar.set_postfix(train=f"{mse.item():.2e}", val=f"{val:.2e}", best=f"{best_val:.2e}")
            if eligible and val < s.tol:
                stopped = "tolerance"
                break
        bar.close()
    finally:
        torch.set_num_threads(prev_threads)
        torch.use_deterministic_algorithms(prev_det)
    elapsed = time.perf_counter() - t0
    if best_state is None:
        warnings.warn("train: no epoch had a negative stability residual; keeping the last weights",
                      stacklevel=2)
        best_epoch = int(history["epoch"][-1])
    else:
        model.load_state_dict(best_state)
    i = best_epoch - 1
    summary = {"best_epoch": best_epoch, "stopped": stopped, "epochs_run": len(history["epoch"]),
               "val_loss": history["val_loss"][i], "val_one_step": history["val_one_step"][i],
               "val_free_run": history["val_free_run"][i], "stability_residual": model.stability_residual()}
    return TrainResult(model, history, record, best_epoch, stopped, elapsed, sub_t, sub_v, summary)


