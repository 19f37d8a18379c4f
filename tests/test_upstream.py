"""Notebook inputs are checked against the upstream step that produced them."""

import numpy as np
import pytest

from tcu_lib.data import dataset, resample
from tcu_lib.loop.references import Steps
from tcu_lib.models.linear import LinearModel
from tcu_lib.models.nnarx import NNARX
from tcu_lib.study import upstream


def collect(folder, seed):
    refs = [Steps((0.0, 60.0), (50.0, 55.0), 120.0)] * 3
    logs = dataset.collect("water", refs, dataset.experiment_seeds(seed, 3), Kp=0.4, Ki=0.002)
    dataset.save_dataset(folder, logs[:2], logs[2], metadata={"seed": seed})
    return dataset.load_dataset(folder)


@pytest.fixture
def study(tmp_path):
    data = collect(tmp_path / "data", seed=1)
    models = tmp_path / "models"
    LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-3, 1e-3]), R=0.01).save(
        models / "linear.json", data_files=data.files("train"))
    LinearModel(a=0.4, b_h=0.7, b_c=-2.0, Q=np.diag([1e-4, 1e-12]), R=0.002).save(
        models / "linear_deployed.json", data_files=data.files("train"))
    nn = NNARX(N=2, hidden=3, seed=0).fit_scaling([resample(d, 6) for d in data.train.values()])
    nn.save(models / "nnarx.json", data_files=data.files("train") + data.files("validation"))
    return data, models


def test_models_fitted_on_the_current_data_load(study):
    data, models = study
    assert upstream.load_linear(models, data).R == 0.01
    assert upstream.load_linear(models, data, deployed=True).R == 0.002  # the other file
    assert isinstance(upstream.load_nnarx(models, data), NNARX)


def test_models_of_an_older_data_set_are_refused(study, tmp_path):
    data, models = study
    newer = collect(tmp_path / "data", seed=2)  # notebook 01 ran again with another seed
    with pytest.raises(ValueError, match="fitted on other data .* re-run notebook 02_linear_model_mle"):
        upstream.load_linear(models, newer)
    with pytest.raises(ValueError, match="linear_deployed.json was fitted on other data .* notebook 02"):
        upstream.load_linear(models, newer, deployed=True)
    with pytest.raises(ValueError, match="re-run notebook 03_nnarx_training"):
        upstream.load_nnarx(models, newer)


def test_missing_model_says_which_notebook_to_run(tmp_path):
    with pytest.raises(FileNotFoundError, match="linear.json not found: run notebook 02_linear_model_mle"):
        upstream.load_linear(tmp_path)
    with pytest.raises(FileNotFoundError, match="linear_deployed.json not found: run notebook 02_linear"):
        upstream.load_linear(tmp_path, deployed=True)
    with pytest.raises(FileNotFoundError, match="run notebook 03_nnarx_training first"):
        upstream.load_nnarx(tmp_path)


def test_model_file_without_data_record_is_refused(study):
    data, models = study
    text = (models / "linear.json").read_text().replace('"data_files"', '"no_data_files"')
    (models / "linear.json").write_text(text)
    with pytest.raises(ValueError, match="linear.json: field 'data_files' is missing"):
        upstream.load_linear(models, data)


def test_manifest_entry_without_hash_is_refused(tmp_path):
    import json

    collect(tmp_path / "data", seed=1)
    manifest = tmp_path / "data" / "manifest.json"
    m = json.loads(manifest.read_text())
    del m["experiments"][0]["sha256"]
    manifest.write_text(json.dumps(m))
    with pytest.raises(ValueError, match="experiment entry 0 lacks 'file', 'sha256' or 'role'"):
        dataset.load_dataset(tmp_path / "data")
