"""The NNARX training's settings (tcu_lib.models.nnarx.TrainSettings): what the model file records.

Checks: the record of notebook 03's settings is the committed models/nnarx.json's (a recorded reference);
``train(settings=...)`` and the keyword form write the same model file, byte for byte (two routes); every
invalid field is refused with an error that names it.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from synthetic import nnarx_test_system

from tcu_lib import paths
from tcu_lib.models import nnarx
from tcu_lib.models.nnarx import TrainSettings

#: What train() adds to the record: what the run read and drew, and torch's version (the file adds the
#: summary).
RUN_KEYS = {"train_data_sha256", "val_data_sha256", "train_windows", "val_windows", "torch"}
SMALL = {"n_train": 12, "n_val": 6, "seq_len": 40, "max_epochs": 3}


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(1)
    return [nnarx_test_system(300, rng), nnarx_test_system(300, rng)], nnarx_test_system(300, rng)


def test_the_record_of_notebook_03s_settings_is_the_committed_model_files():
    """Notebook 03 trains with the defaults and input bounds (0, 1); N = 8, so the washout in effect is 8."""
    committed = json.loads((paths.MODELS / "nnarx.json").read_text())["training"]
    record = TrainSettings(input_bounds=(0.0, 1.0)).record(washout=8)
    assert set(record) == set(committed) - RUN_KEYS - {"summary"}
    assert record == {k: committed[k] for k in record}
    # the fields are the record's, the input bounds recorded in "scaling"
    fields = {f.name for f in dataclasses.fields(TrainSettings)}
    assert fields - {"input_bounds"} == set(record) - {"scaling"}


def test_the_record_converts_as_the_model_file_needs():
    s = TrainSettings(n_train=np.int64(10), lr=1, tol=np.float64(1e-3), seed=np.int64(4),
                      stability_regularizer=True)
    rec = s.record(washout=9)
    assert type(rec["n_train"]) is int and type(rec["lr"]) is float and rec["lr"] == 1.0
    assert type(rec["seed"]) is int and type(rec["tol"]) is float and rec["washout"] == 9
    assert rec["stability_regularizer"] == {} and rec["scaling"] == "minmax on the training experiments"
    assert json.loads(json.dumps(rec)) == rec  # JSON-ready
    assert s.n_train.__class__ is np.int64 and s.lr == 1  # the fields keep the values given
    assert TrainSettings().regularizer is None
    assert TrainSettings(stability_regularizer={"omega_plus": 1.0}).regularizer == {"omega_plus": 1.0}


def test_settings_are_frozen_and_keep_a_copy_of_the_regulariser():
    reg = {"omega_plus": 1.0}
    s = TrainSettings(stability_regularizer=reg)
    reg["omega_plus"] = 5.0
    assert s.stability_regularizer == {"omega_plus": 1.0}
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.lr = 1.0  # type: ignore[misc]
    rec = s.record(8)
    rec["stability_regularizer"]["omega_plus"] = 9.0  # a record is a copy too
    assert s.regularizer == {"omega_plus": 1.0}


def test_settings_and_keywords_write_the_same_model_file(data, tmp_path):
    train, val = data
    options = dict(SMALL, loss_mode="one_step", washout=10, lr=1e-2, optimizer="rmsprop", grad_clip=0.5,
                   seed=5, input_bounds=(0.0, 1.0))
    a = nnarx.train(None, train, val, progress=False, **options)
    b = nnarx.train(None, train, val, progress=False, settings=TrainSettings(**options))
    assert a.history == b.history and a.settings == b.settings and a.best_epoch == b.best_epoch
    pa, pb = a.save(tmp_path / "a.json"), b.save(tmp_path / "b.json")
    assert pa.read_bytes() == pb.read_bytes()
    # the result's record: the settings' record with the washout in effect, then the run's entries
    rec = TrainSettings(**options).record(10)
    assert list(a.settings)[:len(rec)] == list(rec) and set(list(a.settings)[len(rec):]) == RUN_KEYS
    assert {k: a.settings[k] for k in rec} == rec
    # the default washout is N, resolved against the model
    c = nnarx.train({"N": 4, "hidden": 3}, train, val, progress=False, settings=TrainSettings(**SMALL))
    assert c.settings["washout"] == 4


def test_settings_and_keywords_together_are_refused(data):
    train, val = data
    with pytest.raises(ValueError, match=r"train: give the settings either as settings= or as keywords, not "
                                         r"both \(got settings and \['lr', 'seed'\]\)"):
        nnarx.train(None, train, val, settings=TrainSettings(), seed=1, lr=0.1, progress=False)
    with pytest.raises(ValueError, match="train: settings must be a TrainSettings, got dict"):
        nnarx.train(None, train, val, settings={"seed": 1}, progress=False)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="unexpected keyword argument 'epochs'"):
        nnarx.train(None, train, val, epochs=3, progress=False)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"loss_mode": "teacher"}, r"train: loss_mode must be one of \('free_run', 'one_step'\), got 'teacher'"),
    ({"optimizer": "sgd"}, r"train: optimizer must be 'adam' or 'rmsprop', got 'sgd'"),
    ({"n_train": 0}, r"train: n_train must be an integer >= 1, got 0"),
    ({"n_val": True}, r"train: n_val must be an integer >= 1, got True"),
    ({"max_epochs": 1.5}, r"train: max_epochs must be an integer >= 1, got 1\.5"),
    ({"threads": 0}, r"train: threads must be an integer >= 1, got 0"),
    ({"seed": -1}, r"train: seed must be an integer >= 0, got -1"),
    ({"seq_len": 40.0}, r"train: seq_len must be an integer >= N \+ 2, got 40\.0"),
    ({"washout": 2.5}, r"train: washout must be None or an integer in \[N, seq_len-2\], got 2\.5"),
    ({"lr": float("nan")}, r"train: lr must be a finite number > 0, got nan"),
    ({"tol": 0.0}, r"train: tol must be a finite number > 0, got 0\.0"),
    ({"grad_clip": -1.0}, r"train: grad_clip must be None or > 0, got -1\.0"),
    ({"stability_regularizer": "yes"}, r"train: stability_regularizer must be a bool or a dict, got 'yes'"),
    ({"stability_regularizer": np.bool_(True)}, r"train: stability_regularizer must be a bool or a dict"),
])
def test_every_invalid_field_is_refused_naming_it(data, kwargs, match):
    with pytest.raises(ValueError, match=match):
        TrainSettings(**kwargs)
    train, val = data
    with pytest.raises(ValueError, match=match):  # the keyword form validates in the same place
        nnarx.train(None, train, val, progress=False, **kwargs)


def test_the_model_dependent_checks_stay_in_train(data):
    train, val = data
    with pytest.raises(ValueError, match=r"train: seq_len must be an integer >= N \+ 2 = 10, got 9"):
        nnarx.train(None, train, val, progress=False, settings=TrainSettings(seq_len=9))
    with pytest.raises(ValueError, match=r"washout must be an integer in \[N=8, seq_len-2=38\]"):
        nnarx.train(None, train, val, progress=False, settings=TrainSettings(seq_len=40, washout=3))
