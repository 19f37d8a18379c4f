"""Benchmark records and the generated performance page (``docs/performance.md``).

Every benchmark of ``benchmarks/`` builds its tables once, prints them and records them through this module;
the full run of the study (``make paper``, :mod:`tcu_lib.pipeline`) records its wall times the same way. A
*record* is one run of one benchmark: its name (one of :data:`BENCHMARKS`), a title, its tables (column names,
rows and the format of each column), its ratios (each a value and what it compares, measured in that run),
notes, and the run's *context*: UTC start and end, git commit and whether the working tree differed from it
(and in which files), the machine (CPU model, cores, memory, OS, Python, the versions of numpy, casadi and
torch), the Makefile's thread and instruction-set variables, and the load average at start and end (the
machine is shared; a reader has to see how busy it was).

:func:`write_record` writes ``benchmarks/results/<benchmark>-<UTC stamp>.json`` atomically
(:func:`tcu_lib.io.write_json`); :func:`latest` returns the newest record of each benchmark of a folder;
:func:`performance_page` renders records as Markdown, and ``python -m tcu_lib.perf page`` rewrites the block
of ``docs/performance.md`` between :data:`BEGIN` and :data:`END` from the latest records (``make bench``
ends with it). A malformed record raises ``ValueError`` naming the file and the field.

Length: one format and its only readers and writers (the record's fields, their checks, the page, the
benchmarks' :class:`Report`) in one place, so that a field cannot change in one of them alone.

A benchmark script uses :class:`Report`::

    ap = argparse.ArgumentParser()
    perf.add_arguments(ap)              # --no-record, --record-dir DIR
    args = ap.parse_args()
    rep = perf.Report("plant", "TCU plant: ...", args)
    rep.table("Speed and accuracy", ["variant", "wall [s]"], rows, ["", ".3f"])   # printed and kept
    rep.ratio("exact against RK4", 39.1, "RK4 wall time / exact wall time, water unit", ".1f")
    rep.finish()                        # writes the record (not with --no-record or $TCU_BENCH_NO_RECORD)
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib.metadata
import json
import math
import os
import platform
import re
import shlex
import subprocess
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import io, paths

#: Version of the record format (a record of another version is refused).
SCHEMA = 1
#: Folder of the committed records.
RESULTS = paths.ROOT / "benchmarks" / "results"
#: The generated page.
PAGE = paths.ROOT / "docs" / "performance.md"
BEGIN = "<!-- performance:begin (written by make bench; do not edit by hand) -->"
END = "<!-- performance:end -->"
#: Set to a non-empty value other than ``0``: benchmarks print but record nothing (scratch runs).
NO_RECORD_ENV = "TCU_BENCH_NO_RECORD"
#: The benchmarks a record may be of, in the page's order: name -> the command that runs it.
BENCHMARKS = {
    "plant": "python benchmarks/bench_plant.py",
    "linear": "python benchmarks/bench_linear.py",
    "nnarx": "python benchmarks/bench_nnarx.py",
    "mpc": "python benchmarks/bench_mpc.py",
    "compiled": "python benchmarks/bench_compiled.py",
    "csolver": "python benchmarks/bench_csolver.py",
    "qp": "python benchmarks/bench_qp.py",
    "sweep": "python benchmarks/bench_sweep.py",
    "live": "python benchmarks/bench_live.py",
    "paper": "make paper",
}
#: Variables the Makefile exports for single-threaded, one-instruction-set runs (recorded as found).
ENVIRONMENT = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "PYTHONHASHSEED",
               "OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES", "ATEN_CPU_CAPABILITY",
               "MKL_ENABLE_INSTRUCTIONS")
#: Packages whose versions every record states.
VERSIONS = ("numpy", "casadi", "torch")

Cell = str | int | float | bool | None


def _cell(value: Any, where: str) -> Cell:
    """A table cell as JSON holds it: numpy scalars as Python numbers, a non-finite float as its text."""
    if hasattr(value, "item") and not isinstance(value, str | int | float | bool):  # numpy scalar
        value = value.item()
    if not (value is None or isinstance(value, str | int | float | bool)):
        raise ValueError(f"{where}: expected a str, int, float, bool or None, got {type(value).__name__}")
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)  # "nan", "inf", "-inf": JSON has no such numbers
    return value


def cell_text(value: Cell, spec: str) -> str:
    """The printed form of a cell: a number through the format ``spec`` (``""``: ``str``), text as it is,
    None empty.

    >>> cell_text(0.123456, ".3f"), cell_text(7, ""), cell_text("n/a", ".3f"), cell_text(None, ".1f")
    ('0.123', '7', 'n/a', '')
    """
    if value is None:
        return ""
    if isinstance(value, str):
        return value
    if isinstance(value, bool):
        return str(value)
    return format(value, spec) if spec else str(value)


@dataclass(frozen=True)
class Table:
    """A table of a record: ``columns`` names, ``rows`` of cells, ``formats`` one format spec per column
    (``""``: ``str``); every cell is formatted once on construction, so a wrong spec fails here."""

    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple[Cell, ...], ...]
    formats: tuple[str, ...]

    def __post_init__(self) -> None:
        where = f"table {self.title!r}"
        if not isinstance(self.title, str) or not self.title:
            raise ValueError(f"{where}: field 'title': expected a non-empty string")
        if not self.columns or not all(isinstance(c, str) and c for c in self.columns):
            raise ValueError(f"{where}: field 'columns': expected non-empty column names")
        object.__setattr__(self, "columns", tuple(self.columns))
        formats = tuple(self.formats) if self.formats else ("",) * len(self.columns)
        if len(formats) != len(self.columns) or not all(isinstance(f, str) for f in formats):
            raise ValueError(f"{where}: field 'formats': expected {len(self.columns)} format strings (one "
                             f"per column), got {self.formats!r}")
        object.__setattr__(self, "formats", formats)
        rows = []
        for i, row in enumerate(self.rows):
            if len(row) != len(self.columns):
                raise ValueError(f"{where}: field 'rows[{i}]': expected {len(self.columns)} cells (columns "
                                 f"{list(self.columns)}), got {len(row)}")
            cells = tuple(_cell(v, f"{where}: field 'rows[{i}][{j}]'") for j, v in enumerate(row))
            for j, (v, spec) in enumerate(zip(cells, formats, strict=True)):
                try:
                    cell_text(v, spec)
                except (ValueError, TypeError) as exc:
                    raise ValueError(f"{where}: field 'rows[{i}][{j}]' (column {self.columns[j]!r}): format "
                                     f"{spec!r} does not apply to {v!r}: {exc}") from None
            rows.append(cells)
        object.__setattr__(self, "rows", tuple(rows))

    def markdown(self) -> str:
        """The table in Markdown, columns padded to a common width (readable as plain text too); numeric
        columns right-aligned.

        >>> print(Table("t", ("name", "time [s]"), (("a", 1.25), ("bb", 10.0)), ("", ".2f")).markdown())
        | name | time [s] |
        |:-----|---------:|
        | a    |     1.25 |
        | bb   |    10.00 |
        """
        texts = [[cell_text(v, f).replace("|", "\\|") for v, f in zip(r, self.formats, strict=True)]
                 for r in self.rows]
        head = [c.replace("|", "\\|") for c in self.columns]
        width = [max([len(head[j]), 3] + [len(t[j]) for t in texts]) for j in range(len(head))]
        right = [any(isinstance(r[j], int | float) and not isinstance(r[j], bool) for r in self.rows)
                 for j in range(len(head))]

        def line(cells: Sequence[str]) -> str:
            return "| " + " | ".join(c.rjust(w) if r else c.ljust(w)
                                     for c, w, r in zip(cells, width, right, strict=True)) + " |"

        rule = "|" + "|".join(("-" * (w + 1) + ":") if r else (":" + "-" * (w + 1))
                              for w, r in zip(width, right, strict=True)) + "|"
        return "\n".join([line(head), rule, *(line(t) for t in texts)])


@dataclass(frozen=True)
class Ratio:
    """A ratio measured in one run: ``value`` and what it ``compares`` (``"A / B, conditions"``)."""

    name: str
    value: float
    compares: str
    format: str = ".2f"

    def __post_init__(self) -> None:
        where = f"ratio {self.name!r}"
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"{where}: field 'name': expected a non-empty string")
        value = _cell(self.value, f"{where}: field 'value'")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{where}: field 'value': expected a finite number, got {self.value!r}")
        object.__setattr__(self, "value", float(value))
        if not isinstance(self.compares, str) or not self.compares:
            raise ValueError(f"{where}: field 'compares': expected a non-empty string (what over what)")
        try:
            format(self.value, self.format)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{where}: field 'format': {self.format!r} does not format a float: "
                             f"{exc}") from None

    def text(self) -> str:
        return f"{format(self.value, self.format)}x ({self.compares})"


@dataclass(frozen=True)
class Record:
    """One run of one benchmark (module notes); ``context`` as :func:`start_context` and
    :func:`finish_context` make it."""

    benchmark: str
    title: str
    tables: tuple[Table, ...]
    ratios: tuple[Ratio, ...] = ()
    notes: tuple[str, ...] = ()
    context: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.benchmark not in BENCHMARKS:
            raise ValueError(f"field 'benchmark': unknown benchmark {self.benchmark!r} (known: "
                             f"{', '.join(BENCHMARKS)})")
        if not isinstance(self.title, str) or not self.title:
            raise ValueError("field 'title': expected a non-empty string")
        names = [r.name for r in self.ratios]
        if len(set(names)) != len(names):
            raise ValueError(f"field 'ratios': names repeat: {names}")
        if not all(isinstance(n, str) for n in self.notes):
            raise ValueError("field 'notes': expected strings")
        object.__setattr__(self, "tables", tuple(self.tables))
        object.__setattr__(self, "ratios", tuple(self.ratios))
        object.__setattr__(self, "notes", tuple(self.notes))
        _check_context(self.context)

    def to_json(self) -> dict[str, Any]:
        return {"schema": SCHEMA, "benchmark": self.benchmark, "title": self.title,
                "tables": [{"title": t.title, "columns": list(t.columns), "formats": list(t.formats),
                            "rows": [list(r) for r in t.rows]} for t in self.tables],
                "ratios": [{"name": r.name, "value": r.value, "compares": r.compares, "format": r.format}
                           for r in self.ratios],
                "notes": list(self.notes), "context": dict(self.context)}

    @classmethod
    def from_json(cls, obj: Any) -> Record:
        """A record from its JSON form; ``ValueError`` naming the field otherwise."""
        if not isinstance(obj, dict):
            raise ValueError("expected a JSON object")
        if obj.get("schema") != SCHEMA:
            raise ValueError(f"field 'schema': expected {SCHEMA}, got {obj.get('schema')!r}")
        kinds = {"benchmark": str, "title": str, "tables": list, "ratios": list, "notes": list,
                 "context": dict}
        for key, kind in kinds.items():
            if not isinstance(obj.get(key), kind):
                raise ValueError(f"field {key!r}: expected a {kind.__name__}, got {obj.get(key)!r:.80}")
        tables = []
        for i, t in enumerate(obj["tables"]):
            if not isinstance(t, dict) or not all(isinstance(t.get(k), kind) for k, kind in
                                                  (("title", str), ("columns", list), ("formats", list),
                                                   ("rows", list))):
                raise ValueError(f"field 'tables[{i}]': expected an object with title, columns, formats and "
                                 "rows")
            try:
                tables.append(Table(t["title"], tuple(t["columns"]), tuple(tuple(r) for r in t["rows"]),
                                    tuple(t["formats"])))
            except (ValueError, TypeError) as exc:
                raise ValueError(f"field 'tables[{i}]': {exc}") from None
        ratios = []
        for i, r in enumerate(obj["ratios"]):
            if not isinstance(r, dict) or set(r) != {"name", "value", "compares", "format"}:
                raise ValueError(f"field 'ratios[{i}]': expected an object with name, value, compares and "
                                 "format")
            try:
                ratios.append(Ratio(r["name"], r["value"], r["compares"], r["format"]))
            except (ValueError, TypeError) as exc:
                raise ValueError(f"field 'ratios[{i}]': {exc}") from None
        return cls(obj["benchmark"], obj["title"], tuple(tables), tuple(ratios), tuple(obj["notes"]),
                   obj["context"])


# ------------------------------------------------------------------------------------------------- context
def _utc_now() -> str:
    return dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def _parse_utc(text: Any, key: str) -> dt.datetime:
    try:
        return dt.datetime.strptime(text, "%Y-%m-%dT%H:%M:%SZ").replace(tzinfo=dt.UTC)
    except (TypeError, ValueError):
        raise ValueError(f"field 'context.{key}': expected a UTC time YYYY-MM-DDTHH:MM:SSZ, "
                         f"got {text!r}") from None


def machine() -> dict[str, Any]:
    """CPU model (``/proc/cpuinfo``), logical cores (all, and available to this process), memory [GiB]
    (``/proc/meminfo``), OS and Python. What cannot be read is None."""
    cpu = None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    memory = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                memory = round(int(line.split()[1]) / 2**20, 1)  # kB -> GiB
                break
    except (OSError, ValueError, IndexError):
        pass
    available = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"cpu": cpu or platform.processor() or None, "cores": os.cpu_count(), "cores_available": available,
            "memory_gib": memory, "os": f"{platform.system()} {platform.release()}",
            "python": platform.python_version()}


def git_state(root: Path = paths.ROOT) -> dict[str, Any]:
    """``{"commit", "dirty", "changes"}`` of the working tree at ``root``: HEAD, whether any tracked file
    differs from it or an untracked file exists, and ``git status --porcelain``'s lines. Reads only
    (``--no-optional-locks``: no index refresh). None where git is not available."""
    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(["git", "--no-optional-locks", "-C", str(root), *args], capture_output=True,
                                 text=True, timeout=60)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return out.stdout if out.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    status = git("status", "--porcelain")
    changes = [ln for ln in (status or "").splitlines() if ln.strip()]
    return {"commit": commit.strip() if commit else None, "dirty": None if status is None else bool(changes),
            "changes": changes}


def _load() -> list[float] | None:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None


def _versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for name in VERSIONS:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def _command(argv: Sequence[str]) -> list[str]:
    """``argv`` with a script inside the repository as a path relative to its root."""
    out = list(argv)
    if out and Path(out[0]).exists() and Path(out[0]).resolve().is_relative_to(paths.ROOT):
        out[0] = Path(out[0]).resolve().relative_to(paths.ROOT).as_posix()
    return out


def start_context(command: Sequence[str] | None = None) -> dict[str, Any]:
    """The context of a run starting now: UTC time, git state, machine, versions, environment, load, and
    the command (default ``sys.argv``, the script relative to the repository)."""
    return {"started": _utc_now(), "command": _command(sys.argv if command is None else command),
            **git_state(), "machine": machine(), "versions": _versions(),
            "environment": {k: os.environ.get(k) for k in ENVIRONMENT}, "load_start": _load()}


def finish_context(context: Mapping[str, Any]) -> dict[str, Any]:
    """``context`` with the end of the run: UTC time, wall time [s] and the load average now."""
    finished = _utc_now()
    wall = (_parse_utc(finished, "finished") - _parse_utc(context["started"], "started")).total_seconds()
    return {**context, "finished": finished, "wall_s": wall, "load_end": _load()}


def _check_context(c: Mapping[str, Any]) -> None:
    """The context fields the page reads (a record's other context is kept as written)."""
    if not isinstance(c, Mapping):
        raise ValueError("field 'context': expected an object")
    for key in ("started", "finished"):
        _parse_utc(c.get(key), key)
    if not (c.get("commit") is None or isinstance(c.get("commit"), str)):
        raise ValueError(f"field 'context.commit': expected a string or null, got {c.get('commit')!r}")
    if not (c.get("dirty") is None or isinstance(c.get("dirty"), bool)):
        raise ValueError(f"field 'context.dirty': expected true, false or null, got {c.get('dirty')!r}")
    if not isinstance(c.get("command"), list) or not all(isinstance(a, str) for a in c["command"]):
        raise ValueError(f"field 'context.command': expected a list of strings, got {c.get('command')!r}")
    m = c.get("machine")
    if not isinstance(m, Mapping) or not all(k in m for k in ("cpu", "cores", "memory_gib", "os", "python")):
        raise ValueError("field 'context.machine': expected an object with cpu, cores, memory_gib, os and "
                         "python")
    for key in ("load_start", "load_end"):
        v = c.get(key)
        if not (v is None or (isinstance(v, list) and len(v) == 3
                              and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v))):
            raise ValueError(f"field 'context.{key}': expected the three load averages or null, got {v!r}")


