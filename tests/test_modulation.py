"""Delta modulation, eq. (1): exact invariant, examples, streaming = batch, error paths."""

from fractions import Fraction
from math import ceil

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tcu_lib.loop.modulation import _SHIFT, BOUND_TOL, DeltaModulator, _to_units, delta_modulate

# Inputs in [0, 1] with the edge values 0 and 1 drawn often (hypothesis favours bounds of floats()).
unit = st.one_of(st.just(0.0), st.just(1.0), st.floats(0.0, 1.0, allow_nan=False))


def exact_prefix_error(u, d):
    """D_k - S_k at every prefix, in exact rational arithmetic (independent of the implementation)."""
    S = D = Fraction(0)
    out = []
    for uk, dk in zip(u, d, strict=True):
        S += Fraction(uk)
        D += int(dk)
        out.append(D - S)
    return out


@given(st.lists(unit, min_size=1, max_size=300))
@settings(max_examples=300, deadline=None)
def test_invariant_exact(u):
    d = delta_modulate(u)
    assert set(np.unique(d)) <= {0, 1}
    errs = exact_prefix_error(u, d)
    # 0 <= D_k - S_k < 1 holds exactly (Fractions; no tolerance needed), i.e. D_k = ceil(S_k)
    assert all(0 <= e < 1 for e in errs)


@given(st.lists(unit, min_size=1, max_size=50))
@settings(max_examples=100, deadline=None)
def test_digital_sum_is_ceil_of_analog_sum(u):
    d = delta_modulate(u)
    S = Fraction(0)
    for k, uk in enumerate(u):
        S += Fraction(uk)
        assert int(d[: k + 1].sum()) == ceil(S)


@given(st.floats(0.0, 1.0, allow_nan=False), st.integers(0, 2**32 - 1))
@settings(max_examples=10, deadline=None)
def test_long_run_no_drift(level, seed):
    """20000 steps (5.5 h at 1 s): the invariant still holds exactly; a float-sum modulator would drift."""
    rng = np.random.default_rng(seed)
    u = np.clip(level + 0.2 * rng.standard_normal(20000), 0.0, 1.0)
    d = delta_modulate(u)
    S = sum(Fraction(x) for x in u)
    # final prefix, exactly
    assert 0 <= int(d.sum()) - S < 1


def test_constant_examples():
    # docs/modulation.md §4: u = 0.3 -> 1,0,0,1,0,0,1,0,0,0 ; u = 0.5 -> 1,0,1,0,...
    assert delta_modulate([0.3] * 10).tolist() == [1, 0, 0, 1, 0, 0, 1, 0, 0, 0]
    assert delta_modulate([0.5] * 6).tolist() == [1, 0, 1, 0, 1, 0]
    assert delta_modulate([0.0] * 5).tolist() == [0] * 5
    assert delta_modulate([1.0] * 5).tolist() == [1] * 5


def test_tenths_sum_exactly():
    """0.1 as a double is slightly above 1/10, so ten of them sum to slightly above 1 in exact arithmetic:
    eq. (1) then asks for a second pulse at step 9. Float sums (which round to exactly 1.0) would not."""
    d = delta_modulate([0.1] * 10)
    assert d.tolist() == [1] + [0] * 8 + [1]


@given(st.lists(st.tuples(unit, unit), min_size=1, max_size=100))
@settings(max_examples=100, deadline=None)
def test_streaming_equals_batch_two_channels(pairs):
    u = np.array(pairs)
    batch = delta_modulate(u)
    dm = DeltaModulator()
    stream = np.array([dm.step(row) for row in u])
    np.testing.assert_array_equal(batch, stream)
    assert batch.shape == u.shape
    # channels are independent: each column equals its one-channel modulation
    for j in range(2):
        np.testing.assert_array_equal(batch[:, j], delta_modulate(u[:, j]))


@given(st.lists(st.tuples(unit, unit), min_size=1, max_size=100))
@settings(max_examples=100, deadline=None)
def test_tuple_of_floats_equals_array_input(pairs):
    """The closed loop hands (u_heat, u_cool) as a tuple of floats, which skips numpy: same pulses, errors."""
    by_tuple, by_array = DeltaModulator(), DeltaModulator()
    for uh, uc in pairs:
        np.testing.assert_array_equal(by_tuple.step((uh, uc)), by_array.step(np.array([uh, uc])))
        np.testing.assert_array_equal(by_tuple.error, by_array.error)
    assert by_tuple.step((0.5, 0.5)).dtype == np.int8


@given(st.floats(0.0, 1.0, allow_nan=False, allow_subnormal=True))
def test_units_are_the_exact_value(x):
    """_to_units(x) is x in units of 2**-1074, exactly (checked with rational arithmetic)."""
    assert Fraction(_to_units(x)) == Fraction(x) * 2**_SHIFT


def test_tuple_input_errors_name_channel_and_step():
    dm = DeltaModulator()
    dm.step((0.2, 0.1))
    error = dm.error.copy()
    with pytest.raises(ValueError, match=r"channel 'cool' at step 1: input is nan"):
        dm.step((0.2, float("nan")))
    with pytest.raises(ValueError, match=r"channel 'heat' at step 1: input 1.5 is outside"):
        dm.step((1.5, 0.0))
    with pytest.raises(ValueError, match=r"expected 2 input\(s\) .* got shape \(3,\)"):
        dm.step((0.1, 0.2, 0.3))
    with pytest.raises(ValueError, match=r"channel 'heat' at step 1: input is nan"):
        dm.step((None, 0.0))  # not all floats: the numpy route, where None is NaN
    assert dm.k == 1
    np.testing.assert_array_equal(dm.error, error)  # a failed step leaves the state as it was
    # within the tolerance outside [0, 1]: clipped to the bound on the tuple route as on the array route
    by_array = DeltaModulator()
    by_array.step(np.array([0.2, 0.1]))
    for u in ((1.0 + 0.5 * BOUND_TOL, -0.5 * BOUND_TOL), (-BOUND_TOL, 1.0 + BOUND_TOL)):
        np.testing.assert_array_equal(dm.step(u), by_array.step(np.array(u)))
        np.testing.assert_array_equal(dm.error, by_array.error)


