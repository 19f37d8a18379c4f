"""Benchmark records and the generated performance page (tcu_lib.perf), and the record of a full study run.

The records are written into tmp folders with contexts fixed by hand (times, commit, machine, load), so the
expected file names, the newest record and the rendered lines are known exactly; one test reads the real
context of this process and checks it against independent sources (numpy's own version, git's HEAD, the
interpreter). The last tests hold the committed page to the committed records.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tcu_lib import io, paths, perf, pipeline

STARTED = "2026-12-25T12:03:01Z"


def context(started: str = STARTED, finished: str = "2026-12-25T12:04:41Z", **kw) -> dict:
    """A complete context with known values (as start_context and finish_context write it)."""
    return {"started": started, "finished": finished, "wall_s": 100.0, "command": ["benchmarks/bench_x.py"],
            "commit": "0123456789abcdef0123456789abcdef01234567", "dirty": False, "changes": [],
            "machine": {"cpu": "Test CPU 9000", "cores": 2, "cores_available": 2, "memory_gib": 23.5,
                        "os": "Linux 6.1", "python": "3.11.7"},
            "versions": {"numpy": "2.0", "casadi": "3.8", "torch": "2.5"}, "environment": {},
            "load_start": [1.5, 1.0, 0.5], "load_end": [2.25, 1.0, 0.5], **kw}


def table() -> perf.Table:
    return perf.Table("Speed", ("variant", "wall [s]", "runs", "ok"),
                      (("water", np.float64(0.0581), np.int64(3), True), ("oil", float("inf"), None, False)),
                      ("", ".3f", "d", ""))


def record(benchmark: str = "plant", started: str = STARTED, **ctx) -> perf.Record:
    return perf.Record(benchmark, f"{benchmark} title", (table(),),
                       (perf.Ratio("exact against RK4", 39.125, "RK4 wall time / exact wall time", ".1f"),),
                       ("PASS  target",), context(started, **ctx))


def write_json(path: Path, obj) -> Path:
    path.write_text(json.dumps(obj))
    return path


# ------------------------------------------------------------------------------------------ records
def test_record_round_trip(tmp_path):
    rec = record()
    path = perf.write_record(rec, tmp_path)
    assert path == tmp_path / "plant-20261225T120301Z.json"  # <benchmark>-<UTC start>
    back = perf.read_record(path)
    assert back == rec
    obj = json.loads(path.read_text())
    assert obj["schema"] == perf.SCHEMA and obj["benchmark"] == "plant"
    # numpy scalars as JSON numbers, inf as its text (JSON has no such number), None as null
    assert obj["tables"][0]["rows"] == [["water", 0.0581, 3, True], ["oil", "inf", None, False]]
    assert obj["ratios"] == [{"name": "exact against RK4", "value": 39.125,
                              "compares": "RK4 wall time / exact wall time", "format": ".1f"}]
    assert path.read_bytes() == io.write_json(tmp_path / "again.json", rec.to_json()).read_bytes()


def test_write_record_never_overwrites(tmp_path):
    first, second, third = (perf.write_record(record(), tmp_path) for _ in range(3))
    assert [p.name for p in (first, second, third)] == [
        "plant-20261225T120301Z.json", "plant-20261225T120301Z-2.json", "plant-20261225T120301Z-3.json"]
    with pytest.raises(ValueError, match="record of 'plant': field 'context.finished' missing"):
        perf.write_record(_unfinished(), tmp_path)


def _unfinished() -> perf.Record:
    """A record whose context has no end (Record itself refuses it, so build it past the check)."""
    rec = record()
    object.__setattr__(rec, "context", {k: v for k, v in rec.context.items() if k != "finished"})
    return rec


def test_latest_takes_the_newest_record_of_each_benchmark(tmp_path):
    perf.write_record(record("plant", "2026-12-25T10:00:00Z", finished="2026-12-25T10:01:00Z"), tmp_path)
    newest = perf.write_record(record("plant", "2026-12-25T11:00:00Z", finished="2026-12-25T11:01:00Z"),
                               tmp_path)
    perf.write_record(record("plant", "2026-12-24T23:00:00Z", finished="2026-12-24T23:01:00Z"), tmp_path)
    mpc = perf.write_record(record("mpc", "2026-12-20T09:00:00Z", finished="2026-12-20T09:30:00Z"), tmp_path)
    same_second = perf.write_record(record("mpc", "2026-12-20T09:00:00Z", finished="2026-12-20T09:30:00Z"),
                                    tmp_path)
    (tmp_path / ".plant-x.json.abc.tmp").write_text("{half a record")  # an interrupted write: not a record
    got = perf.latest(tmp_path)
    assert list(got) == ["plant", "mpc"]  # the order of BENCHMARKS
    assert got["plant"].context["started"] == "2026-12-25T11:00:00Z" == perf.read_record(newest).context[
        "started"]
    assert same_second.name == mpc.name.replace(".json", "-2.json")  # a tie in time: the later written
    assert perf.latest(tmp_path)["mpc"] == perf.read_record(same_second)
    (tmp_path / "empty").mkdir()
    assert perf.latest(tmp_path / "empty") == {}
    with pytest.raises(FileNotFoundError, match="no-such: no such folder of benchmark records"):
        perf.latest(tmp_path / "no-such")


# ------------------------------------------------------------------------------------------ errors
@pytest.mark.parametrize("change, message", [
    (lambda o: o.update(schema=2), r"field 'schema': expected 1, got 2"),
    (lambda o: o.update(benchmark="warp_drive"), r"field 'benchmark': unknown benchmark 'warp_drive'"),
    (lambda o: o.pop("title"), r"field 'title': expected a str"),
    (lambda o: o.update(tables={}), r"field 'tables': expected a list"),
    (lambda o: o["tables"][0]["rows"][1].pop(), r"field 'tables\[0\]': table 'Speed': field 'rows\[1\]': "
                                                r"expected 4 cells"),
    (lambda o: o["tables"][0]["rows"][0].__setitem__(2, 2.5),
     r"field 'rows\[0\]\[2\]' \(column 'runs'\): format 'd' does not apply to 2.5"),
    (lambda o: o["tables"][0]["rows"][0].__setitem__(1, [1, 2]),
     r"field 'rows\[0\]\[1\]': expected a str, int, float, bool or None, got list"),
    (lambda o: o["tables"][0].update(formats=["", ".3f"]), r"field 'formats': expected 4 format strings"),
    (lambda o: o["tables"][0].pop("columns"), r"field 'tables\[0\]': expected an object with title, columns"),
    (lambda o: o["ratios"][0].update(value="fast"), r"field 'ratios\[0\]': ratio 'exact against RK4': "
                                                    r"field 'value': expected a finite number"),
    (lambda o: o["ratios"][0].update(value=None), r"field 'value': expected a finite number"),
    (lambda o: o["ratios"][0].pop("compares"), r"field 'ratios\[0\]': expected an object with name, value"),
    (lambda o: o["ratios"].append(dict(o["ratios"][0])), r"field 'ratios': names repeat"),
    (lambda o: o["context"].update(started="yesterday"), r"field 'context.started': expected a UTC time "
                                                         r"YYYY-MM-DDTHH:MM:SSZ, got 'yesterday'"),
    (lambda o: o["context"].pop("finished"), r"field 'context.finished': expected a UTC time"),
    (lambda o: o["context"].update(dirty="yes"), r"field 'context.dirty': expected true, false or null"),
    (lambda o: o["context"].update(commit=7), r"field 'context.commit': expected a string or null"),
    (lambda o: o["context"]["machine"].pop("cpu"), r"field 'context.machine': expected an object with cpu"),
    (lambda o: o["context"].update(load_end=[1.0]), r"field 'context.load_end': expected the three load "
                                                    r"averages"),
    (lambda o: o["context"].update(command="run it"), r"field 'context.command': expected a list of strings"),
])
def test_a_malformed_record_names_the_file_and_the_field(tmp_path, change, message):
    obj = record().to_json()
    change(obj)
    path = write_json(tmp_path / "plant-20261225T120301Z.json", obj)
    with pytest.raises(ValueError, match=re.escape(str(path)) + ": .*" + message):
        perf.read_record(path)
    with pytest.raises(ValueError, match=re.escape(str(path))):
        perf.latest(tmp_path)  # one bad record stops the page: it is not silently left out


def test_files_that_are_no_records(tmp_path):
    (tmp_path / "plant-1.json").write_text("{half")
    with pytest.raises(ValueError, match=re.escape(str(tmp_path / "plant-1.json")) + ": not JSON"):
        perf.read_record(tmp_path / "plant-1.json")
    with pytest.raises(ValueError, match=r"plant-2.json: expected a JSON object"):
        perf.read_record(write_json(tmp_path / "plant-2.json", [1, 2]))
    # a record under another benchmark's name
    with pytest.raises(ValueError, match=r"mpc-3.json: field 'benchmark': 'plant', but the file name is of "
                                         r"another benchmark"):
        perf.read_record(write_json(tmp_path / "mpc-3.json", record().to_json()))


def test_records_and_reports_refuse_what_they_cannot_hold(tmp_path):
    with pytest.raises(ValueError, match="field 'benchmark': unknown benchmark 'warp' \\(known: plant, "):
        record("warp")
    with pytest.raises(ValueError, match="Report: unknown benchmark 'warp'"):
        perf.Report("warp", "t", echo=lambda s: None)
    with pytest.raises(ValueError, match="ratio 'r': field 'value': expected a finite number, got nan"):
        perf.Ratio("r", float("nan"), "a / b")
    with pytest.raises(ValueError, match="ratio 'r': field 'compares': expected a non-empty string"):
        perf.Ratio("r", 2.0, "")
    with pytest.raises(ValueError, match="ratio 'r': field 'format': 'd' does not format a float"):
        perf.Ratio("r", 2.0, "a / b", "d")
    with pytest.raises(ValueError, match="table 't': field 'columns': expected non-empty column names"):
        perf.Table("t", (), (), ())
    with pytest.raises(ValueError, match="table '': field 'title': expected a non-empty string"):
        perf.Table("", ("a",), (), ())
    with pytest.raises(ValueError, match="Report.note: expected a string, got float"):
        perf.Report("plant", "t", echo=lambda s: None).note(1.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="performance_page: record 'mpc' is of benchmark 'plant'"):
        perf.performance_page({"mpc": record("plant")})


# ------------------------------------------------------------------------------------------ atomic
def test_an_interrupted_write_leaves_no_half_record(tmp_path, monkeypatch):
    good = perf.write_record(record(), tmp_path)
    before = good.read_bytes()

    def fail(*args):
        raise OSError("disk full")

    monkeypatch.setattr(io.os, "fsync", fail)  # the write dies after the content, before the rename
    with pytest.raises(OSError, match="disk full"):
        perf.write_record(record(), tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [good.name]  # no temp file, no second record
    page = tmp_path / "performance.md"
    page.write_text(f"intro\n{perf.BEGIN}\nold\n{perf.END}\n")
    text = page.read_bytes()
    with pytest.raises(OSError, match="disk full"):
        perf.write_page(page, tmp_path)
    assert page.read_bytes() == text and good.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([good.name, page.name])


# ------------------------------------------------------------------------------------------ page
def test_markdown_table_and_record_rendering():
    assert table().markdown().splitlines() == [
        "| variant | wall [s] | runs | ok    |",
        "|:--------|---------:|-----:|:------|",
        "| water   |    0.058 |    3 | True  |",
        "| oil     |      inf |      | False |"]
    assert perf.Table("t", ("a|b",), (("x|y",),), ()).markdown().splitlines()[2] == "| x\\|y |"  # escaped
    text = perf.render_record(record())
    assert text.splitlines() == [
        "### plant title", "", "**Speed**", "", *table().markdown().splitlines(), "",
        "Ratios, both sides measured in this run:", "", "- exact against RK4: 39.1x (RK4 wall time / exact "
        "wall time)", "", "- PASS  target", "",
        "Measured on Test CPU 9000 (2 cores, 23.5 GiB, Linux 6.1, Python 3.11.7) at commit `0123456` on "
        "2026-12-25 12:03 UTC, load 1.50-2.25 (1-minute averages at start and end; the run took 100 s: "
        "`benchmarks/bench_x.py`)."]
    assert text.endswith(".\n")


def test_context_line_states_a_dirty_tree_unknown_commit_and_shared_cores():
    line = perf.context_line(context(dirty=True))
    assert "at commit `0123456` with uncommitted changes on 2026-12-25 12:03 UTC" in line
    c = context(commit=None, load_end=None)
    c["machine"] = {**c["machine"], "cores_available": 1, "memory_gib": None}
    line = perf.context_line(c)
    assert "(1 of 2 cores, Linux 6.1," in line and "at commit an unknown commit" in line
    assert "load 1.50-?" in line


def test_performance_page_from_records_in_a_folder(tmp_path):
    perf.write_record(record("mpc", "2026-12-25T10:00:00Z", finished="2026-12-25T10:05:00Z"), tmp_path)
    perf.write_record(record("plant"), tmp_path)
    page = perf.performance_page(perf.latest(tmp_path))
    assert page == perf.render_record(record("plant")) + "\n" + perf.render_record(
        record("mpc", "2026-12-25T10:00:00Z", finished="2026-12-25T10:05:00Z")) + "\n" + (
        "No record yet of linear (`python benchmarks/bench_linear.py`), nnarx (`python "
        "benchmarks/bench_nnarx.py`), compiled (`python benchmarks/bench_compiled.py`), csolver (`python "
        "benchmarks/bench_csolver.py`), qp (`python benchmarks/bench_qp.py`), sweep (`python "
        "benchmarks/bench_sweep.py`), live (`python benchmarks/bench_live.py`), paper (`make paper`).\n")
    assert page.index("### plant title") < page.index("### mpc title")  # BENCHMARKS' order, not time order
    assert perf.performance_page({}) == "No benchmark records yet: run `make bench`.\n"


def test_the_page_block_is_replaced_and_the_rest_kept(tmp_path):
    perf.write_record(record(), tmp_path)
    page = tmp_path / "performance.md"
    head, tail = "# Performance\n\nintro text\n\n", "\n\nafter the block\n"
    page.write_text(f"{head}{perf.BEGIN}\nan old block\nof two lines\n{perf.END}{tail}")
    perf.write_page(page, tmp_path)
    new = page.read_text()
    assert new == f"{head}{perf.BEGIN}\n{perf.performance_page(perf.latest(tmp_path))}{perf.END}{tail}"
    assert perf.split_page(new, page)[1] == perf.performance_page(perf.latest(tmp_path))
    perf.write_page(page, tmp_path)
    assert page.read_text() == new  # idempotent


BEGIN_RE = re.escape(perf.BEGIN[:25])  # "<!-- performance:begin (w"


@pytest.mark.parametrize("text, message", [
    ("no markers at all\n", f"expected the marker '{BEGIN_RE}.*' once, found it 0 times"),
    (f"{perf.BEGIN}\n", "expected the marker '<!-- performance:end -->' once, found it 0 times"),
    (f"{perf.BEGIN}\n{perf.BEGIN}\n{perf.END}\n", f"expected the marker '{BEGIN_RE}.*' once, found it 2 "
                                                 "times"),
    (f"{perf.END}\n{perf.BEGIN}\n", f"expected the marker '{BEGIN_RE}.*' at the end of a line and before"),
    (f"{perf.BEGIN} text\n{perf.END}\n", f"expected the marker '{BEGIN_RE}.*' at the end of a line"),
])
def test_a_page_without_its_markers_is_refused(tmp_path, text, message):
    page = tmp_path / "performance.md"
    page.write_text(text)
    with pytest.raises(ValueError, match=re.escape(str(page)) + ": " + message):
        perf.write_page(page, tmp_path)
    assert page.read_text() == text
    with pytest.raises(FileNotFoundError, match="nothing.md: no such page"):
        perf.write_page(tmp_path / "nothing.md", tmp_path)


def test_command_line_page(tmp_path, capsys):
    perf.write_record(record(), tmp_path)
    page = tmp_path / "p.md"
    page.write_text(f"{perf.BEGIN}\n{perf.END}\n")
    assert perf.main(["page", "--results", str(tmp_path), "--page", str(page)]) == 0
    assert "generated block rewritten from 1 records" in capsys.readouterr().out
    assert "### plant title" in page.read_text()
    page.write_text("markers gone\n")
    assert perf.main(["page", "--results", str(tmp_path), "--page", str(page)]) == 1
    assert re.search(r"python -m tcu_lib.perf page: .*p.md: expected the marker", capsys.readouterr().err)


# ------------------------------------------------------------------------------------------ context
def test_the_context_of_this_process():
    c = perf.finish_context(perf.start_context(["benchmarks/bench_plant.py", "--quick"]))
    assert c["command"] == ["benchmarks/bench_plant.py", "--quick"]
    assert c["machine"]["cores"] == os.cpu_count()
    assert c["machine"]["python"] == ".".join(str(v) for v in sys.version_info[:3])
    assert c["versions"]["numpy"] == np.__version__  # importlib.metadata against the module itself
    head = subprocess.run(["git", "-C", str(paths.ROOT), "rev-parse", "HEAD"], capture_output=True, text=True)
    assert c["commit"] == head.stdout.strip() and isinstance(c["dirty"], bool)
    assert c["dirty"] == bool(c["changes"])
    assert len(c["load_start"]) == len(c["load_end"]) == 3 and all(v >= 0 for v in c["load_start"])
    assert c["finished"] >= c["started"] and c["wall_s"] >= 0
    assert set(c["environment"]) == set(perf.ENVIRONMENT)
    perf._check_context(c)
    if Path("/proc/meminfo").exists():
        kb = int(Path("/proc/meminfo").read_text().split("MemTotal:")[1].split()[0])
        assert c["machine"]["memory_gib"] == pytest.approx(kb / 1024**2, abs=0.05)


def test_git_state_outside_a_repository(tmp_path):
    assert perf.git_state(tmp_path) == {"commit": None, "dirty": None, "changes": []}


# ------------------------------------------------------------------------------------------ Report
def test_report_prints_and_records(tmp_path, monkeypatch):
    monkeypatch.delenv(perf.NO_RECORD_ENV, raising=False)
    out: list[str] = []
    args = perf.add_arguments(argparse.ArgumentParser()).parse_args(["--record-dir", str(tmp_path)])
    rep = perf.Report("plant", "Plant title", args, echo=out.append)
    t = rep.table("Speed", ["variant", "wall [s]"], [("water", 0.5)], ["", ".2f"])
    assert rep.ratio("a against b", 4.0, "b / a") == 4.0
    assert rep.check("target", False) is False
    path = rep.finish()
    assert path is not None and path.parent == tmp_path
    rec = perf.read_record(path)
    assert (rec.title, rec.tables, [r.name for r in rec.ratios], rec.notes) == (
        "Plant title", (t,), ["a against b"], ("FAIL  target",))
    assert out[0] == "Plant title" and out[1] == f"\n### Speed\n\n{t.markdown()}\n"
    assert out[2] == "ratio a against b: 4.00x (b / a)" and out[-1].startswith("\nrecord: ")


@pytest.mark.parametrize("argv, env, record, why", [
    (["--no-record"], "", True, "--no-record"), ([], "1", True, "$TCU_BENCH_NO_RECORD"),
    ([], "0", False, "a quick run")])
def test_scratch_runs_record_nothing(tmp_path, monkeypatch, argv, env, record, why):
    monkeypatch.setenv(perf.NO_RECORD_ENV, env)
    out: list[str] = []
    args = perf.add_arguments(argparse.ArgumentParser()).parse_args([*argv, "--record-dir", str(tmp_path)])
    rep = perf.Report("plant", "t", args, record=record, echo=out.append)
    rep.table("x", ["a"], [(1,)])
    assert rep.finish() is None and out[-1] == f"\nnot recorded ({why})"
    assert list(tmp_path.iterdir()) == []


def test_every_benchmark_script_has_a_name():
    scripts = {p.stem.removeprefix("bench_") for p in (paths.ROOT / "benchmarks").glob("bench_*.py")}
    assert scripts == set(perf.BENCHMARKS) - {"paper"}
    for name in scripts:
        text = (paths.ROOT / "benchmarks" / f"bench_{name}.py").read_text()
        assert f'perf.Report("{name}"' in text, name  # records under its own name


# ------------------------------------------------------------------------------------------ pipeline
def test_the_full_run_of_the_study_records_its_wall_times(tmp_path, monkeypatch):
    monkeypatch.delenv(perf.NO_RECORD_ENV, raising=False)
    monkeypatch.setattr(perf, "RESULTS", tmp_path / "results")
    monkeypatch.setattr(pipeline, "run_all", lambda *a, **kw: {"01_a.ipynb": 12.25, "02_b.ipynb": 3.5})
    monkeypatch.setattr(pipeline, "cache_state", lambda parameters: {
        "sweep_runs": 10, "sweep_models": 2, "compiled_solvers_built": True})
    for argv in (["--root", str(tmp_path / "study")], ["--quick"], [str(paths.NOTEBOOKS / "01_x.ipynb")]):
        assert pipeline.main(argv) == 0
        assert not (tmp_path / "results").exists()  # no record of a partial, quick or other-folder run
    monkeypatch.setenv(perf.NO_RECORD_ENV, "1")
    assert pipeline.main([]) == 0 and not (tmp_path / "results").exists()
    monkeypatch.delenv(perf.NO_RECORD_ENV)
    assert pipeline.main([]) == 0
    (path,) = (tmp_path / "results").iterdir()
    rec = perf.read_record(path)
    assert path.name.startswith("paper-") and rec.context["command"] == ["-m", "tcu_lib.pipeline"]
    (t,) = rec.tables
    assert t.rows[:2] == (("01_a.ipynb", 12.25), ("02_b.ipynb", 3.5))
    assert t.rows[2][0] == "total" and t.rows[2][1] >= 0.0
    assert rec.notes[0].endswith("10 runs and 2 models before, 0 runs and 0 models computed into it: warm")
    assert rec.notes[1] == "compiled solvers (build/cache): built before the run"


def test_cache_state_and_a_cold_run(tmp_path):
    cache = tmp_path / "cache"
    (cache / "runs").mkdir(parents=True)
    (cache / "runs" / "a.json").write_text("{}")
    before = pipeline.cache_state({"cache_dir": str(cache)})
    assert (before["sweep_runs"], before["sweep_models"]) == (1, 0)
    for name in ("b.json", "c.json"):
        (cache / "runs" / name).write_text("{}")
    ctx = perf.start_context(["-m", "tcu_lib.pipeline"])
    before = {**before, "compiled_solvers_built": False}
    path = pipeline.record_full_run({"07_s.ipynb": 1.0}, 1.5, ctx, before, {"cache_dir": str(cache)},
                                    tmp_path / "out")
    rec = perf.read_record(path)
    assert "1 runs and 0 models before, 2 runs and 0 models computed into it: cold for those" in rec.notes[0]
    assert rec.notes[1] == "compiled solvers (build/cache): built during the run"
    assert rec.notes[2] == f"parameters: cache_dir = {str(cache)!r}"
    assert rec.tables[0].rows == (("07_s.ipynb", 1.0), ("total", 1.5))


# ------------------------------------------------------------------------------------------ committed
def test_the_committed_page_is_generated_from_the_committed_records():
    """docs/performance.md's block is performance_page(latest(benchmarks/results)): after a benchmark or a
    full study run, `python -m tcu_lib.perf page` (make bench ends with it) brings the page up to date."""
    _, block, _ = perf.split_page(perf.PAGE.read_text(encoding="utf-8"), perf.PAGE)
    assert block == perf.performance_page(perf.latest(perf.RESULTS)), \
        "docs/performance.md is not the latest records: run `python -m tcu_lib.perf page`"


def test_there_is_a_committed_record_of_every_benchmark():
    assert set(perf.latest(perf.RESULTS)) >= set(perf.BENCHMARKS) - {"paper"}
