"""Tests of the log schema, validation, byte-stable saving and 6 s resampling (tcu_lib.data)."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest

import tcu_lib.data.schema as schema_module
from tcu_lib.data import REQUIRED, SCHEMA, load_log, resample, save_log, schema_table, validate_log
from tcu_lib.io import sha256_file
from tcu_lib.loop.modulation import delta_modulate
from tcu_lib.paths import ROOT

HEADER = "t,r,T_feed,T_return,u_heat,u_cool,ud_heat,ud_cool,event"
GOOD_ROWS = [
    "0,40,38.5,37.0,0.5,0,1,0,",
    "1,40,38.9,37.2,0.25,0,0,0,pi:saturated",
    "2,40,39.1,37.5,0,0.125,0,1,",
    "3,40,39.6,37.9,1,0,1,0,",
    "4,40,40.2,38.4,0,0,0,0,",
    "5,40,40.1,38.9,0,0.75,0,1,",
]


def write(tmp_path, lines, name="log.csv"):
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return p


def with_cell(row: int, column: str, value: str) -> list[str]:
    """The good log with the cell (1-based data row, column) replaced by ``value``."""
    cols = HEADER.split(",")
    rows = [r.split(",") for r in GOOD_ROWS]
    rows[row - 1][cols.index(column)] = value
    return [HEADER] + [",".join(r) for r in rows]


def expect(path, *parts):
    """Regex matching a message that names the file and then each part, in order."""
    return re.escape(str(path)) + ".*" + ".*".join(re.escape(p) for p in parts)


def make_log(n: int, seed: int = 0) -> pd.DataFrame:
    """A valid 1 s log with awkward floats (full-precision random values) and extra columns."""
    rng = np.random.default_rng(seed)
    df = pd.DataFrame(
        {
            "t": np.arange(n, dtype=np.float64) + 100.0,
            "r": np.full(n, 55.0),
            "T_feed": 50.0 + rng.normal(0.0, 3.0, n),
            "T_return": 48.0 + rng.normal(0.0, 3.0, n),
            "u_heat": rng.uniform(0.0, 1.0, n),
            "u_cool": np.zeros(n),
            "ud_heat": rng.integers(0, 2, n).astype(np.int64),
            "ud_cool": np.zeros(n, dtype=np.int64),
            "event": rng.choice(["", "pi:saturated", 'a, "quoted" event'], n),
        }
    )
    df["u_cool"] = np.where(df["u_heat"] < 0.3, 1.0 - df["u_heat"], 0.0)
    df.loc[0, "u_heat"] = 1.0 / 3.0
    df.loc[1, "T_feed"] = 0.1 + 0.2 + 50.0  # 50.300000000000004: needs 17 digits
    df["T_cw"] = 15.0 + rng.normal(0.0, 1.0, n)  # extra column (a simulator truth)
    df["q_cw"] = rng.uniform(0.0, 1e-4, n)
    df.loc[2, "q_cw"] = np.nan  # extra columns may hold NaN ("not recorded at this step")
    df["event"] = df["event"].astype(str)
    return df


# ------------------------------------------------------------------------------------------ schema


def test_schema_required_columns_and_docstring():
    assert REQUIRED == ("t", "T_feed", "u_heat", "u_cool")
    doc = schema_module.__doc__
    for c in SCHEMA:
        # every schema column appears in the module docstring's table with its unit
        line = next(ln for ln in doc.splitlines() if ln.startswith(c.name + " "))
        assert c.unit.replace("-", "\\-") in line
        assert ("yes" if c.required else "no") in line
    table = schema_table()
    assert table.count("\n") == len(SCHEMA) + 2
    assert "| `T_feed` | degC | yes |" in table


# ------------------------------------------------------------------------------------------ load_log errors


def test_good_log_loads(tmp_path):
    df = load_log(write(tmp_path, [HEADER] + GOOD_ROWS))
    assert list(df.columns) == HEADER.split(",")
    assert df["t"].dtype == np.float64 and df["ud_heat"].dtype == np.int64
    assert df["event"].tolist() == ["", "pi:saturated", "", "", "", ""]
    assert df["u_cool"].tolist() == [0, 0, 0.125, 0, 0, 0.75]


def test_missing_file(tmp_path):
    p = tmp_path / "nope.csv"
    with pytest.raises(ValueError, match=expect(p, "does not exist", "expected a CSV file", "t, T_feed")):
        load_log(p)
    with pytest.raises(ValueError, match=expect(tmp_path, "is a folder")):
        load_log(tmp_path)


def test_relative_path_is_relative_to_repository_root():
    with pytest.raises(ValueError, match=expect(ROOT / "data" / "no_such_log.csv", "does not exist")):
        load_log("data/no_such_log.csv")


def test_unparsable_row(tmp_path):
    lines = [HEADER] + GOOD_ROWS
    lines[3] += ",extra"  # data row 3 has one field too many
    p = write(tmp_path, lines)
    with pytest.raises(ValueError, match=expect(p, "data row 3 (file line 4), all columns", "10 fields",
                                                "expected 9 fields")):
        load_log(p)


def test_same_extra_field_on_every_row_is_not_silently_relabelled(tmp_path):
    # pandas.read_csv would take the first column as an index here and shift every label by one
    p = write(tmp_path, [HEADER] + [r + ",9" for r in GOOD_ROWS])
    with pytest.raises(ValueError, match=expect(p, "data row 1 (file line 2)", "expected 9 fields")):
        load_log(p)


def test_not_utf8(tmp_path):
    p = tmp_path / "log.csv"
    p.write_bytes(b"t,T_feed,u_heat,u_cool\n0,\xff\xfe,0,0\n")
    with pytest.raises(ValueError, match=expect(p, "not UTF-8 text")):
        load_log(p)


def test_empty_file_and_header_only(tmp_path):
    p = write(tmp_path, [""], "empty.csv")
    with pytest.raises(ValueError, match=expect(p, "the file is empty or starts with a blank line")):
        load_log(p)
    p = write(tmp_path, [HEADER], "header.csv")
    with pytest.raises(ValueError, match=expect(p, "column 't': no data rows")):
        load_log(p)


def test_blank_line_inside_data(tmp_path):
    p = write(tmp_path, [HEADER] + GOOD_ROWS[:2] + [""] + GOOD_ROWS[2:])
    with pytest.raises(ValueError, match=expect(p, "blank file line 4 before data row 3")):
        load_log(p)
    # trailing blank lines are harmless
    assert len(load_log(write(tmp_path, [HEADER] + GOOD_ROWS + ["", ""], "trail.csv"))) == 6


def test_missing_column(tmp_path):
    lines = [",".join(c for c in ln.split(",")[:5]) + "," + ln.split(",")[6] for ln in [HEADER] + GOOD_ROWS]
    p = write(tmp_path, lines)  # u_cool dropped
    with pytest.raises(ValueError, match=expect(p, "column 'u_cool' is missing from the header row",
                                                "expected the required columns")):
        load_log(p)


def test_missing_column_hints(tmp_path):
    p = write(tmp_path, [HEADER.replace("T_feed", "T_Feed")] + GOOD_ROWS, "case.csv")
    with pytest.raises(ValueError, match=expect(p, "column 'T_feed' is missing", "did you mean 'T_Feed'")):
        load_log(p)
    p = write(tmp_path, [ln.replace(",", ";") for ln in [HEADER] + GOOD_ROWS], "semi.csv")
    with pytest.raises(ValueError, match=expect(p, "column 't' is missing", "';'- or tab-separated")):
        load_log(p)


def test_duplicate_column(tmp_path):
    p = write(tmp_path, [HEADER + ",T_feed"] + [r + ",1" for r in GOOD_ROWS])
    with pytest.raises(ValueError, match=expect(p, "column 'T_feed' appears twice in the header row")):
        load_log(p)


def test_non_uniform_time(tmp_path):
    p = write(tmp_path, with_cell(4, "t", "4"))  # 0, 1, 2, 4, 4, 5: a missing sample before row 4
    with pytest.raises(ValueError, match=expect(p, "column 't', data row 4", "step of 2 s", "(2 s -> 4 s)",
                                                "expected uniform steps of 1 s",
                                                "a missing or repeated sample")):
        load_log(p)


def test_decreasing_time(tmp_path):
    p = write(tmp_path, with_cell(4, "t", "1"))
    with pytest.raises(ValueError, match=expect(p, "column 't', data row 4", "time stamp 1 s is not after",
                                                "(2 s at data row 3)", "expected strictly increasing")):
        load_log(p)
    p = write(tmp_path, with_cell(2, "t", "0"), "dup.csv")  # repeated time stamp
    with pytest.raises(ValueError, match=expect(p, "column 't', data row 2", "is not after")):
        load_log(p)


def test_period_argument(tmp_path):
    lines = [HEADER] + [",".join([str(2 * i)] + r.split(",")[1:]) for i, r in enumerate(GOOD_ROWS)]
    p = write(tmp_path, lines)
    with pytest.raises(ValueError, match=expect(p, "column 't', data row 2", "step of 2 s")):
        load_log(p)
    assert load_log(p, period_s=2.0)["t"].tolist() == [0, 2, 4, 6, 8, 10]


@pytest.mark.parametrize(
    ("row", "column", "cell", "what"),
    [
        (5, "T_feed", "nan", "non-finite value 'nan'"),
        (3, "T_feed", "", "empty cell"),
        (2, "u_heat", "inf", "non-finite value 'inf'"),
        (6, "T_return", "warm", "'warm' is not a number"),
        (4, "r", "NaN", "non-finite value 'NaN'"),
    ],
)
def test_nonfinite_cell(tmp_path, row, column, cell, what):
    p = write(tmp_path, with_cell(row, column, cell))
    with pytest.raises(ValueError, match=expect(p, f"column {column!r}, data row {row} (t = {row - 1} s)",
                                                what, "expected a finite number")):
        load_log(p)


def test_nonfinite_time_stamp(tmp_path):
    p = write(tmp_path, with_cell(3, "t", "nan"))
    with pytest.raises(ValueError, match=expect(p, "column 't', data row 3:", "expected a finite number")):
        load_log(p)


def test_extra_columns_kept_and_checked(tmp_path):
    lines = [HEADER + ",T_cw,note"] + [r + f",{15 + i},x{i}" for i, r in enumerate(GOOD_ROWS)]
    lines[3] = GOOD_ROWS[2] + ",,x2"  # empty cell in a numeric extra column: NaN, allowed
    df = load_log(write(tmp_path, lines))
    assert df["T_cw"].isna().tolist() == [False, False, True, False, False, False]
    assert df["note"].tolist() == [f"x{i}" for i in range(6)]
    lines[5] = GOOD_ROWS[4] + ",inf,x4"
    p = write(tmp_path, lines, "inf.csv")
    with pytest.raises(ValueError, match=expect(p, "column 'T_cw', data row 5 (t = 4 s)", "'inf'")):
        load_log(p)


def test_non_binary_digital(tmp_path):
    p = write(tmp_path, with_cell(3, "ud_heat", "0.5"))
    with pytest.raises(ValueError, match=expect(p, "column 'ud_heat', data row 3 (t = 2 s)", "value 0.5",
                                                "exactly 0 or 1")):
        load_log(p)


def test_temperature_in_kelvin(tmp_path):
    lines = [HEADER] + GOOD_ROWS
    df = pd.read_csv(write(tmp_path, lines, "c.csv"), keep_default_na=False)
    # 311.65 .. 313.35 K: inside -30..400 degC, so a range up to 400 would miss it
    df["T_feed"] = df["T_feed"] + 273.15
    p = tmp_path / "kelvin.csv"
    df.to_csv(p, index=False)
    msg = expect(p, "column 'T_feed', data row 1 (t = 0 s)", "temperature 311.65", "[-30, 200] degC",
                 "Kelvin? T - 273.15 gives 38.5..40.2 degC")
    with pytest.raises(ValueError, match=msg):
        load_log(p)


def test_temperature_in_fahrenheit(tmp_path):
    df = pd.read_csv(write(tmp_path, [HEADER] + GOOD_ROWS, "c.csv"), keep_default_na=False)
    df["T_return"] = (df["T_return"] + 80.0) * 1.8 + 32.0  # 117..118.9 degC as 242.6..246 degF
    p = tmp_path / "fahrenheit.csv"
    df.to_csv(p, index=False)
    with pytest.raises(ValueError, match=expect(p, "column 'T_return', data row 1 (t = 0 s)", "Fahrenheit?")):
        load_log(p)


def test_temperature_range_argument(tmp_path):
    # a hot-oil unit at 250 degC needs the wider range, which the caller passes explicitly
    p = write(tmp_path, with_cell(2, "T_feed", "250"))
    with pytest.raises(ValueError, match=expect(p, "column 'T_feed', data row 2 (t = 1 s)", "temperature 250",
                                                "sensor fault?", "pass a wider temperature_range")):
        load_log(p)
    assert load_log(p, temperature_range=(-30, 400))["T_feed"][1] == 250.0


def test_inputs_in_percent(tmp_path):
    df = pd.read_csv(write(tmp_path, [HEADER] + GOOD_ROWS, "c.csv"), keep_default_na=False)
    df["u_heat"] *= 100.0
    p = tmp_path / "percent.csv"
    df.to_csv(p, index=False)
    with pytest.raises(ValueError, match=expect(p, "column 'u_heat', data row 1 (t = 0 s)", "value 50",
                                                "in [0, 1]", "looks like percent (max 100)")):
        load_log(p)


def test_negative_input(tmp_path):
    p = write(tmp_path, with_cell(6, "u_cool", "-0.2"))
    with pytest.raises(ValueError, match=expect(p, "column 'u_cool', data row 6 (t = 5 s)", "value -0.2")):
        load_log(p)


def test_first_problem_is_reported(tmp_path):
    lines = with_cell(5, "u_heat", "50")
    lines[2] = lines[2].replace("38.9", "nan")  # T_feed at data row 2 comes first in schema order
    p = write(tmp_path, lines)
    with pytest.raises(ValueError, match=expect(p, "column 'T_feed', data row 2")):
        load_log(p)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"period_s": 0.0}, "period_s must be a finite period > 0"),
        ({"temperature_range": (50.0, 20.0)}, "temperature_range must be finite"),
        ({"temperature_range": (-300.0, 20.0)}, "temperature_range must be finite"),
    ],
)
def test_validate_log_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        validate_log(make_log(5), **kwargs)


def test_validate_in_memory_frame():
    df = make_log(8)
    df.loc[3, "u_heat"] = 7.0
    with pytest.raises(ValueError, match=r"<DataFrame>: column 'u_heat', data row 4 \(t = 103 s\)"):
        validate_log(df)


# ------------------------------------------------------------------------------------------ save_log


def test_round_trip_exact_and_bytes_stable(tmp_path):
    df = make_log(300, seed=1)
    p1 = save_log(df, tmp_path / "a" / "log.csv")
    back = load_log(p1)
    expected = df[[c.name for c in SCHEMA] + ["T_cw", "q_cw"]]  # schema order, then extras sorted
    pd.testing.assert_frame_equal(back, expected, check_exact=True)
    # the same frame, and the frame read back, give the same bytes; so does a column permutation
    p2 = save_log(back, tmp_path / "b.csv")
    p3 = save_log(df[df.columns[::-1]], tmp_path / "c.csv")
    assert sha256_file(p1) == sha256_file(p2) == sha256_file(p3)
    assert p1.read_bytes().startswith(b"t,r,T_feed,T_return,u_heat,u_cool,ud_heat,ud_cool,event,T_cw,q_cw\n")
    assert sorted(x.name for x in (tmp_path / "a").iterdir()) == ["log.csv"]  # no temporary file left


def test_save_rejects_invalid_log_and_writes_nothing(tmp_path):
    df = make_log(10)
    df.loc[4, "t"] = 200.0
    p = tmp_path / "bad.csv"
    with pytest.raises(ValueError, match=expect(f"save_log({p})", "column 't', data row 5")):
        save_log(df, p)
    assert not p.exists()


# ------------------------------------------------------------------------------------------ resample


def small_log() -> pd.DataFrame:
    return pd.DataFrame(
        {
            "t": [10.0, 11, 12, 13, 14, 15, 16],
            "r": [50.0, 50, 50, 60, 60, 60, 60],
            "T_feed": [40.0, 41, 42, 43, 44, 45, 46],
            "T_return": [39.0, 39.5, 40, 40.5, 41, 41.5, 42],
            "u_heat": [0.0, 0.5, 1.0, 0.25, 0.25, 0.25, 0.9],
            "u_cool": [0.0, 0.0, 0.0, 0.0, 0.0, 0.75, 0.0],
            "ud_heat": [1, 0, 1, 0, 0, 1, 1],
            "ud_cool": [0, 0, 0, 0, 0, 1, 0],
            "T_cw": [15.0, 15.1, 15.2, 15.3, 15.4, 15.5, 15.6],
            "event": ["", "a", "b; a", "", "", "", "c"],
        }
    )


def test_resample_hand_computed():
    """Windows of 3 s on 7 rows: [10, 13) and [13, 16); the incomplete window [16, 19) is dropped."""
    out = resample(small_log(), period_s=3)
    assert list(out.columns) == list(small_log().columns)
    assert out["t"].tolist() == [10.0, 13.0]
    assert out["T_feed"].tolist() == [40.0, 43.0]  # value at t_k
    assert out["T_return"].tolist() == [39.0, 40.5]
    assert out["r"].tolist() == [50.0, 60.0]
    assert out["T_cw"].tolist() == [15.0, 15.3]  # other numeric column: value at t_k
    assert out["u_heat"].tolist() == [0.5, 0.25]  # (0 + 0.5 + 1)/3 and 0.75/3, exact in binary
    assert out["u_cool"].tolist() == [0.0, 0.25]
    # 1e-15: the mean of three 0/1 values differs from k/3 only by the rounding of one division
    np.testing.assert_allclose(out["ud_heat"], [2 / 3, 1 / 3], rtol=0, atol=1e-15)
    np.testing.assert_allclose(out["ud_cool"], [0.0, 1 / 3], rtol=0, atol=1e-15)
    assert out["event"].tolist() == ["a;b", ""]  # distinct, first occurrence first


def test_resample_held_input_is_exact():
    """An input held over each 6 s window (what an MPC does) comes back exactly."""
    held = np.repeat([0.2, 0.7, 0.0, 1.0], 6)
    df = pd.DataFrame({"t": np.arange(24.0), "T_feed": np.linspace(30, 40, 24), "u_heat": held,
                       "u_cool": 1.0 - held})
    out = resample(df)  # default period_s = 6
    assert out["u_heat"].tolist() == [0.2, 0.7, 0.0, 1.0]
    assert out["u_cool"].tolist() == [1.0 - v for v in (0.2, 0.7, 0.0, 1.0)]
    assert out["T_feed"].tolist() == df["T_feed"].iloc[::6].tolist()


def test_resample_sub_second_log_period():
    df = pd.DataFrame({"t": np.arange(24) * 0.5, "T_feed": np.arange(24.0), "u_heat": np.arange(24) / 24,
                       "u_cool": np.zeros(24)})
    out = resample(df, period_s=6.0, log_period_s=0.5)  # 12 rows per window
    assert out["t"].tolist() == [0.0, 6.0]
    # 1e-15: mean of 12 multiples of 1/24, rounding of the sum only
    np.testing.assert_allclose(out["u_heat"], [5.5 / 24, 17.5 / 24], rtol=0, atol=1e-15)


def test_resample_delta_modulated_means_match_analog():
    """Eq. (1) keeps 0 <= sum(ud) - sum(u) < 1 at every prefix, so over a window of n samples
    |mean(ud) - mean(u)| < 1/n. Checked for a constant input and for a varying (PI-like) one."""
    rng = np.random.default_rng(3)
    n, T = 6, 6 * 200
    for u in (np.full(T, 0.37), np.clip(np.cumsum(rng.normal(0, 0.05, T)) + 0.5, 0.0, 1.0)):
        ud = delta_modulate(u)
        df = pd.DataFrame({"t": np.arange(T, dtype=float), "T_feed": np.full(T, 40.0), "u_heat": u,
                           "u_cool": np.zeros(T), "ud_heat": ud, "ud_cool": np.zeros(T, dtype=int)})
        out = resample(df, period_s=n)
        dev = np.abs(out["ud_heat"] - out["u_heat"])
        # 1e-12: rounding of two 6-term sums; the bound itself is strict
        assert dev.max() < 1 / n + 1e-12
        assert dev.max() > 0.05  # the digital mean really differs from the analog one (not a trivial pass)


def test_resample_of_loaded_log(tmp_path):
    df = make_log(61)
    out = resample(load_log(save_log(df, tmp_path / "log.csv")))
    assert len(out) == 10  # 61 rows -> 10 complete windows
    np.testing.assert_array_equal(out["T_feed"], df["T_feed"].to_numpy()[:60:6])
    # 1e-14: mean of 6 values in [0, 1] computed the same way on identical inputs, up to summation order
    np.testing.assert_allclose(out["u_heat"], df["u_heat"].to_numpy()[:60].reshape(10, 6).mean(1), atol=1e-14)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"period_s": 2.5}, r"period_s = 2.5 s must be a positive integer multiple of the log period"),
        ({"period_s": 0}, r"period_s = 0.0 s must be a positive integer multiple"),
        ({"period_s": -6}, r"period_s = -6.0 s must be a positive integer multiple"),
        ({"period_s": 6, "log_period_s": 0}, r"log_period_s must be a finite period > 0"),
        ({"period_s": 6, "log_period_s": 4}, r"period_s = 6.0 s must be a positive integer multiple"),
        ({"period_s": 30}, r"the log has 7 rows, shorter than one window of 30 rows"),
    ],
)
def test_resample_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        resample(small_log(), **kwargs)


def test_resample_rejects_missing_column_and_uneven_time():
    with pytest.raises(ValueError, match=r"resample: column 'u_cool' missing"):
        resample(small_log().drop(columns="u_cool"), period_s=3)
    df = small_log()
    df.loc[4, "t"] = 15.0
    with pytest.raises(ValueError, match=r"resample: column 't', data row 5 \(t = 15 s\): step of 2 s"):
        resample(df, period_s=3)