def test_error_property_tracks_exact_error():
    dm = DeltaModulator(channels=("heat",))
    for _ in range(7):
        dm.step(0.3)
    # D = 3 pulses, S = 2.1 -> e = 0.9
    assert dm.error[0] == pytest.approx(0.9, abs=1e-15)
    dm.reset()
    assert dm.k == 0 and dm.error[0] == 0.0


def test_tiny_tolerance_around_bounds_is_clipped():
    d = delta_modulate([1.0 + 0.5 * BOUND_TOL, -0.5 * BOUND_TOL, 1.0])
    assert d.tolist() == [1, 0, 1]


@pytest.mark.parametrize(
    ("u", "match"),
    [
        ([[0.2, 0.1], [np.nan, 0.1]], r"channel 'heat' at step 1: input is nan, expected a finite value in "
                                       r"\[0, 1\]$"),
        ([[0.2, 0.1], [0.2, np.inf]], r"channel 'cool' at step 1: input is inf, expected a finite value in "
                                       r"\[0, 1\]$"),
        # the step counter counts every row, not only the first: a bad input in row 3 is reported at step 3
        ([[0.2, 0.1]] * 3 + [[np.nan, 0.1]], r"channel 'heat' at step 3: input is nan"),
        ([[0.2, 1.5]], r"channel 'cool' at step 0: input 1.5 is outside \[0, 1\]"),
        ([[-0.01, 0.0]], r"channel 'heat' at step 0: input -0.01 is outside"),
        ([[1.0 + 10 * BOUND_TOL, 0.0]], r"channel 'heat' at step 0"),
    ],
)
def test_bad_inputs_raise_naming_channel_and_step(u, match):
    with pytest.raises(ValueError, match=match):
        delta_modulate(u)


def test_bad_shapes_and_channels_raise():
    with pytest.raises(ValueError, match=r"shape \(T,\) or \(T, m\)"):
        delta_modulate(np.zeros((2, 2, 2)))
    with pytest.raises(ValueError, match="expected 2 input"):
        DeltaModulator().step([0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="channels must be >= 1"):
        DeltaModulator(0)
    with pytest.raises(ValueError, match="1 channel names for 2 columns"):
        delta_modulate(np.zeros((3, 2)), channels=("heat",))


def test_failed_step_leaves_state_unchanged():
    dm = DeltaModulator(channels=("heat", "cool"))
    dm.step([0.4, 0.2])
    before = dm.error.copy(), dm.k
    with pytest.raises(ValueError, match="channel 'cool' at step 1"):
        dm.step([0.4, np.nan])
    np.testing.assert_array_equal(dm.error, before[0])
    assert dm.k == before[1]


def test_tolerance_band_is_closed():
    """Inputs exactly BOUND_TOL outside [0, 1] are solver round-off, clipped to the bound; the next double
    beyond is an error (the band is closed: |v - bound| <= BOUND_TOL is accepted). One column without names
    is channel 'ch0'."""
    assert delta_modulate([1.0 + BOUND_TOL, -BOUND_TOL]).tolist() == [1, 0]  # clipped to 1 and 0
    with pytest.raises(ValueError, match=r"'ch0' at step 0: input 1\.0000000010000003 is outside"):
        delta_modulate([np.nextafter(1.0 + BOUND_TOL, 2.0)])
    with pytest.raises(ValueError, match=r"'ch0' at step 0: input -1\.0000000000000003e-09 is outside"):
        delta_modulate([np.nextafter(-BOUND_TOL, -1.0)])


def test_channels_given_as_a_count():
    """``channels=n`` makes n channels named ch0, ch1, ... (a numpy integer works too); one channel takes a
    scalar input, and the generated names are the ones the error messages use."""
    one = DeltaModulator(1)
    assert one.channels == ("ch0",)
    assert [int(one.step(0.5)[0]) for _ in range(4)] == [1, 0, 1, 0]  # as delta_modulate([0.5] * 4)
    three = DeltaModulator(np.int64(3))
    assert three.channels == ("ch0", "ch1", "ch2")
    assert three.step([1.0, 0.0, 0.3]).tolist() == [1, 0, 1]
    with pytest.raises(ValueError, match=r"channel 'ch2' at step 1: input 2.0 is outside"):
        three.step([0.0, 0.0, 2.0])


@pytest.mark.parametrize("channels", [(), []])
def test_no_channel_names_raise(channels):
    with pytest.raises(ValueError, match=r"^DeltaModulator: at least one channel is needed$"):
        DeltaModulator(channels)


def test_step_counter_and_output_type():
    """``k`` counts the steps taken (it names the step in error messages); the commands are int8, in the
    streaming and in the batch form, for one or several channels (the docstrings promise int8)."""
    dm = DeltaModulator(channels=("heat",))
    for k in range(5):
        assert dm.k == k
        out = dm.step(0.3)
        assert out.dtype == np.int8 and out.shape == (1,)
    assert dm.k == 5
    with pytest.raises(ValueError, match="channel 'heat' at step 5"):
        dm.step(-1.0)
    assert delta_modulate([0.3, 0.7]).dtype == np.int8
    assert delta_modulate(np.full((3, 2), 0.5)).dtype == np.int8
