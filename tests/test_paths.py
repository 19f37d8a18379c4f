"""Where notebooks read and write (tcu_lib.paths): scratch by default, the pipeline's folder when set."""

from __future__ import annotations

from pathlib import Path

from tcu_lib import paths


def test_without_a_pipeline_outputs_go_to_the_scratch_folder(monkeypatch):
    monkeypatch.delenv(paths.ENV_ROOT, raising=False)
    assert paths.study_root() == paths.SCRATCH == paths.ROOT / "build" / "work"
    assert paths.output_dir("", "figures") == paths.SCRATCH / "figures"
    assert not paths.writes_committed()


def test_scratch_inputs_fall_back_to_the_committed_study(monkeypatch, tmp_path):
    monkeypatch.delenv(paths.ENV_ROOT, raising=False)
    monkeypatch.setattr(paths, "SCRATCH", tmp_path / "work")
    # nothing in the scratch folder yet: the committed folder
    assert paths.input_dir("", "models", "nnarx.json") == paths.ROOT / "models"
    (tmp_path / "work" / "models").mkdir(parents=True)
    assert paths.input_dir("", "models", "nnarx.json") == paths.ROOT / "models"  # the file is what counts
    (tmp_path / "work" / "models" / "nnarx.json").write_text("{}")
    assert paths.input_dir("", "models", "nnarx.json") == tmp_path / "work" / "models"


def test_a_pipeline_folder_is_used_alone(monkeypatch, tmp_path):
    monkeypatch.setenv(paths.ENV_ROOT, str(tmp_path))
    assert paths.study_root() == tmp_path
    assert paths.input_dir("", "data", "manifest.json") == tmp_path / "data"  # no fallback: errors point here
    assert paths.output_dir("", "results") == tmp_path / "results"
    monkeypatch.setenv(paths.ENV_ROOT, str(paths.ROOT))
    assert paths.writes_committed()


def test_given_folders_resolve_against_the_working_directory(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    assert paths.output_dir("mine/figs", "figures") == tmp_path / "mine" / "figs"
    assert paths.input_dir("../other", "data") == tmp_path.parent / "other"
    assert paths.resolve("x") == tmp_path / "x"
    # records stored in the study's files stay relative to the repository
    assert paths.repo_path("data/train_01.csv") == paths.ROOT / "data" / "train_01.csv"
    assert paths.repo_path(Path("/abs/f.csv")) == Path("/abs/f.csv")
