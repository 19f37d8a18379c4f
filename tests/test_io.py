"""Atomic writes: complete files or none, usual permissions, byte-stable JSON."""

import os
import stat

import pandas as pd
import pytest

from tcu_lib import io


def test_atomic_write_leaves_no_partial_file_on_error(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError, match="boom"):
        with io.atomic_write(target) as f:
            f.write("half of the new content")
            raise RuntimeError("boom")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]  # no temporary file left


def test_written_files_get_the_usual_permissions(tmp_path):
    path = io.write_text(tmp_path / "a.txt", "x")
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask


def test_json_and_csv_are_byte_stable(tmp_path):
    a = io.write_json(tmp_path / "a.json", {"b": 1.5, "a": [1, 2]})
    b = io.write_json(tmp_path / "b.json", {"a": [1, 2], "b": 1.5})
    assert a.read_bytes() == b.read_bytes()
    with pytest.raises(ValueError, match="Out of range float values are not JSON compliant"):
        io.write_json(tmp_path / "c.json", {"x": float("nan")})
    df = pd.DataFrame({"x": [0.1, 2.0 / 3.0]})
    c1 = io.write_csv(tmp_path / "c1.csv", df).read_bytes()
    c2 = io.write_csv(tmp_path / "c2.csv", df.copy()).read_bytes()
    assert c1 == c2 == b"x\n0.1\n0.6666666667\n"  # %.10g, no index, \n line ends
    assert io.sha256_file(tmp_path / "c1.csv") == io.sha256_file(tmp_path / "c2.csv")


def test_bad_mode():
    with pytest.raises(ValueError, match="mode must be 'w' or 'wb'"):
        with io.atomic_write("/tmp/x", mode="a"):
            pass


def test_file_records_are_the_provenance_of_a_model(tmp_path):
    """file_records: SHA-256 of each file; check_file_records verifies them and names the changed file."""
    a = io.write_text(tmp_path / "a.csv", "t,T_feed\n0,40\n")
    records = io.file_records([a], "test")
    assert records == [{"path": a.resolve().as_posix(), "sha256": io.sha256_file(a)}]
    assert io.check_file_records(records, "model.json: ", verify=True) == records
    io.write_text(a, "t,T_feed\n0,41\n")
    with pytest.raises(ValueError, match=r"model\.json: field 'data_files': .*a\.csv changed since the model "
                                         r"was made \(SHA-256 mismatch\)"):
        io.check_file_records(records, "model.json: ", verify=True)
    with pytest.raises(ValueError, match=r"test: data file '.*missing\.csv' does not exist"):
        io.file_records([tmp_path / "missing.csv"], "test")
    with pytest.raises(ValueError, match=r"field 'data_files': expected a list of \{'path', 'sha256'\}"):
        io.check_file_records([{"path": "x"}], "model.json: ")


def test_file_records_of_repository_files_are_relative_to_the_root():
    from tcu_lib import paths

    rec = io.file_records([paths.ROOT / "README.md"], "test")[0]
    assert rec["path"] == "README.md"
