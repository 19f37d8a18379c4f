"""Test-suite settings: strict mode, the shared quick study, the tiers and how the tests are spread.

Strict mode
    ``TCU_STRICT=1`` (:mod:`tcu_lib.events`) is set before any test runs, so that a programming error in the
    closed loop fails the test instead of becoming a fallback; the notebooks that the tests execute inherit
    it through the environment of their kernel.

The quick study
    :func:`quick_study` runs the numbered notebooks in quick mode, in order, in one temporary study folder,
    once per test run (``test_notebooks.py`` checks each notebook's run, ``test_book.py`` renders its
    executed copies).

Tiers (``CONTRIBUTING.md``)
    ``make test`` runs everything. ``make test-fast`` leaves out the tests marked ``slow`` (a few seconds or
    more each, or a module of such tests), ``notebook`` (a papermill run) and ``browser`` (Chromium).

Spreading over the workers (``make test``: ``-n 2 --dist loadscope --no-loadscope-reorder``)
    xdist hands a module's test functions, or a class's methods, to one worker, so that their fixtures are
    built once: the exercise checks are a class per notebook (their runs are independent) and each quick
    pipeline a class of its own. The scopes are handed out in collection order, which
    :func:`pytest_collection_modifyitems` sorts longest first (:data:`FIRST`) so that no long one starts
    last; the quick study's first user comes early and ``test_book.py``, its other user, late.
"""

from __future__ import annotations

import fcntl
import json
import os
from dataclasses import dataclass
from pathlib import Path

import pytest

from tcu_lib import paths
from tcu_lib.pipeline import NotebookFailed, numbered_notebooks, run_notebook, study_folder

os.environ["TCU_STRICT"] = "1"

#: Scopes handed out first, longest first (measured with ``--durations``); then the rest in file order,
#: and last :data:`LAST`.
FIRST = ("tests/test_exercises.py::TestNotebook05", "tests/test_exercises.py::TestNotebook07",
         "tests/test_pipeline.py::TestQuickPipelineOnTheLongCircuit", "tests/test_notebooks.py",
         "tests/test_pipeline.py::TestQuickPipelineOnTheHeaterOnlyUnit",
         "tests/test_exercises.py::TestNotebook02", "tests/test_exercises.py::TestNotebook04",
         "tests/test_exercises.py::TestNotebook06", "tests/test_exercises.py::TestNotebook03",
         "tests/test_exercises.py::TestNotebook01", "tests/test_sweep.py", "tests/test_compiled.py")
#: Scopes handed out last: the book reads the quick study that ``tests/test_notebooks.py`` runs.
LAST = ("tests/test_book.py",)


def scope(item: pytest.Item) -> str:
    """The scope xdist's ``loadscope`` gives a test: its module, or its module and class."""
    return item.nodeid.split("[")[0].rsplit("::", 1)[0]


def pytest_collection_modifyitems(config, items):
    rank = {s: i for i, s in enumerate(FIRST)} | {s: len(FIRST) + 1 + i for i, s in enumerate(LAST)}
    items.sort(key=lambda item: rank.get(scope(item), len(FIRST)))  # stable: file order within a rank


# ---- the quick study -------------------------------------------------------------------------------------

def committed_outputs() -> set[tuple[str, int, int]]:
    """(path, size, mtime) of every file of the committed output folders and of the pages whose generated
    blocks ``make paper`` writes (README.md, docs/)."""
    from tcu_lib.study import report

    out = set()
    files = [f for folder in (paths.DATA, paths.MODELS, paths.FIGURES, paths.RESULTS) if folder.exists()
             for f in folder.rglob("*")]
    for f in [*files, *(paths.ROOT / page for page in sorted({b.page for b in report.BLOCKS.values()}))]:
        st = f.stat()
        out.add((str(f), st.st_size, st.st_mtime_ns))
    return out


@dataclass(frozen=True)
class QuickStudy:
    """The numbered notebooks run in quick mode, in order, in one study folder."""

    root: Path                 #: the study folder; the executed copies are in its build/
    failed: dict[str, str]     #: notebook name -> why it failed, or that it did not run; absent: it ran
    changed_committed: bool    #: whether the run changed a committed output or a generated page


@pytest.fixture(scope="session")
def quick_study(tmp_path_factory, worker_id) -> QuickStudy:
    """The quick study, run once per test run: the first xdist worker to ask runs it under a lock, another
    that asks waits and reuses it (both modules that use it are one group, so usually one worker asks)."""
    base = tmp_path_factory.getbasetemp()
    shared = base if worker_id == "master" else base.parent       # the run's folder, common to its workers
    root = shared / "quick-study"
    with open(shared / "quick-study.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        status = root / "status.json"
        if not status.exists():
            failed: dict[str, str] = {}
            before = committed_outputs()
            with study_folder(root):
                for nb in numbered_notebooks():
                    if failed:
                        failed[nb.name] = "not run: an earlier notebook failed"
                        continue
                    try:
                        run_notebook(nb, root / "build" / nb.name, {"quick": True})
                    except NotebookFailed as exc:
                        failed[nb.name] = str(exc)
            status.write_text(json.dumps({"failed": failed, "changed": committed_outputs() != before}))
        done = json.loads(status.read_text())
        return QuickStudy(root, done["failed"], done["changed"])