# --------------------------------------------------------------------------------------------- files
def recording_disabled() -> bool:
    """True when :data:`NO_RECORD_ENV` asks for scratch runs."""
    return os.environ.get(NO_RECORD_ENV, "").strip() not in ("", "0")


def write_record(record: Record, folder: str | Path = RESULTS) -> Path:
    """Write ``record`` to ``folder/<benchmark>-<UTC start, YYYYmmddTHHMMSSZ>.json`` atomically (a second
    run started in the same second gets ``-2``, ``-3``, ...; no record is overwritten). Returns the path."""
    if "finished" not in record.context:
        raise ValueError(f"record of {record.benchmark!r}: field 'context.finished' missing (finish_context)")
    stamp = _parse_utc(record.context["started"], "started").strftime("%Y%m%dT%H%M%SZ")
    folder = Path(folder)
    path, n = folder / f"{record.benchmark}-{stamp}.json", 1
    while path.exists():
        n += 1
        path = folder / f"{record.benchmark}-{stamp}-{n}.json"
    return io.write_json(path, record.to_json())


def read_record(path: str | Path) -> Record:
    """The record in ``path``; ``ValueError`` naming the file and the field if it is malformed (and if its
    file name is not of its benchmark)."""
    path = Path(path)
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
        record = Record.from_json(obj)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON: {exc}") from None
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{path}: {exc}") from None
    if not path.name.startswith(f"{record.benchmark}-"):
        raise ValueError(f"{path}: field 'benchmark': {record.benchmark!r}, but the file name is of another "
                         "benchmark")
    return record


