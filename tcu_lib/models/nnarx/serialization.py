"""The NNARX model file: one JSON document, written atomically and validated field by field on reading.

Why JSON and one file: a single file is written atomically (a weights file plus a separate metadata file can
disagree after a crash); no pickle is executed on load; the 281 numbers are readable from MATLAB or any other
tool; float64 written with ``repr`` precision round-trips exactly, so identical models give identical bytes
and the file can be hashed and diffed. The document holds the architecture, the scaling, the weights with
their SHA-256, the training settings and seed, and the SHA-256 of the data files (provenance).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from ... import __version__, io, paths
from ...settings import MODEL_PERIOD_S

if TYPE_CHECKING:  # the model class imports this module; at run time load() receives the class
    from .model import NNARX

#: ``kind`` field of the saved JSON (a format tag, kept from the first release of the file format).
KIND = "tcu_lib.nnarx.NNARX"
#: Version of the JSON layout.
FORMAT_VERSION = 1
#: The network weights stored in the file, in this order.
WEIGHTS = ("W1", "U1", "b1", "U0", "b0")


def weight_shapes(model: NNARX) -> dict[str, list[int]]:
    """Shape of each weight of ``model`` (what :func:`load` checks the file against)."""
    return {"W1": [model.hidden, model.n_u], "U1": [model.hidden, model.nx], "b1": [model.hidden],
            "U0": [model.n_y, model.hidden], "b0": [model.n_y]}


def weights_digest(weights: dict) -> str:
    """SHA-256 of the weights as canonical JSON (detects an edited or damaged file)."""
    return hashlib.sha256(json.dumps(weights, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def save(model: NNARX, path: str | Path, data_files: Sequence[str | Path] | None = None,
         training: dict | None = None) -> Path:
    """Write ``model`` to one JSON file, atomically (:func:`tcu_lib.io.write_json`).

    Parameters
    ----------
    model : NNARX
    path : str or Path
        A ``.json`` file, or a folder (then ``<folder>/nnarx.json``). Relative paths are taken relative to
        the repository root (:func:`tcu_lib.paths.resolve`).
    data_files : list of paths, optional
        Data files the model was identified from; their SHA-256 is recorded (:func:`tcu_lib.io.file_records`).
    training : dict, optional
        Training settings and summary (e.g. :attr:`TrainResult.settings`); must be JSON-serialisable.

    Returns
    -------
    Path
        The file written.
    """
    target = _model_file(path)
    weights = {n: getattr(model, n).detach().to(torch.float64).tolist() for n in WEIGHTS}
    files = io.file_records(data_files or [], f"NNARX.save: {target}")
    training = dict(training or {})
    doc = {
        "kind": KIND,
        "format_version": FORMAT_VERSION,
        "architecture": model.architecture(),
        "scaling": {"method": "minmax", "fitted": model.scaling_fitted,
                    **{n: getattr(model, n).tolist() for n in ("y_bias", "y_scale", "u_bias", "u_scale")},
                    **({"absent_inputs": list(model.absent_inputs)} if model.absent_inputs else {})},
        "weights": weights,
        "weights_sha256": weights_digest(weights),
        "stability_residual": model.stability_residual(),
        "seed": training.get("seed", model.seed),
        "training": training,
        "data_files": files,
        "versions": {"tcu_lib": __version__, "torch": torch.__version__.split("+")[0]},
    }
    try:
        io.write_json(target, doc)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"NNARX.save: {target}: 'training' must be JSON-serialisable with finite "
                         f"numbers: {exc}") from None
    return target


def load(path: str | Path, expected: dict | None = None, *, cls: type[NNARX]) -> NNARX:
    """Read a model written by :func:`save`, validating every field.

    Parameters
    ----------
    path : str or Path
        The ``.json`` file or its folder (``nnarx.json``).
    expected : dict, optional
        Architecture fields the caller requires (e.g. ``{"N": 8, "hidden": 10}``).
    cls : type
        The model class to build (:class:`~tcu_lib.models.nnarx.NNARX`; :meth:`NNARX.load` passes itself).

    Raises
    ------
    ValueError
        Naming the file and the field, for a missing file, corrupt or truncated JSON, another kind or format
        version, an architecture that differs from ``expected``, weights of the wrong shape or non-finite
        values, a weights checksum that does not match, or invalid scaling.
    """
    target = _model_file(path)
    if not target.is_file():
        raise ValueError(f"NNARX.load: {target}: no such model file")
    try:
        doc = json.loads(target.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"NNARX.load: {target}: not valid JSON ({exc}); the file is corrupt or "
                         "truncated") from None

    def fail(fieldname, msg):
        raise ValueError(f"NNARX.load: {target}: field {fieldname!r} {msg}")

    if not isinstance(doc, dict):
        fail("<root>", f"must be a JSON object, got {type(doc).__name__}")
    if doc.get("kind") != KIND:
        fail("kind", f"is {doc.get('kind')!r}, expected {KIND!r} (not an NNARX model file)")
    if doc.get("format_version") != FORMAT_VERSION:
        fail("format_version", f"is {doc.get('format_version')!r}, expected {FORMAT_VERSION}")
    arch = doc.get("architecture")
    if not isinstance(arch, dict):
        fail("architecture", "is missing or not an object")
    for key in ("N", "hidden", "n_y", "n_u"):
        v = arch.get(key)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            fail(f"architecture.{key}", f"is {v!r}, expected an integer >= 1")
    if arch.get("M", 1) != 1 or arch.get("activation", "tanh") != "tanh":
        fail("architecture.M", f"/activation are {arch.get('M')!r}/{arch.get('activation')!r}; only M=1 "
             "with tanh is supported")
    dt = arch.get("dt", MODEL_PERIOD_S)
    if not (isinstance(dt, int | float) and not isinstance(dt, bool) and math.isfinite(dt) and dt > 0):
        fail("architecture.dt", f"is {dt!r}, expected a sampling period > 0 s")
    for key, v in (expected or {}).items():
        if arch.get(key) != v:
            fail(f"architecture.{key}", f"is {arch.get(key)!r}, expected {v!r}")
    try:
        model = cls(arch["N"], arch["hidden"], arch["n_y"], arch["n_u"],
                    output_names=arch.get("output_names"), input_names=arch.get("input_names"), dt=float(dt))
    except ValueError as exc:
        fail("architecture", f"is inconsistent: {exc}")

    weights = doc.get("weights")
    if not isinstance(weights, dict):
        fail("weights", "is missing or not an object")
    shapes = weight_shapes(model)
    tensors = {}
    for name in WEIGHTS:
        tensors[name] = _checked_array(weights.get(name), shapes[name], f"weights.{name}", fail)
    if doc.get("weights_sha256") != weights_digest(weights):
        fail("weights_sha256", "does not match the weights (the file was edited or damaged)")

    scaling = doc.get("scaling")
    if not isinstance(scaling, dict):
        fail("scaling", "is missing or not an object")
    scale_arrays = {}
    for name in ("y_bias", "y_scale", "u_bias", "u_scale"):
        n = model.n_y if name.startswith("y") else model.n_u
        scale_arrays[name] = _checked_array(scaling.get(name), [n], f"scaling.{name}", fail)
        if name.endswith("scale") and not np.all(scale_arrays[name] > 0):
            fail(f"scaling.{name}", f"must be > 0, got {scale_arrays[name].tolist()}")
    with torch.no_grad():
        for name, a in {**tensors, **scale_arrays}.items():
            getattr(model, name).copy_(torch.from_numpy(a))
    model.scaling_fitted = bool(scaling.get("fitted", False))
    absent = scaling.get("absent_inputs", [])
    if not (isinstance(absent, list) and set(absent) <= set(model.input_names)):
        fail("scaling.absent_inputs", f"must be a list of input names {list(model.input_names)}, "
                                      f"got {absent!r}")
    model.absent_inputs = tuple(absent)
    model.seed = doc.get("seed")
    return model


def _model_file(path: str | Path) -> Path:
    p = paths.resolve(path)
    return p if p.suffix == ".json" else p / "nnarx.json"


def _checked_array(value: Any, shape: list[int], fieldname: str, fail: Any) -> np.ndarray:
    """A JSON list as a float64 array of exactly ``shape`` with finite entries, else ``fail(field, msg)``."""
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        fail(fieldname, f"is not a numeric array of shape {shape} (ragged or truncated list?)")
    if value is None or list(a.shape) != shape:
        fail(fieldname, f"has shape {list(a.shape) if value is not None else None}, expected {shape} "
             "(other architecture or truncated weights)")
    if not np.all(np.isfinite(a)):
        fail(fieldname, "has non-finite entries")
    return a
