"""``flight.track`` (the position loop, per axis in plain Python) gives what its numpy form gave,
bit for bit: NaN targets and feed-forwards, infinities (``nan_to_num``'s largest float), −0.0."""
from __future__ import annotations

import warnings

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_vehicle.flight import POS_GAIN_XY_1_S, POS_GAIN_Z_1_S, track


def _numpy_track(target_pos, ff_vel, pos):
    gains = np.array([POS_GAIN_XY_1_S, POS_GAIN_XY_1_S, POS_GAIN_Z_1_S])
    p_term = np.where(np.isnan(target_pos), 0.0, gains * (np.nan_to_num(target_pos) - pos))
    v_term = np.where(np.isnan(ff_vel), 0.0, np.nan_to_num(ff_vel))
    return p_term + v_term


_value = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                   st.sampled_from([0.0, -0.0, np.nan, np.inf, -np.inf, 5e-324, 1.7e308]))
_vec = st.lists(_value, min_size=3, max_size=3).map(lambda v: np.array(v, float))


@settings(max_examples=3000, deadline=None)
@given(_vec, _vec, _vec)
def test_track_is_its_numpy_form_to_the_bit(target, ff, pos):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # inf - inf in the numpy form
        want = _numpy_track(target, ff, pos)
    got = track(target, ff, pos)
    assert got.dtype == np.float64 and got.shape == (3,)
    assert np.array_equal(got.view(np.uint64), want.view(np.uint64)), (target, ff, pos, got, want)


def test_track_commands_the_axes_it_has_targets_for():
    got = track(np.array([10.0, np.nan, 5.0]), np.array([np.nan, 2.0, np.nan]), np.array([4.0, 0.0, 6.0]))
    assert np.allclose(got, [POS_GAIN_XY_1_S * 6.0, 2.0, POS_GAIN_Z_1_S * -1.0])
