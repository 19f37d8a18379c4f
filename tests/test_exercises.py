"""Every exercise that changes a notebook's parameters runs, in quick mode (`make test`).

The exercises at the end of each notebook tell a student to set parameters, e.g. ``variant="oil"`` or
``lam=10``. :func:`exercise_parameters` reads every backticked ``name=value`` (or ``a=1, b=2``) of a
notebook's last cell whose names are parameters of that notebook; each such change runs the notebook in
quick mode on a copy of a quick study (so a change of notebook 01's data cannot leak into another run).
This is what would have caught the oil unit's crash in exercise 1 of notebook 01. Exercises that change
another notebook's parameters (re-run notebook 01 with another variant, then 02 ...) are covered by the
quick pipeline on another variant (`tests/test_pipeline.py`).
"""

from __future__ import annotations

import ast
import json
import re
import shutil
from pathlib import Path

import papermill as pm
import pytest

from tcu_lib.pipeline import numbered_notebooks, run_all, run_notebook, study_folder

#: A backticked assignment list in an exercise: `lam=10` or `T_low=50, T_high=60`.
ASSIGNMENT = re.compile(r"`([A-Za-z_]\w*\s*=[^`]+)`")


def exercise_parameters(nb: Path) -> list[dict]:
    """The parameter changes of a notebook's exercises (its last cell), in order, without repeats."""
    text = "".join(json.loads(nb.read_text())["cells"][-1]["source"])
    declared = pm.inspect_notebook(str(nb))
    out: list[dict] = []
    for found in ASSIGNMENT.findall(text):
        call = ast.parse(f"f({found})", mode="eval").body
        assert isinstance(call, ast.Call)
        change = {kw.arg: ast.literal_eval(kw.value) for kw in call.keywords}
        if set(change) <= set(declared) and change not in out:
            out.append(change)
    return out


CASES = [(nb, change) for nb in numbered_notebooks() for change in exercise_parameters(nb)]


def test_every_notebook_has_an_exercise_that_changes_a_parameter():
    assert {nb.name for nb, _ in CASES} == {nb.name for nb in numbered_notebooks()}


def test_the_parser_reads_keyword_lists_and_skips_other_notebooks_parameters(tmp_path):
    nb = tmp_path / "x.ipynb"
    nb.write_text(json.dumps({"cells": [
        {"cell_type": "code", "metadata": {"tags": ["parameters"]}, "outputs": [], "execution_count": None,
         "source": ["a: int = 1  # one\n", "b: str = \"x\"  # two\n"]},
        {"cell_type": "markdown", "metadata": {}, "source": [
            "1. Set `a=2, b=\"y\"`, then `a=2, b=\"y\"` again, `c=3` (another notebook's) and `print(a)`."]}],
        "metadata": {"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}},
        "nbformat": 4, "nbformat_minor": 5}))
    assert exercise_parameters(nb) == [{"a": 2, "b": "y"}]


@pytest.fixture(scope="module")
def quick_study(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("quick_study")
    run_all(numbered_notebooks(), root / "build", quick=True, root=root, echo=lambda *_: None)
    return root


IDS = [f"{nb.stem[:2]}-" + "-".join(f"{k}={v}" for k, v in c.items()) for nb, c in CASES]


@pytest.mark.notebook
@pytest.mark.parametrize(("nb", "change"), CASES, ids=IDS)
def test_exercise_runs_in_quick_mode(nb, change, quick_study, tmp_path):
    root = tmp_path / "study"
    for folder in ("data", "models"):
        shutil.copytree(quick_study / folder, root / folder)
    with study_folder(root):
        run_notebook(nb, root / "build" / nb.name, {"quick": True, **change})
