"""The pipeline end to end on another unit: `python -m tcu_lib.pipeline --quick --root DIR -p variant ...`.

Notebook 01 collects the data on the long-circuit unit and writes the variant into the manifest; every later
notebook takes the unit from there, so notebook 05's closed loops run on the long circuit too (its printed
plant name, the results table's variant column and the provenance record say so), and nothing is written
over the committed study.
"""

from __future__ import annotations

import json

import pandas as pd
import pytest

from tcu_lib import paths
from tcu_lib.control.estimators import detectable
from tcu_lib.models.linear import LinearModel
from tcu_lib.pipeline import main, parse_value
from tcu_lib.study import experiments as ex


def test_parse_value_reads_like_papermill():
    assert [parse_value(v) for v in ("True", "False", "None", "3", "-3", "0.5", "1e-3", "oil", "3a")] == [
        True, False, None, 3, -3, 0.5, 1e-3, "oil", "3a"]


# Each quick pipeline in a class of its own: `make test` (`--dist loadscope`) runs them side by side.
@pytest.mark.notebook
class TestQuickPipelineOnTheLongCircuit:
    def test_it(self, tmp_path):
        quick_pipeline_on_the_long_circuit(tmp_path)


def quick_pipeline_on_the_long_circuit(tmp_path):
    folders = (paths.DATA, paths.MODELS, paths.RESULTS)
    committed = {p: p.stat().st_mtime_ns for d in folders for p in d.iterdir()}
    assert main(["--quick", "--root", str(tmp_path), "-p", "variant", "long_circuit"]) == 0
    manifest = json.loads((tmp_path / "data" / "manifest.json").read_text())
    assert manifest["variant"] == "long_circuit" and manifest["overrides"] == {}
    table = pd.read_csv(tmp_path / "results" / "table1.csv")
    assert (table.variant == "long_circuit").all()
    assert list(table.controller) == list(ex.ALL_CONTROLLERS)  # the heat-loss model: both offset-free rows
    record = json.loads((tmp_path / "results" / "table1_provenance.json").read_text())
    assert record["variant"] == "long_circuit"
    assert record["data"]["experiments"] == {e["file"]: e["sha256"] for e in manifest["experiments"]}
    assert set(record["models"]) == {"linear.json", "linear_deployed.json", "nnarx.json"}
    nb05 = json.loads((tmp_path / "build" / "05_experiments.ipynb").read_text())
    printed = "".join("".join(o.get("text", "")) for c in nb05["cells"] for o in c.get("outputs", []))
    assert "plant long_circuit;" in printed  # notebook 05's closed loops ran on the long-circuit unit
    assert (pd.read_csv(tmp_path / "results" / "faults.csv").variant == "long_circuit").all()
    assert {p: p.stat().st_mtime_ns for p in committed} == committed  # the committed study is untouched


@pytest.mark.notebook
class TestQuickPipelineOnTheHeaterOnlyUnit:
    def test_it(self, tmp_path):
        quick_pipeline_on_the_heater_only_unit(tmp_path)


def quick_pipeline_on_the_heater_only_unit(tmp_path):
    """The whole study on a unit without cooling valve: the PI of notebook 01 never asks for cooling, so
    u_cool is zero in the data; notebook 02 holds b_c = 0, the NNARX records u_cool as absent, and no
    controller of notebook 05 cools (every run of its table, through the fault study of notebook 06)."""
    assert main(["--quick", "--root", str(tmp_path), "-p", "variant", "heater_only"]) == 0
    for f in (tmp_path / "data").glob("*.csv"):
        assert (pd.read_csv(f).u_cool == 0).all(), f.name
    linear = json.loads((tmp_path / "models" / "linear.json").read_text())
    assert linear["b_c"] == 0.0 and linear["absent_inputs"] == ["u_cool"]
    nn = json.loads((tmp_path / "models" / "nnarx.json").read_text())
    assert nn["scaling"]["absent_inputs"] == ["u_cool"]
    table = pd.read_csv(tmp_path / "results" / "table1.csv")
    assert (table.variant == "heater_only").all()
    deployed = LinearModel.load(tmp_path / "models" / "linear_deployed.json")
    expected = [c for c in ex.ALL_CONTROLLERS if c != ex.LINEAR_ALS_OF or detectable(deployed)]
    assert list(table.controller) == expected  # the linear offset-free row needs a detectable disturbance
    faults = pd.read_csv(tmp_path / "results" / "faults.csv")
    assert faults.completed.all()
    nb05 = json.loads((tmp_path / "build" / "05_experiments.ipynb").read_text())
    printed = "".join("".join(o.get("text", "")) for c in nb05["cells"] for o in c.get("outputs", []))
    assert "plant heater_only;" in printed
