"""Correspondence of vertical edges across views (paper §5). Pure module: numpy only.

Two edges may be the same vertical when (1) their characteristics agree -- same polarity (sign of
grey right minus grey left in the image; a wall face is seen from the same side from every stop of
a hallway, so the order is kept), grey levels either side within ``grey_tol``, contrast within
``contrast_tol`` -- and (2) the observed position z (2,) with covariance R falls inside the
Mahalanobis gate of the prediction (ẑ, Ĉ) (the earlier estimate carried into this frame through
the uncertain motion)::

    d² = (z - ẑ)ᵀ (Ĉ + R)⁻¹ (z - ẑ) <= chi2_2(0.95) = 5.991

An observation with one candidate that is no other observation's candidate is matched; one with
no candidate is new; every observation of an ambiguous group (two candidates, or a candidate two
observations claim) is left unmatched and counted as rejected (it starts a new once-seen point).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence

import numpy as np

__all__ = ["CorrespondSettings", "Edge", "Correspondence", "characteristics_agree", "correspond", "correspond_tiers"]

CHI2_2_95 = 5.991464547107979


@dataclass(frozen=True)
class CorrespondSettings:
    """Correspondence of vertical edges."""

    gate: float = field(default=CHI2_2_95, metadata={"description": "Mahalanobis gate on d² (chi2_2 95 %)"})
    grey_tol: float = field(default=18.0, metadata={"description": "largest grey-level difference either side [0..255]"})
    contrast_tol: float = field(default=18.0, metadata={"description": "largest contrast difference [grey levels]"})

    def __post_init__(self):
        if not (self.gate > 0 and self.grey_tol >= 0 and self.contrast_tol >= 0):
            raise ValueError(f"bad CorrespondSettings {self}")


@dataclass
class Edge:
    """A located edge: mean (2,) [m], cov (2, 2) [m²] in the frame of the comparison, characteristics."""

    mean: np.ndarray
    cov: np.ndarray
    polarity: int
    grey_left: float
    grey_right: float
    contrast: float
    key: object = None          # the track / point id of a prediction


@dataclass
class Correspondence:
    """Result for one view: ``assign[i]`` = the matched prediction's key or None; ``status[i]`` in
    {"matched", "new", "rejected"}; ``d2[i]`` the matched d² (nan otherwise)."""

    assign: List[Optional[object]]
    status: List[str]
    d2: List[float]
    n_characteristic_fail: int = 0       # pairs inside the gate whose characteristics disagree

    def counts(self) -> Dict[str, int]:
        return {k: sum(s == k for s in self.status) for k in ("matched", "new", "rejected")}


def characteristics_agree(a: Edge, b: Edge, s: CorrespondSettings) -> bool:
    """Same polarity, grey either side within grey_tol, contrast within contrast_tol."""
    return (int(a.polarity) == int(b.polarity) and abs(a.grey_left - b.grey_left) <= s.grey_tol
            and abs(a.grey_right - b.grey_right) <= s.grey_tol and abs(a.contrast - b.contrast) <= s.contrast_tol)


def mahalanobis2(a: Edge, b: Edge) -> float:
    """(a - b)ᵀ (C_a + C_b)⁻¹ (a - b)."""
    d = np.asarray(a.mean, float) - np.asarray(b.mean, float)
    return float(d @ np.linalg.solve(np.asarray(a.cov) + np.asarray(b.cov), d))


def correspond(predicted: Sequence[Edge], observed: Sequence[Edge],
               settings: CorrespondSettings = CorrespondSettings()) -> Correspondence:
    """Match ``observed`` edges of one view to ``predicted`` ones (keys in ``Edge.key``)."""
    s = settings
    cands: List[List[int]] = []
    d2s: List[Dict[int, float]] = []
    n_char = 0
    for o in observed:
        c, dd = [], {}
        for j, p in enumerate(predicted):
            d2 = mahalanobis2(o, p)
            if d2 > s.gate:
                continue
            if not characteristics_agree(o, p, s):
                n_char += 1
                continue
            c.append(j)
            dd[j] = d2
        cands.append(c)
        d2s.append(dd)
    claims: Dict[int, int] = {}
    for c in cands:
        for j in c:
            claims[j] = claims.get(j, 0) + 1
    assign, status, d2 = [], [], []
    for c, dd in zip(cands, d2s):
        if not c:
            assign.append(None), status.append("new"), d2.append(float("nan"))
        elif len(c) == 1 and claims[c[0]] == 1:
            assign.append(predicted[c[0]].key), status.append("matched"), d2.append(dd[c[0]])
        else:
            assign.append(None), status.append("rejected"), d2.append(float("nan"))
    return Correspondence(assign, status, d2, n_char)


def correspond_tiers(tiers: Sequence[Sequence[Edge]], observed: Sequence[Edge],
                     settings: CorrespondSettings = CorrespondSettings()) -> Correspondence:
    """:func:`correspond` against ``tiers[0]``; the observations left "new" (no candidate) are
    matched against ``tiers[1]`` (without the keys already matched), and so on."""
    out = correspond(tiers[0] if tiers else [], observed, settings)
    for tier in tiers[1:]:
        left = [a for a, st in enumerate(out.status) if st == "new"]
        if not left or not tier:
            continue
        taken = {k for k in out.assign if k is not None}
        more = correspond([p for p in tier if p.key not in taken], [observed[a] for a in left], settings)
        out.n_characteristic_fail += more.n_characteristic_fail
        for a, k, st, d2 in zip(left, more.assign, more.status, more.d2):
            out.assign[a], out.status[a], out.d2[a] = k, st, d2
    return out
