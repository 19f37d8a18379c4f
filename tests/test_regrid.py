"""Tests of real-unit logs: regridding of jittered stamps, logger stalls, percent inputs, other log periods.

The synthetic real logs come from ``tests/synthetic.py`` (:func:`synthetic.real_log_set`): simulated PI runs
written as a heater-only unit's logger would write them.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pandas as pd
import pytest
import synthetic
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from tcu_lib.data import load_log, load_real_log, regrid, resample, to_fractions, validate_log
from tcu_lib.data.experiments import experiment_arrays
from tcu_lib.data.regrid import TIME_ORIGIN, Regridded
from tcu_lib.io import sha256_file, write_json
from tcu_lib.loop.references import Steps

HEADER = "t,r,T_feed,T_return,u_heat,u_cool,ud_heat,ud_cool,event"


def write(tmp_path, lines, name="log.csv"):
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return p


def expect(source, *parts):
    """Regex matching a message that names ``source`` and then each part, in order."""
    return re.escape(str(source)) + ".*" + ".*".join(re.escape(p) for p in parts)


def jittered(n, period_s, jitter, rng, origin=0.0):
    """``n`` stamps ``origin + i P + e_i`` with ``e_i`` uniform in ``[-jitter, jitter] P``."""
    return origin + period_s * (np.arange(n) + rng.uniform(-jitter, jitter, n))


def log_of(s, **columns):
    """A log with stamps ``s``, the required columns (zero inputs, 40 degC) and ``columns``."""
    df = pd.DataFrame({"t": s, "T_feed": 40.0, "u_heat": 0.0, "u_cool": 0.0})
    for name, v in columns.items():
        df[name] = v
    return df


# ------------------------------------------------------------------------------- hand-checked example

S = [10.0, 10.9, 11.4, 12.0, 13.1, 13.95]
HAND = pd.DataFrame({
    "t": S,
    "r": [50.0, 50.0, 55.0, 55.0, 55.0, 60.0],
    "T_feed": [40.0, 41.0, 45.0, 44.0, 46.0, 47.0],
    "u_heat": [0.1, 0.2, 0.3, 0.4, 0.5, 0.6],
    "u_cool": 0.0,
    "ud_heat": np.array([1, 0, 1, 1, 0, 1], dtype=np.int64),
    "event": ["", "a", "b;a", "", "c", "d"],
    "flow": [10.0, 10.0, 20.0, 20.0, 30.0, 30.0],  # extra numeric: interpolated
    "mode": ["auto", "auto", "manual", "manual", "auto", "auto"],  # extra text: held
})


def test_hand_example_hold_interpolate_and_events():
    """Grid 10, 11, 12, 13 s (multiples of 1 s within 10..13.95), computed by hand."""
    before = HAND.copy()
    out = regrid(HAND, 1.0, min_duration_s=0)
    pd.testing.assert_frame_equal(HAND, before)  # the input is not modified
    assert isinstance(out, Regridded) and len(out.pieces) == 1
    p = out.pieces[0]
    assert list(p.columns) == list(HAND.columns)
    assert p["t"].tolist() == [0.0, 1.0, 2.0, 3.0]
    # zero-order hold: the last row stamped at or before 10, 11, 12, 13 s is row 0, 1 (10.9), 3 (12.0), 3
    assert p["u_heat"].tolist() == [0.1, 0.2, 0.4, 0.4]
    assert p["ud_heat"].tolist() == [1, 0, 1, 1] and p["ud_heat"].dtype == np.int64
    assert p["r"].tolist() == [50.0, 50.0, 55.0, 55.0]
    assert p["mode"].tolist() == ["auto", "auto", "manual", "manual"]
    # linear: 11 s is 0.2 of the way from 10.9 s (41) to 11.4 s (45); 13 s is 1/1.1 of the way from 12.0 s
    # (44) to 13.1 s (46)
    assert p["T_feed"].tolist() == pytest.approx([40.0, 41.8, 44.0, 44.0 + 2.0 / 1.1], rel=1e-14)
    assert p["T_feed"][2] == 44.0  # a grid instant on a stamp gives the sample itself
    assert p["flow"].tolist() == pytest.approx([10.0, 12.0, 20.0, 20.0 + 10.0 / 1.1], rel=1e-14)
    # events: rows stamped in [10, 11) -> 0, [11, 12) -> 1, [12, 13) -> 2, 13.1 and 13.95 -> 3 (the last)
    assert p["event"].tolist() == ["a", "b;a", "", "c;d"]
    rec = out.record
    assert rec["methods"] == {"r": "hold", "T_feed": "linear", "u_heat": "hold", "u_cool": "hold",
                              "ud_heat": "hold", "event": "events", "flow": "linear", "mode": "hold"}
    assert rec["pieces"] == [{"rows": [1, 6], "t_first_s": 10.0, "t_last_s": 13.95, "t_offset_s": 10.0,
                              "samples": 4, "duration_s": 4.0}]
    assert rec["gaps"] == [] and rec["dropped"] == [] and rec["rows"] == 6 and rec["samples"] == 4
    steps = rec["steps"]
    assert steps["count"] == 5 and steps["min_s"] == pytest.approx(0.5)
    assert steps["max_s"] == pytest.approx(1.1)
    assert steps["jitter_max_s"] == pytest.approx(0.5) and steps["bridged"] == 0
    assert steps["bridged_max_s"] is None
    assert rec["time_origin"] == TIME_ORIGIN and rec["source"] == "<DataFrame>"
    assert rec["period_s"] == 1.0 and rec["max_gap_s"] == 2.5 and rec["min_duration_s"] == 0.0


def test_hold_option_and_nan_in_extra_column():
    df = HAND.assign(flow=[10.0, np.nan, 20.0, 20.0, 30.0, 30.0])
    p = regrid(df, 1.0, min_duration_s=0).pieces[0]
    # NaN between 10.9 and 11.4 s spoils 11 s only; 10 s sits on the stamp of row 0 next to the NaN
    assert p["flow"][0] == 10.0 and np.isnan(p["flow"][1]) and p["flow"][2:].notna().all()
    out = regrid(df, 1.0, min_duration_s=0, hold=["flow"])
    assert out.pieces[0]["flow"].tolist()[2:] == [20.0, 20.0] and out.record["methods"]["flow"] == "hold"


def test_uniform_log_comes_back_unchanged():
    rng = np.random.default_rng(3)
    n = 40
    df = pd.DataFrame({"t": 100.0 + np.arange(n), "r": 55.0, "T_feed": 50 + rng.normal(0, 3, n),
                       "T_return": 48 + rng.normal(0, 3, n), "u_heat": rng.uniform(0, 1, n), "u_cool": 0.0,
                       "ud_heat": rng.integers(0, 2, n), "ud_cool": 0, "event": rng.choice(["", "x"], n),
                       "T_cw": 15 + rng.normal(0, 1, n)})
    out = regrid(df, 1.0)
    expected = df.assign(t=np.arange(n, dtype=float))
    pd.testing.assert_frame_equal(out.pieces[0], expected, check_exact=True)
    assert out.record["pieces"][0]["t_offset_s"] == 100.0 and out.record["steps"]["jitter_max_s"] == 0.0
    typed = validate_log(df.drop(columns="T_cw"))  # a validated log stays valid: the same frame
    pd.testing.assert_frame_equal(validate_log(regrid(typed).pieces[0]), typed.assign(t=expected.t))


def test_other_time_column_and_absolute_time():
    df = HAND.rename(columns={"t": "time_s"}).assign(time_s=np.array(S) + 1.7e9)
    out = regrid(df, 1.0, min_duration_s=0, time_column="time_s")
    p = out.pieces[0]
    assert list(p.columns) == ["t", *HAND.columns[1:]] and p["t"].tolist() == [0.0, 1.0, 2.0, 3.0]
    assert out.record["pieces"][0]["t_offset_s"] == 1.7e9 + 10.0 and out.record["time_column"] == "time_s"
    assert p["u_heat"].tolist() == [0.1, 0.2, 0.4, 0.4]
    assert p["T_feed"].tolist() == pytest.approx([40.0, 41.8, 44.0, 44.0 + 2.0 / 1.1], abs=1e-5)


# ---------------------------------------------------------------------------------- properties


@settings(max_examples=60, deadline=None)
@given(period=st.sampled_from([0.5, 1.0, 2.0, 5.0]), jitter=st.floats(0.0, 0.1), n=st.integers(8, 300),
       seed=st.integers(0, 2**32 - 1), origin=st.sampled_from([0.0, 123.4567, 1.7e9]),
       omega=st.floats(0.01, 1.0), amplitude=st.floats(0.1, 20.0))
def test_smooth_signals_within_interpolation_error(period, jitter, n, seed, origin, omega, amplitude):
    """Linear signals exactly (to rounding); a sine within A w^2 h^2 / 8 (h: the longest step recorded)."""
    rng = np.random.default_rng(seed)
    s = jittered(n, period, jitter, rng, origin)
    w = omega / period  # [rad/s]: up to 1 rad per period
    x = s - origin
    out = regrid(log_of(s, T_feed=40.0 + 0.3 * x, T_return=50.0 + amplitude * np.sin(w * x)), period,
                 min_duration_s=0)
    assert len(out.pieces) == 1
    p, e = out.pieces[0], out.record["pieces"][0]
    # the grid: multiples of the period within the stamps, t = 0 at the first one
    assert e["t_offset_s"] == round(e["t_offset_s"] / period) * period
    assert s[0] - 1e-6 * period <= e["t_offset_s"] < s[0] + period and len(p) == e["samples"]
    assert p["t"].tolist() == (period * np.arange(len(p))).tolist()
    # grid instants relative to the origin; exact, as are the stamps' (s - origin) (Sterbenz)
    g = p["t"].to_numpy() + e["t_offset_s"] - origin
    # slack: a grid instant up to 1e-6 P outside the stamps takes the end sample (STEP_RTOL, rounding)
    edge = 1e-6 * period
    err = np.abs(p["T_feed"].to_numpy() - (40.0 + 0.3 * g)).max()
    assert err <= 0.3 * edge + 1e-12 * (40.0 + 0.3 * x.max())
    h = out.record["steps"]["max_s"]
    bound = amplitude * w**2 * h**2 / 8.0  # |x''| <= A w^2 on steps of at most h
    err = np.abs(p["T_return"].to_numpy() - (50.0 + amplitude * np.sin(w * g))).max()
    assert err <= bound * (1.0 + 1e-9) + amplitude * w * edge + 1e-12 * (50.0 + amplitude)


@settings(max_examples=60, deadline=None)
@given(period=st.sampled_from([0.5, 1.0, 2.0]), jitter=st.floats(0.0, 0.12), n=st.integers(8, 200),
       seed=st.integers(0, 2**32 - 1))
def test_inputs_are_held_from_the_last_row_at_or_before_each_grid_instant(period, jitter, n, seed):
    rng = np.random.default_rng(seed)
    s = jittered(n, period, jitter, rng, origin=50.0)
    u = rng.uniform(0, 1, n)
    ud = rng.integers(0, 2, n)
    out = regrid(log_of(s, u_heat=u, ud_heat=ud, r=rng.uniform(30, 60, n)), period, min_duration_s=0)
    p, e = out.pieces[0], out.record["pieces"][0]
    for k, t in enumerate(p["t"].to_numpy() + e["t_offset_s"]):
        j = max(i for i in range(n) if s[i] <= t + 1e-6 * period)  # brute force, same tolerance
        assert p["u_heat"][k] == u[j] and p["ud_heat"][k] == ud[j]


@settings(max_examples=40, deadline=None)
@given(lengths=st.lists(st.integers(1, 80), min_size=1, max_size=6),
       gaps=st.lists(st.floats(3.01, 400.0), min_size=5, max_size=5), seed=st.integers(0, 2**32 - 1))
def test_gaps_split_exactly_where_they_are(lengths, gaps, seed):
    """Blocks of jittered 1 s stamps separated by steps > max_gap_s = 3 s: one gap per boundary."""
    rng = np.random.default_rng(seed)
    blocks, start = [], 0.0
    for i, m in enumerate(lengths):
        if i:
            start = blocks[-1][-1] + gaps[i - 1]
        blocks.append(start + np.arange(m) + rng.uniform(-0.05, 0.05, m) * (np.arange(m) > 0))
    s = np.concatenate(blocks)
    assume(len(s) >= 2 and np.median(np.diff(s)) <= 1.25)  # else regrid cannot tell the period (tested below)
    df = log_of(s, T_feed=40.0 + 0.01 * s)
    min_dur = 6.0
    kept = [b for b in blocks if np.floor(b[-1] + 1e-6) - np.ceil(b[0] - 1e-6) + 1 >= min_dur]
    if not kept:
        with pytest.raises(ValueError, match="no piece of at least min_duration_s = 6 s"):
            regrid(df, 1.0, max_gap_s=3.0, min_duration_s=min_dur)
        return
    out = regrid(df, 1.0, max_gap_s=3.0, min_duration_s=min_dur)
    rec = out.record
    first_rows = np.cumsum([0] + lengths)[:-1] + 1  # 1-based first data row of each block
    assert [g["row"] for g in rec["gaps"]] == first_rows[1:].tolist()
    assert [g["length_s"] for g in rec["gaps"]] == pytest.approx(gaps[:len(lengths) - 1])
    assert len(rec["pieces"]) + len(rec["dropped"]) == len(lengths) and len(out.pieces) == len(kept)
    for piece, e, b in zip(out.pieces, rec["pieces"], kept, strict=True):
        assert e["t_first_s"] == b[0] and e["t_last_s"] == b[-1] and len(piece) == e["samples"] >= 6
        assert piece["T_feed"].to_numpy() == pytest.approx(40.0 + 0.01 * (piece["t"] + e["t_offset_s"]))
    for d in rec["dropped"]:
        assert d["samples"] < 6 and "< min_duration_s = 6 s" in d["reason"]
    assert rec["steps"]["count"] == len(s) - len(lengths)  # the gaps are not steps
    json.dumps(rec, allow_nan=False)  # storable in a manifest (write_json refuses NaN)


def test_gaps_bridged_and_dropped_pieces_recorded(tmp_path):
    """0..49 s, a 10 s gap, 70 rows, a 300 s gap, 4 rows (too short), a 60 s gap, 30 rows, one lost sample."""
    s = np.concatenate([np.arange(50.0), 59.0 + np.arange(70.0), 428.0 + np.arange(4.0),
                        491.0 + np.arange(30.0)])
    s = np.delete(s, 140)  # a lost sample inside the last block: a 2 s step, bridged
    out = regrid(log_of(s, T_feed=20.0 + 0.1 * s, u_heat=(s % 7) / 7), 1.0, max_gap_s=3.0)
    rec = out.record
    assert [(g["row"], g["t_before_s"], g["t_after_s"], g["length_s"]) for g in rec["gaps"]] == [
        (51, 49.0, 59.0, 10.0), (121, 128.0, 428.0, 300.0), (125, 431.0, 491.0, 60.0)]
    assert [(e["rows"], e["t_offset_s"], e["samples"]) for e in rec["pieces"]] == [
        ([1, 50], 0.0, 50), ([51, 120], 59.0, 70), ([125, 153], 491.0, 30)]
    assert rec["dropped"] == [{"rows": [121, 124], "t_first_s": 428.0, "t_last_s": 431.0, "t_offset_s": 428.0,
                               "samples": 4, "duration_s": 4.0,
                               "reason": "4 samples = 4 s < min_duration_s = 6 s"}]
    assert rec["steps"]["bridged"] == 1 and rec["steps"]["bridged_max_s"] == 2.0
    assert rec["samples"] == 150 and rec["rows"] == 153
    last = out.pieces[2]
    k = 507 - 491  # grid row of the lost sample (stamp 507 s) in the last piece
    assert last["T_feed"][k] == pytest.approx(20.0 + 0.1 * (491.0 + k))  # interpolated over the 2 s step
    assert last["u_heat"][k] == last["u_heat"][k - 1]  # held over it
    write_json(tmp_path / "manifest.json", {"regrid": rec})  # the record goes into a manifest as it is
    assert json.loads((tmp_path / "manifest.json").read_text())["regrid"] == rec


def test_events_are_neither_lost_nor_repeated():
    rng = np.random.default_rng(7)
    s = jittered(500, 1.0, 0.1, rng)
    events = np.array([f"e{i}" if rng.uniform() < 0.3 else "" for i in range(500)])
    p = regrid(log_of(s, event=events), 1.0).pieces[0]
    found = [e for cell in p["event"] for e in cell.split(";") if e]
    assert sorted(found) == sorted(e for e in events if e)  # each once (also those outside the grid span)


# ---------------------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"period_s": 0.0}, "regrid: period_s = 0.0; expected a finite number > 0 [s]"),
        ({"period_s": float("nan")}, "regrid: period_s = nan; expected a finite number > 0"),
        ({"period_s": True}, "regrid: period_s = True; expected a finite number"),
        ({"max_gap_s": 1.0}, "regrid: max_gap_s = 1 s must exceed period_s = 1 s"),
        ({"max_gap_s": -3.0}, "regrid: max_gap_s = -3.0; expected a finite number > 0"),
        ({"min_duration_s": -1.0}, "regrid: min_duration_s = -1.0; expected a finite number >= 0"),
        ({"min_duration_s": "long"}, "regrid: min_duration_s = 'long'; expected a finite number >= 0"),
    ],
)
def test_parameter_errors(kwargs, match):
    with pytest.raises(ValueError, match=re.escape(match)):
        regrid(HAND, **{"period_s": 1.0, **kwargs})


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda d: d.assign(t=[10.0, 10.9, np.nan, 12.0, 13.1, 13.95]),
         "column 't', data row 3: time stamp nan is not a finite number; expected finite time stamps"),
        (lambda d: d.assign(t=[10.0, 10.9, 11.4, np.inf, 13.1, 13.95]),
         "column 't', data row 4: time stamp inf"),
        (lambda d: d.assign(t=["10", "10.9", "x", "12", "13.1", "13.95"]),
         "data row 3: time stamp 'x' is not a"),
        (lambda d: d.assign(t=[10.0, 10.9, 11.4, 11.4, 13.1, 13.95]),
         "column 't', data row 4: time stamp 11.4 s is not after the previous one (11.4 s at data row 3); "
         "expected strictly increasing time stamps"),
        (lambda d: d.assign(t=[10.0, 10.9, 11.4, 10.0, 13.1, 13.95]),
         "data row 4: time stamp 10 s is not after"),
        (lambda d: d.iloc[:1], "column 't': 1 data row(s); expected at least 2 time stamps"),
        (lambda d: d.assign(t=np.array(S) * 2),
         "median step 1.7 s between time stamps; expected about period_s = 1 s (within 25%): regrid a log "
         "at its own period"),
        (lambda d: d.drop(columns="t"), "time column 't' is missing (columns: r, T_feed"),
        (lambda d: d.assign(t=True), "column 't' holds booleans; expected time stamps in seconds"),
        (lambda d: d.assign(T_feed=[40.0, 41.0, np.nan, 44.0, 46.0, 47.0]),
         "column 'T_feed', data row 3 (t = 11.4 s): value nan; expected a finite number (repair or drop"),
        (lambda d: d.assign(ud_heat=[1, 0, 1, 1, 0, None]), "column 'ud_heat', data row 6 (t = 13.95 s)"),
        (lambda d: d.assign(flow=[10.0, np.inf, 20.0, 20.0, 30.0, 30.0]),
         "column 'flow', data row 2 (t = 10.9 s): value inf; expected a finite number or NaN"),
    ],
)
def test_data_errors_name_column_and_row(change, match):
    df = change(HAND.copy())
    with pytest.raises(ValueError, match=expect("log.csv", match)):
        regrid(df, 1.0, min_duration_s=0, source="log.csv")


def test_other_errors():
    with pytest.raises(ValueError, match=re.escape("regrid: expected a pandas DataFrame (a log), got list")):
        regrid([1, 2, 3])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=expect("<DataFrame>", "column 't' exists besides time_column 'tt'")):
        regrid(HAND.assign(tt=HAND.t), time_column="tt", min_duration_s=0)
    with pytest.raises(ValueError, match=expect("<DataFrame>", "hold names column 'nope'",
                                                "expected some of r,")):
        regrid(HAND, hold=["nope"], min_duration_s=0)
    with pytest.raises(ValueError, match=expect("<DataFrame>", "no piece of at least min_duration_s = 6 s: 1 "
                                                "piece(s) between 0 gap(s) longer than max_gap_s = 2.5 s, "
                                                "the longest 4 s; expected a longer log")):
        regrid(HAND)


# ------------------------------------------------------------------------------------ percent inputs


def test_to_fractions_converts_a_copy():
    df = pd.DataFrame({"t": [0.0, 1.0, 2.0], "u_heat": [0.0, 55.5, 100.0], "u_cool": [0.0, 0.0, 20.0]})
    out = to_fractions(df)
    assert out["u_heat"].tolist() == [0.0, 0.555, 1.0] and out["u_cool"].tolist() == [0.0, 0.0, 0.2]
    assert df["u_heat"].tolist() == [0.0, 55.5, 100.0]  # not modified
    heater = to_fractions(df.drop(columns="u_cool"), columns=("u_heat",), scale=100)
    assert list(heater.columns) == ["t", "u_heat"]
    assert to_fractions(df, "u_heat", scale=1000.0)["u_heat"].tolist() == [0.0, 0.0555, 0.1]
    # NaN stays NaN for the validation to report (with the cell as written)
    assert np.isnan(to_fractions(df.assign(u_heat=[np.nan, 50.0, 60.0]))["u_heat"][0])


@pytest.mark.parametrize(
    ("kwargs", "change", "match"),
    [
        ({"scale": 1.0}, None, "to_fractions: scale = 1 must exceed 1 (the full-scale value"),
        ({"scale": -100.0}, None, "to_fractions: scale = -100.0; expected a finite number > 0"),
        ({"columns": ()}, None, "to_fractions: no columns given"),
        ({"columns": ("u_heat", "u_cool")}, lambda d: d.drop(columns="u_cool"),
         "src.csv: column 'u_cool' to convert is not in the log (columns: t, u_heat)"),
        ({}, lambda d: d.assign(u_heat=[0.0, 105.0, 50.0]),
         "src.csv: column 'u_heat', data row 2 (t = 1 s): value 105; expected an input in [0, 100]"),
        ({}, lambda d: d.assign(u_cool=[0.0, 0.0, -5.0]), "column 'u_cool', data row 3 (t = 2 s): value -5"),
        ({}, lambda d: d.assign(u_heat=[0.0, 0.5, 1.0], u_cool=0.0),
         "src.csv: column(s) u_heat, u_cool: largest value 1 <= 1: the inputs look like fractions already"),
        ({}, lambda d: d.drop(columns="t").assign(u_heat=[0.0, 120.0, 1.0]),
         "column 'u_heat', data row 2: value 120"),
    ],
)
def test_to_fractions_errors(kwargs, change, match):
    df = pd.DataFrame({"t": [0.0, 1.0, 2.0], "u_heat": [0.0, 55.5, 100.0], "u_cool": [0.0, 0.0, 20.0]})
    if change is not None:
        df = change(df)
    with pytest.raises(ValueError, match=re.escape(match)):
        to_fractions(df, source="src.csv", **kwargs)


def test_percent_log_is_detected_with_a_hint_to_convert(tmp_path):
    rows = [f"{i},50,40.{i},39,{10 * i},0,1,0," for i in range(8)]  # u_heat 0, 10, ..., 70 percent
    p = write(tmp_path, [HEADER] + rows)
    msg = expect(p, "column 'u_heat', data row 2 (t = 1 s)", "value 10; expected an analog input in [0, 1]",
                 "looks like percent (max 70): divide by 100 (input_scale=100 of tcu_lib.data.load_real_log, "
                 "or tcu_lib.data.to_fractions)")
    with pytest.raises(ValueError, match=msg):
        load_log(p)
    with pytest.raises(ValueError, match=msg):
        load_real_log(p, min_duration_s=0)
    out = load_real_log(p, input_scale=100, min_duration_s=0)
    assert out.pieces[0]["u_heat"].tolist() == pytest.approx([0.1 * i for i in range(8)])
    assert out.record["input_scale"] == 100.0


# ----------------------------------------------------------------------- other periods, raw loading


@pytest.mark.parametrize("period", [0.5, 2.0, 0.1, 5.0])
def test_load_log_at_other_periods(tmp_path, period):
    n = 120
    t = [repr(round(period * i, 10)) for i in range(n)]  # 0.1 * 3 written as 0.3
    p = write(tmp_path, [HEADER] + [f"{t[i]},50,40.5,39,0.5,0,1,0," for i in range(n)])
    df = load_log(p, period_s=period)
    assert df["t"].to_numpy() == pytest.approx(period * np.arange(n))
    with pytest.raises(ValueError, match=expect(p, "column 't', data row 2", f"step of {period:g} s",
                                                "expected uniform steps of 1 s")):
        load_log(p)
    with pytest.raises(ValueError, match=expect(p, "data row 2",
                                                f"expected uniform steps of {3 * period:g} s")):
        load_log(p, period_s=3 * period)
    model_period = 30.0 if period == 5.0 else 6.0  # a multiple of the log period
    data = resample(df, period_s=model_period, log_period_s=period)
    assert len(data) == round(n * period / model_period)
    experiment_arrays(data, "experiment", period_s=model_period)


def test_load_log_with_irregular_stamps(tmp_path):
    rows = [f"{t},50,40.5,39,0.5,0,1,0," for t in ["1700000000.013", "1700000001.02", "1700000001.96",
                                                    "1700000003.1"]]
    p = write(tmp_path, [HEADER] + rows)
    assert load_log(p, period_s=None)["t"].iloc[-1] == 1700000003.1
    with pytest.raises(ValueError, match=expect(p, "column 't', data row 2", "step of 1.007")):
        load_log(p)
    rows[2] = rows[2].replace("1700000001.96", "1700000001.02")
    p = write(tmp_path, [HEADER] + rows, "repeat.csv")
    msg = expect(p, "column 't', data row 3: time stamp 1700000001.02 s is not after the previous one "
                 "(1700000001.02 s at data row 2); expected strictly increasing time stamps")
    with pytest.raises(ValueError, match=msg):
        load_log(p, period_s=None)
    # messages quote absolute stamps in full
    rows = [f"{t},50,40.5,39,0.5,0,1,{ud}," for t, ud in [("1700000000.5", 0), ("1700000001.5", 3)]]
    with pytest.raises(ValueError, match=re.escape("data row 2 (t = 1700000001.5 s): value 3")):
        load_log(write(tmp_path, [HEADER] + rows, "abs.csv"), period_s=None)


def test_load_real_log_errors(tmp_path):
    p = write(tmp_path, ["t,T_feed,u_heat", "0,40,0.5", "1,40.2,0.5"], "heater.csv")
    with pytest.raises(ValueError, match=expect(p, "'u_cool' is missing", "absent_inputs=('u_cool',)")):
        load_log(p)
    p = write(tmp_path, ["t,T_feed,u_heat,u_cool"] + [f"{i},40,50,0" for i in range(10)])
    with pytest.raises(ValueError, match=re.escape("load_real_log: absent_inputs entry 'ud_cool'; expected "
                                                   "analog inputs of the schema (u_heat, u_cool)")):
        load_real_log(p, absent_inputs=("ud_cool",))
    with pytest.raises(ValueError, match=expect(p, "column 'u_cool' is in the log but listed in "
                                                "absent_inputs")):
        load_real_log(p, absent_inputs="u_cool", input_scale=100)
    with pytest.raises(ValueError, match=expect(tmp_path / "none.csv", "log file does not exist")):
        load_real_log(tmp_path / "none.csv")
    p = write(tmp_path, ["t,T_feed,u_heat"] + [f"{i + 0.01 * (i % 3)},{40 + i},{5 * i}" for i in range(10)],
              "hot.csv")
    with pytest.raises(ValueError, match=expect(p, "column 'T_feed', data row 7 (t = 6 s): temperature 46 ",
                                                "[-30, 45] degC")):
        load_real_log(p, input_scale=100, absent_inputs=("u_cool",), temperature_range=(-30, 45))


# ----------------------------------------------------------------------- synthetic real logs, end to end


REFS = [Steps((0.0, 300.0, 700.0), (60.0, 70.0, 62.0), 1200.0),
        Steps((0.0, 400.0), (65.0, 58.0), 900.0)]
T_START = 1.7e9  # Unix time of simulated t = 0


def test_real_log_set_is_deterministic(tmp_path):
    kwargs = {"jitter_s": 0.05, "stalls": [(500.0, 40.0)], "t_start_s": T_START}
    a, truth = synthetic.real_log_set(tmp_path / "a", np.random.default_rng(11), REFS, [1, 2], **kwargs)
    b, _ = synthetic.real_log_set(tmp_path / "b", np.random.default_rng(11), REFS, [1, 2], **kwargs)
    c, _ = synthetic.real_log_set(tmp_path / "c", np.random.default_rng(12), REFS, [1, 2], **kwargs)
    assert [f.name for f in a] == ["unit_01.csv", "unit_02.csv"]
    assert [f.read_bytes() for f in a] == [f.read_bytes() for f in b]  # same seed: same bytes
    assert [sha256_file(f) for f in a] != [sha256_file(f) for f in c]
    df = pd.read_csv(a[0])
    assert tuple(df.columns) == synthetic.REAL_LOG_COLUMNS  # no truths, no ud_*, no cooling input
    assert df["u_heat"].max() > 1.0 and df["u_heat"].between(0, 100).all()  # percent
    d = np.diff(df["t"].to_numpy())
    # jitter: steps 0.9-1.1 s; the stall: one step of 40 +- 0.1 s (the ticks at 500 s and 540 s are kept)
    assert d.min() >= 0.9 - 1e-3 and np.sort(d)[-2] <= 1.1 + 1e-3
    assert d.max() == pytest.approx(40.0, abs=0.1 + 1e-3)
    assert len(truth) == 2 and len(truth[0]) == 1200


@pytest.mark.parametrize("period", [0.5, 1.0, 2.0])
def test_real_logs_round_trip_to_identification_data(tmp_path, period):
    """load_real_log (percent, heater-only, stall) -> resample at 6 s and 12 s -> valid experiments close to
    the simulated truth."""
    files, truth = synthetic.real_log_set(tmp_path, np.random.default_rng(5), REFS[:1], [3], period_s=period,
                                          jitter_s=0.05 * period, stalls=[(500.0, 40.0)], t_start_s=T_START)
    out = load_real_log(files[0], period, input_scale=100, absent_inputs=("u_cool",))
    rec = out.record
    assert rec["file"]["sha256"] == sha256_file(files[0]) and rec["absent_inputs"] == ["u_cool"]
    # the stall leaves out the ticks after 500 s and before 540 s
    assert len(rec["gaps"]) == 1
    assert rec["gaps"][0]["t_before_s"] - T_START == pytest.approx(500.0, abs=0.05 * period + 1e-3)
    assert rec["gaps"][0]["length_s"] == pytest.approx(40.0, abs=2 * 0.05 * period + 1e-3)
    assert len(out.pieces) == 2 and rec["steps"]["jitter_max_s"] <= 0.1 * period + 2e-3
    json.dumps(rec, allow_nan=False)
    sim = truth[0]
    dT = np.abs(np.diff(sim["T_feed"].to_numpy())).max()  # largest change in one simulated second
    for piece, e in zip(out.pieces, rec["pieces"], strict=True):
        assert (piece["u_cool"] == 0.0).all() and piece["u_heat"].between(0, 1).all()
        for model_period in (6.0, 12.0):
            data = resample(piece, period_s=model_period, log_period_s=period)
            y, u = experiment_arrays(data, "real", period_s=model_period, min_rows=20)
            assert u[:, 1].max() == 0.0
        # against the simulation, at the grid instants that are whole simulated seconds
        sim_t = piece["t"].to_numpy() + e["t_offset_s"] - T_START
        whole = np.abs(sim_t - np.round(sim_t)) < 1e-6
        k = np.round(sim_t[whole]).astype(int)
        err = np.abs(piece["T_feed"].to_numpy()[whole] - sim["T_feed"].to_numpy()[k])
        assert err.max() <= dT + 0.005  # between neighbouring readings, plus the 0.01 K rounding
        assert np.median(err) < 0.02


def test_real_log_helper_options():
    log = pd.DataFrame({"t": np.arange(10.0), "r": 50.0, "T_feed": 40.0, "T_return": 40.0, "u_heat": 0.1,
                        "u_cool": 0.2})
    with pytest.raises(ValueError, match=re.escape("real_log: jitter_s = 0.5 s; expected 0 <= jitter_s <")):
        synthetic.real_log(log, np.random.default_rng(0), jitter_s=0.5)
    assert synthetic.real_log(log, np.random.default_rng(0), cooler=True)["u_cool"].tolist() == [20.0] * 10
