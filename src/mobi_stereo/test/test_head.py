"""The head angles at a pair's stamp (mobi_stereo.head), which the stereo node and the offboard
replay share."""
import pytest

from mobi_stereo.head import head_at

S = [(0, 0.0, 0.0), (50_000_000, 0.1, -0.2), (400_000_000, 0.5, 0.0)]


def test_between_two_near_states_it_interpolates():
    assert head_at(S, 25_000_000, 0.2) == pytest.approx((0.05, -0.1))


def test_across_a_wide_gap_it_takes_the_nearest_state_within_the_tolerance():
    # 50 ms .. 400 ms is more than 2 x 0.1 s apart: no interpolation; 120 ms is 70 ms from 50 ms
    assert head_at(S, 120_000_000, 0.1) == (0.1, -0.2)
    assert head_at(S, 225_000_000, 0.1) is None


def test_no_state_near_enough_or_none_at_all():
    assert head_at(S, 10 ** 12, 0.2) is None
    assert head_at([], 0, 0.2) is None
