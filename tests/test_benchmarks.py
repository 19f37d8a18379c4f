"""The benchmark scripts import what they measure: a renamed function shows here, not at `make bench`.

Each script of ``benchmarks/`` is imported as a module (its ``main`` is not run: timings belong to
``make bench``, never to a test). do-mpc, the peer of ``bench_mpc.py``, is not in the study's environment:
its module imports without it (``import_do_mpc`` returns None).
"""

import importlib.util
import sys

import pytest

from tcu_lib import paths

SCRIPTS = sorted((paths.ROOT / "benchmarks").glob("bench_*.py"))


@pytest.mark.parametrize("script", SCRIPTS, ids=[s.stem for s in SCRIPTS])
def test_benchmark_imports(script, monkeypatch):
    monkeypatch.syspath_prepend(str(script.parent))  # as when run as a script: its helpers (dompc_peer)
    spec = importlib.util.spec_from_file_location(f"benchmark_{script.stem}", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert callable(module.main)


def test_there_are_benchmarks():
    assert {s.stem for s in SCRIPTS} >= {"bench_plant", "bench_linear", "bench_nnarx", "bench_mpc"}


def test_peer_module_imports_without_do_mpc(monkeypatch):
    monkeypatch.syspath_prepend(str(paths.ROOT / "benchmarks"))
    import dompc_peer

    monkeypatch.setattr(dompc_peer, "BENCH_SITE", paths.ROOT / "build" / "no-such-site")
    monkeypatch.setitem(sys.modules, "do_mpc", None)  # as if not installed
    assert dompc_peer.import_do_mpc() is None
    from tcu_lib.models.nnarx import NNARX

    with pytest.raises(ModuleNotFoundError, match="do-mpc is not installed: `make bench` puts it into"):
        dompc_peer.DoMPCController(NNARX(N=2, hidden=3, seed=0), horizon=4)