def latest(folder: str | Path = RESULTS) -> dict[str, Record]:
    """The newest record of each benchmark in ``folder`` (by start time; of two started in the same second
    the later written, ``-2`` after none), in the order of :data:`BENCHMARKS`."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder of benchmark records")
    newest: dict[str, tuple[tuple[str, int], Record]] = {}
    for path in sorted(folder.glob("*.json")):
        rec = read_record(path)
        second = re.search(r"Z-(\d+)\.json$", path.name)  # the n-th record started in the same second
        key = (rec.context["started"], int(second.group(1)) if second else 1)
        if rec.benchmark not in newest or key > newest[rec.benchmark][0]:
            newest[rec.benchmark] = (key, rec)
    return {name: newest[name][1] for name in BENCHMARKS if name in newest}


# ---------------------------------------------------------------------------------------------- page
def context_line(context: Mapping[str, Any]) -> str:
    """The line under a benchmark: "Measured on <machine> at commit <short> on <date>, load <a>-<b>", the
    run's wall time and its command."""
    m = context["machine"]
    cores = f"{m['cores']} cores" if m.get("cores_available") in (None, m["cores"]) else \
        f"{m['cores_available']} of {m['cores']} cores"
    memory = "" if m["memory_gib"] is None else f", {m['memory_gib']:g} GiB"
    where = f"{m['cpu'] or 'unknown CPU'} ({cores}{memory}, {m['os']}, Python {m['python']})"
    commit = "an unknown commit" if context["commit"] is None else f"`{context['commit'][:7]}`"
    if context.get("dirty"):
        commit += " with uncommitted changes"
    date = _parse_utc(context["started"], "started").strftime("%Y-%m-%d %H:%M UTC")

    def load(key: str) -> str:
        v = context.get(key)
        return "?" if v is None else f"{v[0]:.2f}"

    cmd = " ".join(shlex.quote(a) for a in context["command"])
    return (f"Measured on {where} at commit {commit} on {date}, load {load('load_start')}-{load('load_end')} "
            f"(1-minute averages at start and end; the run took {float(context.get('wall_s', 0.0)):.0f} s: "
            f"`{cmd}`).")


