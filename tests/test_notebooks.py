"""Every numbered notebook: committed clean, documented parameters, and executed by papermill in quick mode.

`make test` distributes tests by file (`--dist loadfile`), so these run in order on one worker.

The notebooks run in order in one temporary study folder (data, models, figures, results under it), so each
one reads what the previous ones wrote there, and nothing is written over the committed outputs.
"""

import json

import papermill as pm
import pytest

from tcu_lib import paths
from tcu_lib.pipeline import FOLDER_PARAMETERS, numbered_notebooks, run_notebook

NOTEBOOKS = numbered_notebooks()
IDS = [nb.stem for nb in NOTEBOOKS]


@pytest.fixture(scope="session")
def study_root(tmp_path_factory):
    return tmp_path_factory.mktemp("study")


def test_notebooks_exist():
    assert NOTEBOOKS, "no numbered notebooks found in notebooks/"


@pytest.mark.parametrize("nb", NOTEBOOKS, ids=IDS)
def test_notebook_is_committed_clean_and_documented(nb):
    cells = json.loads(nb.read_text())["cells"]
    code = [c for c in cells if c["cell_type"] == "code"]
    assert all(not c.get("outputs") and c.get("execution_count") is None for c in code), \
        f"{nb.name} has outputs: strip them (executed copies belong in build/)"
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
def test_notebook_runs_in_quick_mode(nb, study_root):
    params = {"quick": True}
    params.update({name: str(study_root / name.removesuffix("_dir")) for name in FOLDER_PARAMETERS})
    before = committed_outputs()
    run_notebook(nb, study_root / "build" / nb.name, params)
    # the quick run wrote into the temporary study folder, never over the committed outputs
    assert committed_outputs() == before, f"{nb.name} in quick mode changed files in the committed folders"


def committed_outputs():
    """(path, size, mtime) of every file in the committed output folders."""
    out = set()
    for folder in (paths.DATA, paths.MODELS, paths.FIGURES, paths.RESULTS):
        for f in folder.rglob("*") if folder.exists() else ():
            st = f.stat()
            out.add((str(f), st.st_size, st.st_mtime_ns))
    return out
