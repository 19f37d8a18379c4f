"""The benchmark scripts import what they measure: a renamed function shows here, not at `make bench`.

Each script of ``benchmarks/`` is imported as a module (its ``main`` is not run: timings belong to
``make bench``, never to a test).
"""

import importlib.util

import pytest

from tcu_lib import paths

SCRIPTS = sorted((paths.ROOT / "benchmarks").glob("bench_*.py"))


@pytest.mark.parametrize("script", SCRIPTS, ids=[s.stem for s in SCRIPTS])
def test_benchmark_imports(script):
    spec = importlib.util.spec_from_file_location(f"benchmark_{script.stem}", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert callable(module.main)


def test_there_are_benchmarks():
    assert {s.stem for s in SCRIPTS} >= {"bench_plant", "bench_linear", "bench_nnarx", "bench_mpc"}