def render_record(record: Record) -> str:
    """One record as Markdown: heading (level 3, under the page's "Current figures"), tables, ratios, notes,
    the context line."""
    out = [f"### {record.title}", ""]
    for t in record.tables:
        out += [f"**{t.title}**", "", t.markdown(), ""]
    if record.ratios:
        out += ["Ratios, both sides measured in this run:", ""]
        out += [f"- {r.name}: {r.text()}" for r in record.ratios] + [""]
    if record.notes:
        out += [f"- {n}" for n in record.notes] + [""]
    out += [context_line(record.context), ""]
    return "\n".join(out)


def performance_page(records: Mapping[str, Record]) -> str:
    """The generated block of ``docs/performance.md``: each record (in the order of :data:`BENCHMARKS`),
    then the benchmarks without a record."""
    for name, rec in records.items():
        if name not in BENCHMARKS or rec.benchmark != name:
            raise ValueError(f"performance_page: record {name!r} is of benchmark {rec.benchmark!r}; expected "
                             f"the mapping latest() returns (benchmark name -> its record)")
    if not records:
        return "No benchmark records yet: run `make bench`.\n"
    missing = [f"{n} (`{BENCHMARKS[n]}`)" for n in BENCHMARKS if n not in records]
    return "\n".join([*(render_record(records[n]) for n in BENCHMARKS if n in records),
                      *([f"No record yet of {', '.join(missing)}.\n"] if missing else [])])


