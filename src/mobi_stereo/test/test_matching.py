"""Correspondence constraints: disparity range, polarity, extent, uniqueness/ambiguity, ordering."""
import numpy as np
import pytest

from mobi_stereo.edges import Edges
from mobi_stereo.matching import MatchSettings, cost_matrix, match_edges

F, D = 500.0, 0.15


def edges(cols, pol=None, top=None, bottom=None, contrast=None, gl=None, gr=None):
    n = len(cols)
    pol = np.ones(n, np.int8) if pol is None else np.array(pol, np.int8)
    contrast = np.where(pol > 0, 40.0, -40.0) if contrast is None else np.array(contrast, float)
    gl = np.full(n, 100.0) if gl is None else np.array(gl, float)
    gr = gl + contrast if gr is None else np.array(gr, float)
    return Edges(column=np.array(cols, float), sigma=np.full(n, 0.1),
                 row_top=np.full(n, 150.0) if top is None else np.array(top, float),
                 row_bottom=np.full(n, 350.0) if bottom is None else np.array(bottom, float),
                 polarity=pol, contrast=contrast, grey_left=gl, grey_right=gr,
                 strength=np.abs(contrast) / 2, crowded=np.zeros(n, bool))


def test_correct_pairs_are_found():
    # depth 3 m: disparity 2 d f / Z = 50 px; 5 m: 30 px
    L = edges([200.0, 300.0, 420.0], pol=[1, -1, 1], top=[150, 190, 150], bottom=[350, 310, 350],
              contrast=[40.0, -40.0, 20.0])
    R = edges([150.0, 270.0, 370.0], pol=[1, -1, 1], top=[150, 190, 150], bottom=[350, 310, 350],
              contrast=[40.0, -40.0, 20.0])
    assert [(i, j) for i, j, _ in match_edges(L, R, F, D)] == [(0, 0), (1, 1), (2, 2)]


def test_disparity_range_and_polarity_and_extent_constraints():
    s = MatchSettings(min_depth=1.0, max_depth=10.0)        # D in [15, 150] px
    L = edges([300.0])
    assert match_edges(L, edges([290.0]), F, D, s) == []   # D = 10: farther than max_depth
    assert match_edges(L, edges([140.0]), F, D, s) == []   # D = 160: nearer than min_depth
    assert match_edges(L, edges([260.0], pol=[-1]), F, D, s) == []
    # same place but a run of very different extent (another depth in a 2.5-D world)
    assert match_edges(L, edges([260.0], top=[60], bottom=[440]), F, D, s) == []
    assert len(match_edges(L, edges([260.0]), F, D, s)) == 1
    C = cost_matrix(L, edges([260.0, 140.0]), F, D, s, 480)
    assert np.isfinite(C[0, 0]) and np.isinf(C[0, 1])


def test_ambiguous_match_is_dropped_not_guessed():
    L = edges([300.0])
    R = edges([260.0, 240.0])                               # two identical candidates in range
    assert match_edges(L, R, F, D) == []
    # one of them clearly different (contrast): the match is unambiguous again
    R2 = edges([260.0, 240.0], contrast=[40.0, 15.0])
    assert [(i, j) for i, j, _ in match_edges(L, R2, F, D)] == [(0, 0)]


def test_uniqueness_each_right_edge_used_once():
    L = edges([300.0, 302.0], contrast=[40.0, 39.0])
    R = edges([260.0], contrast=[40.0])
    m = match_edges(L, R, F, D, MatchSettings(ambiguity_margin=0.0))
    assert len(m) == 1 and m[0][0] == 0


def test_ordering_constraint_removes_crossing_matches():
    L = edges([200.0, 240.0, 300.0], contrast=[40.0, 20.0, -30.0], pol=[1, 1, -1])
    R = edges([160.0, 150.0, 260.0], contrast=[40.0, 20.0, -30.0], pol=[1, 1, -1])
    # by characteristics L1 <-> R1 and L0 <-> R0, but x_r order 160 > 150 crosses x_l order 200 < 240
    m = match_edges(L, R, F, D)
    pairs = [(i, j) for i, j, _ in m]
    assert (2, 2) in pairs and len(pairs) == 2
    xr = [R.column[j] for _, j in sorted(pairs)]
    assert xr == sorted(xr)


def test_bad_settings():
    with pytest.raises(ValueError):
        MatchSettings(min_depth=5.0, max_depth=2.0)
    with pytest.raises(ValueError):
        MatchSettings(max_cost=0.0)
