"""Correspondence: gate, characteristics, ambiguity left unmatched, counts."""
import numpy as np

from mobi_worldmodel.correspond import CHI2_2_95, CorrespondSettings, Edge, correspond


def E(x, y, pol=1, gl=80.0, gr=140.0, key=None, s=0.01):
    return Edge(np.array([x, y]), np.eye(2) * s ** 2, pol, gl, gr, gr - gl, key)


def test_gate_is_chi2_2_95():
    assert abs(CHI2_2_95 - 5.991) < 1e-3
    s = 0.01
    # combined sigma sqrt(2) s per axis: d2 = dx² / (2 s²)
    inside = np.sqrt(5.9 * 2) * s
    outside = np.sqrt(6.1 * 2) * s
    assert correspond([E(0, 0, key="a")], [E(inside, 0)]).status == ["matched"]
    assert correspond([E(0, 0, key="a")], [E(outside, 0)]).status == ["new"]


def test_characteristics_must_agree():
    p = [E(0, 0, key="a")]
    assert correspond(p, [E(0, 0, pol=-1, gl=140, gr=80)]).status == ["new"]
    assert correspond(p, [E(0, 0, gl=120)]).status == ["new"]
    r = correspond(p, [E(0, 0, gl=90)])
    assert r.status == ["matched"] and r.assign == ["a"]


def test_ambiguous_matches_are_left_unmatched_and_counted():
    # two predictions inside one observation's gate
    r = correspond([E(0, 0, key="a"), E(0.005, 0, key="b")], [E(0.002, 0), E(1, 1)])
    assert r.status == ["rejected", "new"] and r.assign == [None, None]
    assert r.counts() == {"matched": 0, "new": 1, "rejected": 1}
    # two observations claiming one prediction
    r = correspond([E(0, 0, key="a")], [E(0.002, 0), E(-0.002, 0)])
    assert r.status == ["rejected", "rejected"]
    # characteristics separate two close edges (a door jamb and its recess 7 cm behind)
    pj = [E(0, 0, gl=80, gr=140, key="jamb"), E(0, 0.07, gl=85, gr=95, key="recess")]
    r = correspond(pj, [E(0.01, 0.03, gl=82, gr=141, s=0.03), E(0.0, 0.05, gl=86, gr=93, s=0.03)],
                   CorrespondSettings(grey_tol=15, contrast_tol=15))
    assert r.assign == ["jamb", "recess"]