def split_page(text: str, where: str | Path) -> tuple[str, str, str]:
    """(text up to and with :data:`BEGIN` and its line end, the block, :data:`END` and the rest)."""
    for marker in (BEGIN, END):
        if text.count(marker) != 1:
            raise ValueError(f"{where}: expected the marker {marker!r} once, found it {text.count(marker)} "
                             "times")
    head, rest = text.split(BEGIN, 1)
    if not rest.startswith("\n") or END not in rest:
        raise ValueError(f"{where}: expected the marker {BEGIN!r} at the end of a line and before {END!r}")
    block, tail = rest[1:].split(END, 1)
    return head + BEGIN + "\n", block, END + tail


def write_page(page: str | Path = PAGE, folder: str | Path = RESULTS) -> Path:
    """Rewrite the generated block of ``page`` from :func:`latest` of ``folder`` (atomically; the rest of
    the page as it is)."""
    page = Path(page)
    if not page.is_file():
        raise FileNotFoundError(f"{page}: no such page")
    head, _, tail = split_page(page.read_text(encoding="utf-8"), page)
    return io.write_text(page, head + performance_page(latest(folder)) + tail)


# --------------------------------------------------------------------------------------- benchmarks
def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``--no-record`` and ``--record-dir DIR`` for a benchmark's command line."""
    parser.add_argument("--no-record", action="store_true",
                        help=f"print only, write no record (also: ${NO_RECORD_ENV}=1)")
    parser.add_argument("--record-dir", type=Path, default=RESULTS,
                        help="folder of the record (default: benchmarks/results)")
    return parser


