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

import numpy as np
import pandas as pd
import torch
from tqdm.auto import tqdm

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
        Everything needed to repeat the run (JSON-ready; stored by :meth:`save`).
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


def train(model_or_config: NNARX | dict | None, train_experiments, val_experiment, *,
          loss_mode: str = "free_run", n_train: int = 84, n_val: int = 32, seq_len: int = 133,
          washout: int | None = None, max_epochs: int = 1500, tol: float = 1e-4, lr: float = 3e-3,
          optimizer: str = "adam", stability_regularizer: bool | dict = False, grad_clip: float | None = None,
          seed: int = 0, threads: int = 1, fit_scaling: bool | None = None,
          input_bounds: tuple | None = None, progress: bool = True) -> TrainResult:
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
    loss_mode : {"free_run", "one_step"}
        Reading of eq. (13) used for training *and* for the stopping criterion. Default "free_run": the
        model serves as a 30-step predictor in the MPC and is judged by 70-step open-loop predictions
        (Fig. 5), which is the simulation error; eq. (13)'s washout only makes sense for simulation; and the
        cited implementation (``ssnet``) trains in free run. "one_step" is the literal "one-step prediction".
    n_train, n_val, seq_len : int
        :math:`N_t` = 84, :math:`N_v` = 32, :math:`N_s` = 133 (rows per subsequence).
    washout : int, optional
        :math:`N_w`: predictions of :math:`y_{k+1}` count from :math:`k = N_w` on (row index within the
        subsequence). Default and minimum: N (the first state uses rows 0..N).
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
    fit_scaling : bool, optional
        Fit the scaling on the training experiments. Default: only if the model's scaling is not fitted yet.
    input_bounds : (lo, hi), optional
        Passed to :meth:`NNARX.fit_scaling` (scale the inputs by fixed bounds instead of the data range).
    progress : bool
        Show a tqdm bar over the epochs.

    Returns
    -------
    TrainResult
    """
    if loss_mode not in LOSS_MODES:
        raise ValueError(f"train: loss_mode must be one of {LOSS_MODES}, got {loss_mode!r}")
    if optimizer not in ("adam", "rmsprop"):
        raise ValueError(f"train: optimizer must be 'adam' or 'rmsprop', got {optimizer!r}")
    for name, v, lo in (("n_train", n_train, 1), ("n_val", n_val, 1), ("max_epochs", max_epochs, 1),
                        ("threads", threads, 1), ("seed", seed, 0)):
        if not isinstance(v, int | np.integer) or isinstance(v, bool) or v < lo:
            raise ValueError(f"train: {name} must be an integer >= {lo}, got {v!r}")
    for name, x in (("lr", lr), ("tol", tol)):
        if not (isinstance(x, int | float) and math.isfinite(x) and x > 0):
            raise ValueError(f"train: {name} must be a finite number > 0, got {x!r}")
    if grad_clip is not None and not (isinstance(grad_clip, int | float) and grad_clip > 0):
        raise ValueError(f"train: grad_clip must be None or > 0, got {grad_clip!r}")
    reg_kwargs = None
    if stability_regularizer is True:
        reg_kwargs = {}
    elif isinstance(stability_regularizer, dict):
        reg_kwargs = dict(stability_regularizer)
    elif stability_regularizer is not False:
        raise ValueError("train: stability_regularizer must be a bool or a dict, got "
                         f"{stability_regularizer!r}")

    model = _make_model(model_or_config, seed)
    if model.W1.dtype != torch.float64:
        raise ValueError(f"train: the model must be float64 (got {model.W1.dtype}); call model.double()")
    if not isinstance(seq_len, int | np.integer) or seq_len < model.N + 2:
        raise ValueError(f"train: seq_len must be an integer >= N + 2 = {model.N + 2}, got {seq_len!r}")
    washout = _check_washout(model, seq_len, washout)
    train_arrays = model._arrays(train_experiments, "train_experiments")
    val_arrays = model._arrays(val_experiment, "val_experiment")
    if fit_scaling or (fit_scaling is None and not model.scaling_fitted):
        model.fit_scaling(train_arrays, input_bounds=input_bounds)

    rng = np.random.default_rng(seed)
    sub_t = sample_subsequences(train_arrays, n_train, seq_len, rng)
    sub_v = sample_subsequences(val_arrays, n_val, seq_len, rng)
    settings = {
        "loss_mode": loss_mode, "n_train": int(n_train), "n_val": int(n_val), "seq_len": int(seq_len),
        "washout": washout, "max_epochs": int(max_epochs), "tol": float(tol), "lr": float(lr),
        "optimizer": optimizer, "stability_regularizer": reg_kwargs, "grad_clip": grad_clip,
        "seed": int(seed),
        "threads": int(threads), "scaling": "minmax on the training experiments" + (
            "" if input_bounds is None else f"; inputs by the bounds {np.asarray(input_bounds).tolist()}"),
        "train_data_sha256": [_array_sha256(y, u) for y, u in train_arrays],
        "val_data_sha256": [_array_sha256(y, u) for y, u in val_arrays],
        "train_windows": [[int(e), int(s)] for e, s in zip(sub_t.experiment, sub_t.start, strict=True)],
        "val_windows": [[int(e), int(s)] for e, s in zip(sub_v.experiment, sub_v.start, strict=True)],
        "torch": torch.__version__.split("+")[0],
    }

    prev_threads, prev_det = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(int(threads))
    torch.use_deterministic_algorithms(True)
    history: dict[str, list[float]] = {k: [] for k in ("epoch", "train_loss", "objective", "val_loss",
                                                        "val_one_step", "val_free_run", "stability_residual")}
    best_val, best_epoch, best_state = math.inf, 0, None
    stopped = "max_epochs"
    train_fn = _free_run_scaled if loss_mode == "free_run" else _one_step_scaled
    t0 = time.perf_counter()
    try:
        with torch.no_grad():
            ys_t, us_t = _scaled(model, sub_t)
            ys_v, us_v = _scaled(model, sub_v)
        params = list(model.parameters())
        opt: torch.optim.Optimizer
        if optimizer == "adam":
            opt = torch.optim.Adam(params, lr=lr)
        else:
            opt = torch.optim.RMSprop(params, lr=lr, alpha=0.9, momentum=0.1, centered=True)
        bar = tqdm(range(1, max_epochs + 1), disable=not progress, desc="NNARX", unit="epoch")
        for epoch in bar:
            opt.zero_grad(set_to_none=True)
            mse = train_fn(model, ys_t, us_t, washout)  # eq. (13) on the N_t subsequences
            objective = mse
            if reg_kwargs is not None:
                objective = mse + stability_penalty(model._stability_residual_tensor(), **reg_kwargs)
            objective.backward()
            if grad_clip is not None:
                torch.nn.utils.clip_grad_norm_(params, grad_clip)
            opt.step()
            with torch.no_grad():
                v1 = float(_one_step_scaled(model, ys_v, us_v, washout))
                vf = float(_free_run_scaled(model, ys_v, us_v, washout))
                nu = float(model._stability_residual_tensor())
            val = vf if loss_mode == "free_run" else v1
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
            if eligible and val < tol:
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
    return TrainResult(model, history, settings, best_epoch, stopped, elapsed, sub_t, sub_v, summary)


