"""Atomic file output and content hashes.

Every file the study writes goes through :func:`atomic_write`: the content is written to a temporary file in
the destination folder and renamed over the target only when complete, so an interrupted run never leaves a
truncated file that a later notebook would read silently.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import pandas as pd

from .paths import ROOT, repo_path, resolve


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "w") -> Iterator[Any]:
    """Open a temporary file next to ``path`` and rename it over ``path`` on success.

    Parameters
    ----------
    path : str or Path
        Destination file. Its folder is created if missing.
    mode : {"w", "wb"}
        Text or binary mode.

    Yields
    ------
    file object
        The open temporary file. On an exception the temporary file is removed and ``path`` is untouched.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write: mode must be 'w' or 'wb', got {mode!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        text = mode == "w"
        with os.fdopen(fd, mode, encoding="utf-8" if text else None, newline="" if text else None) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        # mkstemp creates the file 0600; give it the permissions a plain open() would (0666 minus umask)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically and return the path."""
    with atomic_write(path) as f:
        f.write(text)
    return Path(path)


def write_json(path: str | Path, obj: Any) -> Path:
    """Write ``obj`` as indented, key-sorted JSON (byte-stable for equal content), atomically."""
    return write_text(path, json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n")


def write_csv(path: str | Path, df: pd.DataFrame, float_format: str | None = "%.10g") -> Path:
    """Write a DataFrame as CSV (no index, fixed float format, ``\\n`` line ends), atomically.

    ``float_format=None`` writes numpy's shortest repr that reads back to the same float64.
    """
    with atomic_write(path) as f:
        df.to_csv(f, index=False, float_format=float_format, lineterminator="\n")
    return Path(path)


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def file_records(files: Iterable[str | Path], where: str) -> list[dict[str, str]]:
    """Provenance of the data files a model was made from: ``[{"path", "sha256"}, ...]``.

    A path inside the repository is stored relative to its root (POSIX form, so the record is the same on
    every machine), any other path absolutely. Each file must exist (``ValueError`` naming ``where``).
    """
    out = []
    for f in files:
        fp = resolve(f)
        if not fp.is_file():
            raise ValueError(f"{where}: data file {str(f)!r} does not exist")
        try:
            name = fp.resolve().relative_to(ROOT).as_posix()
        except ValueError:
            name = fp.resolve().as_posix()
        out.append({"path": name, "sha256": sha256_file(fp)})
    return out


def check_file_records(records: Any, where: str, verify: bool = False) -> list[dict[str, str]]:
    """Validate a provenance list read from a file (the form :func:`file_records` writes).

    With ``verify`` every listed file must exist and have the recorded SHA-256; a ``ValueError`` names
    ``where``, the field and the file otherwise.
    """
    if not isinstance(records, list) or not all(
            isinstance(e, dict) and isinstance(e.get("path"), str) and isinstance(e.get("sha256"), str)
            for e in records):
        raise ValueError(f"{where}field 'data_files': expected a list of {{'path', 'sha256'}} objects")
    if verify:
        for e in records:
            dp = repo_path(e["path"])
            if not dp.is_file():
                raise ValueError(f"{where}field 'data_files': {e['path']} does not exist")
            if sha256_file(dp) != e["sha256"]:
                raise ValueError(f"{where}field 'data_files': {e['path']} changed since the model was made "
                                 "(SHA-256 mismatch); refit the model")
    return records