class Report:
    """What one benchmark run prints and records (module notes): the context starts on construction.

    Parameters
    ----------
    benchmark : str
        One of :data:`BENCHMARKS`.
    title : str
        Printed first; the record's heading on the page.
    args : argparse.Namespace, optional
        With ``no_record`` and ``record_dir`` (:func:`add_arguments`).
    record : bool
        False for a run that must not become the page's figure (a ``--quick`` run); printed only.
    echo : callable
        Where the text goes (``print``).
    """

    def __init__(self, benchmark: str, title: str, args: argparse.Namespace | None = None, *,
                 record: bool = True, echo: Callable[[str], Any] = print):
        if benchmark not in BENCHMARKS:
            raise ValueError(f"Report: unknown benchmark {benchmark!r} (known: {', '.join(BENCHMARKS)})")
        self.benchmark, self.title, self.echo = benchmark, title, echo
        self.folder = Path(getattr(args, "record_dir", None) or RESULTS)
        self.why_not = ("--no-record" if getattr(args, "no_record", False) else
                        f"${NO_RECORD_ENV}" if recording_disabled() else None if record else "a quick run")
        self.tables: list[Table] = []
        self.ratios: list[Ratio] = []
        self.notes: list[str] = []
        self.context = start_context()
        echo(title)

    def table(self, title: str, columns: Sequence[str], rows: Sequence[Sequence[Any]],
              formats: Sequence[str] | None = None) -> Table:
        """Build a table (cells formatted once, :class:`Table`), print it in Markdown and keep it."""
        t = Table(title, tuple(columns), tuple(tuple(r) for r in rows), tuple(formats or ()))
        self.tables.append(t)
        self.echo(f"\n### {title}\n\n{t.markdown()}\n")
        return t

    def ratio(self, name: str, value: float, compares: str, fmt: str = ".2f") -> float:
        """Keep and print a ratio of this run; returns its value."""
        r = Ratio(name, value, compares, fmt)
        self.ratios.append(r)
        self.echo(f"ratio {name}: {r.text()}")
        return r.value

    def note(self, text: str) -> None:
        """Keep and print a note (a result that is no table cell)."""
        if not isinstance(text, str):
            raise ValueError(f"Report.note: expected a string, got {type(text).__name__}")
        self.notes.append(text)
        self.echo(text)

    def check(self, name: str, ok: bool) -> bool:
        """A target: kept as the note ``PASS  name`` or ``FAIL  name``."""
        self.note(f"{'PASS' if ok else 'FAIL'}  {name}")
        return bool(ok)

    def finish(self) -> Path | None:
        """Write the record (unless this is a scratch run); print and return its path."""
        record = Record(self.benchmark, self.title, tuple(self.tables), tuple(self.ratios), tuple(self.notes),
                        finish_context(self.context))
        if self.why_not:
            self.echo(f"\nnot recorded ({self.why_not})")
            return None
        path = write_record(record, self.folder)
        self.echo(f"\nrecord: {_command([str(path)])[0]}")
        return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tcu_lib.perf", description="Benchmark records.")
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("page", help="rewrite docs/performance.md's generated block from the latest records")
    p.add_argument("--results", type=Path, default=RESULTS, help="folder of the records")
    p.add_argument("--page", type=Path, default=PAGE, help="the page")
    args = ap.parse_args(argv)
    try:
        path = write_page(args.page, args.results)
    except (ValueError, FileNotFoundError) as exc:
        print(f"python -m tcu_lib.perf page: {exc}", file=sys.stderr)
        return 1
    print(f"{path}: generated block rewritten from {len(latest(args.results))} records in {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
