"""Models per condition: the identification of notebooks 01-03, through the same library functions."""

import ast
import json

import papermill as pm
import pytest

from tcu_lib import paths
from tcu_lib.models.linear import LinearModel
from tcu_lib.models.nnarx import NNARX
from tcu_lib.study import identify
from tcu_lib.study.config import model_hash

#: SETTINGS name -> (notebook, parameter) where the notebooks declare the same default.
NB1, NB3 = "01_data_collection_pi", "03_nnarx_training"
SOURCES = {"n_train": (NB1, "n_train"), "n_train_seq": (NB3, "n_train"),
           **{k: (NB1, k) for k in ("train_duration_s", "val_duration_s", "T_low", "T_high", "hold_min_s",
                                    "hold_max_s", "Kp", "Ki")},
           **{k: ("02_linear_model_mle", k) for k in ("burn_in", "settle_s", "deployed_structure")},
           **{k: (NB3, k) for k in ("N", "hidden", "loss_mode", "max_epochs", "tol", "lr",
                                                     "n_val", "seq_len", "model_period_s")}}


def test_the_settings_are_the_notebooks_defaults():
    assert set(SOURCES) == set(identify.SETTINGS)
    declared = {nb: pm.inspect_notebook(str(paths.NOTEBOOKS / f"{nb}.ipynb")) for nb, _ in SOURCES.values()}
    for name, (nb, param) in SOURCES.items():
        assert ast.literal_eval(declared[nb][param]["default"]) == identify.SETTINGS[name], (name, nb)
    assert identify.Condition().data_seed == ast.literal_eval(declared[NB1]["seed"]["default"])


@pytest.mark.slow
def test_the_study_unit_collects_the_committed_data_set(tmp_path):
    """Condition() is notebook 01 with its defaults: the same experiment files, byte for byte."""
    data = identify.collect_data(identify.Condition(), tmp_path / "data")
    committed = json.loads((paths.DATA / "manifest.json").read_text())
    shas = [e["sha256"] for e in data.manifest["experiments"]]
    assert shas == [e["sha256"] for e in committed["experiments"]]


@pytest.mark.slow
def test_a_quick_condition_identifies_three_models_the_same_way_twice():
    c = identify.Condition(variant="oil", nnarx_seed=1, quick=True)
    a, b = identify.identify(c), identify.identify(c)
    assert a == b  # seeded: the same bytes
    assert isinstance(_load(a["linear"], LinearModel), LinearModel)
    nn = _load(a["nnarx"], NNARX)
    assert json.loads(a["nnarx"])["seed"] == 1 and nn.N == 8
    lin, dep = json.loads(a["linear"]), json.loads(a["deployed"])
    assert lin["data_files"] == dep["data_files"] and model_hash(a["linear"]) != model_hash(a["deployed"])


def _load(text, cls):
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "m.json"
        p.write_text(text)
        return cls.load(p)


def test_conditions_are_validated_and_keyed():
    assert identify.Condition(overrides=(("sigma_y", 0.15), ("quant", 0.1))).key() == identify.Condition(
        overrides=(("quant", 0.1), ("sigma_y", 0.15))).key()
    assert identify.Condition(quick=True).key() != identify.Condition().key()  # other settings
    with pytest.raises(ValueError, match=r"Condition: unknown variant 'steam'"):
        identify.Condition(variant="steam")
    with pytest.raises(ValueError, match=r"override\(s\) \['sigma'\]"):
        identify.Condition(overrides=(("sigma", 1.0),))
