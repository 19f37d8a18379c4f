"""Every numbered notebook: committed clean, documented parameters, and executed by papermill in quick mode.

The notebooks run in order in one temporary study folder, the quick study of ``tests/conftest.py`` (data,
models, figures, results under it, set as the pipeline sets it), so each one reads what the previous ones
wrote there, and nothing is written over the committed outputs. The last tests run notebooks as a student
would, without the pipeline: their outputs go to the scratch folder, and bad parameters stop them in their
checks cell.
"""

import json
import subprocess
import sys

import papermill as pm
import pytest
from conftest import committed_outputs
from papermill.exceptions import PapermillExecutionError

from tcu_lib import paths
from tcu_lib.pipeline import main as pipeline_main
from tcu_lib.pipeline import numbered_notebooks

NOTEBOOKS = numbered_notebooks()
IDS = [nb.stem for nb in NOTEBOOKS]


@pytest.fixture(scope="session")
def study_root(quick_study):
    return quick_study.root


def test_notebooks_exist():
    assert NOTEBOOKS, "no numbered notebooks found in notebooks/"


@pytest.mark.parametrize("nb", NOTEBOOKS, ids=IDS)
def test_notebook_is_committed_clean_and_documented(nb):
    cells = json.loads(nb.read_text())["cells"]
    code = [c for c in cells if c["cell_type"] == "code"]
    assert all(not c.get("outputs") and c.get("execution_count") is None for c in code), \
        f"{nb.name} has outputs: strip them with `make strip` (executed copies belong in build/; see README)"
    assert cells[0]["cell_type"] == "markdown" and "Section" in "".join(cells[0]["source"]), \
        f"{nb.name}: the first cell must say what it shows and which section of the paper it follows"
    assert "xercise" in "".join(cells[-1]["source"]), f"{nb.name}: the last cell must hold exercises"
    params = pm.inspect_notebook(str(nb))
    assert "quick" in params and params["quick"]["inferred_type_name"] == "bool", \
        f"{nb.name}: the parameters cell must declare `quick: bool`"
    undocumented = [k for k, v in params.items() if not v["help"]]
    assert not undocumented, f"{nb.name}: parameters without a comment: {undocumented}"


@pytest.mark.notebook
@pytest.mark.parametrize("nb", NOTEBOOKS, ids=IDS)
def test_notebook_runs_in_quick_mode(nb, quick_study):
    assert nb.name not in quick_study.failed, quick_study.failed[nb.name]


@pytest.mark.notebook
def test_the_quick_study_leaves_the_committed_outputs_as_they_are(quick_study):
    """The quick runs wrote into the temporary study folder, never over the committed outputs or the
    generated blocks of README.md and docs/."""
    assert not quick_study.changed_committed, "the quick study changed files in the committed folders"


@pytest.mark.parametrize("nb", NOTEBOOKS, ids=IDS)
@pytest.mark.slow
def test_help_notebook_lists_every_parameter(nb):
    """``papermill --help-notebook`` parses every line of the parameters cell: each annotated name appears
    with its comment (a comment papermill cannot parse drops the parameter from the help)."""
    out = subprocess.run([sys.executable, "-m", "papermill", "--help-notebook", str(nb)], capture_output=True,
                         text=True, check=True).stdout
    cells = json.loads(nb.read_text())["cells"]
    cell = next(c for c in cells if "parameters" in c["metadata"].get("tags", []))
    for line in "".join(cell["source"]).splitlines():
        name, comment = line.split(":")[0].strip(), line.split("#", 1)[1].strip()
        assert f"  {name}: " in out and comment in out, f"{nb.name}: {name} missing from --help-notebook"
    assert "Unable to parse" not in out


@pytest.mark.notebook
@pytest.mark.parametrize(("value", "match"), [
    ({"lamda": 10}, r"unknown parameter\(s\) 'lamda' \(did you mean 'lam'\?\)"),
    ({"lam": "abc"}, r"parameter lam = 'abc': expected a number"),
    ({"seed": -3}, r"parameter seed = -3: expected >= 0"),
], ids=["typo", "type", "range"])
def test_bad_parameters_stop_the_notebook_in_its_checks(value, match, tmp_path):
    """Papermill alone only warns about an unknown name and passes any value: the checks cell stops the
    notebook before it reads or writes anything."""
    nb = paths.NOTEBOOKS / "05_experiments.ipynb"
    with pytest.raises(PapermillExecutionError, match=match) as info:
        pm.execute_notebook(str(nb), str(tmp_path / "out.ipynb"), parameters={"quick": True, **value},
                            kernel_name="python3", progress_bar=False)
    # cells: 0 introduction, 1 parameters, 2 papermill's injected parameters, 3 the checks
    assert info.value.ename == "ParameterError" and info.value.cell_index == 3


def test_the_pipeline_refuses_unknown_parameters_before_running(tmp_path, capsys):
    assert pipeline_main(["--root", str(tmp_path), "-p", "lamda", "10"]) == 2
    assert "unknown parameter(s) lamda" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing ran
    # another plant variant never goes into the committed folders
    assert pipeline_main(["-p", "variant", "oil"]) == 2
    assert "the committed study is of the 'water' unit" in capsys.readouterr().err


@pytest.mark.notebook
def test_a_run_outside_the_pipeline_writes_to_the_scratch_folder(monkeypatch, study_root):
    """Notebook 05 run as by papermill or JupyterLab "Run All" with a changed parameter (no study folder set,
    inputs from the quick study): the committed outputs and the README stay as they are, the results are in
    build/work/results."""
    monkeypatch.delenv(paths.ENV_ROOT, raising=False)
    before = committed_outputs()  # with README.md and the docs pages of the generated blocks
    out = paths.SCRATCH / "results" / "table1.csv"
    out.unlink(missing_ok=True)
    nb = paths.NOTEBOOKS / "05_experiments.ipynb"
    pm.execute_notebook(str(nb), str(study_root / "build" / "05_scratch.ipynb"), kernel_name="python3",
                        progress_bar=False, parameters={"quick": True, "lam": 10.0, "n_seeds": 1,
                                                        "data_dir": str(study_root / "data"),
                                                        "models_dir": str(study_root / "models")})
    assert committed_outputs() == before
    assert out.exists()
