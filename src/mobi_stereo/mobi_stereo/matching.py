"""Correspondence of vertical edges along the rows of a rectified (level) pair. Pure numpy.

Constraints, in order:
* epipolar: the pair is rectified, so an edge's run in the left image must overlap its partner's
  rows; in a 2.5-D world an edge runs from ceiling to floor at its depth Z, so the two runs have
  the same extent up to the detector's noise (``row_tolerance`` + ``row_tolerance_frac`` * length);
* disparity range: D = x_l - x_r in [2 d f / max_depth, 2 d f / min_depth];
* polarity equal;
* score: sum of normalised differences of vertical extent, contrast and the grey level either
  side (the foreground side weighs fully, the other by ``background_weight``: at an occluding
  edge the background differs between the eyes); a pair costs at most ``max_cost``;
* uniqueness: mutual best match, and the runner-up (either way) must cost ``ambiguity_margin``
  more: an ambiguous edge is dropped, not guessed;
* ordering: matches are sorted by x_l; matches that invert the order of x_r are removed, the one
  with most inversions (then the higher cost) first.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .edges import Edges


@dataclass(frozen=True)
class MatchSettings:
    min_depth: float = field(default=0.5, metadata={"description": "nearest depth searched [m]"})
    max_depth: float = field(default=15.0, metadata={"description": "farthest depth searched [m]"})
    row_tolerance: float = field(default=4.0, metadata={"description": "extent tolerance [rows]"})
    row_tolerance_frac: float = field(default=0.05, metadata={"description": "extent tolerance per row of run length"})
    contrast_tolerance: float = field(default=4.0, metadata={"description": "contrast tolerance [grey]"})
    contrast_tolerance_frac: float = field(default=0.15, metadata={"description": "contrast tolerance per grey of contrast"})
    grey_tolerance: float = field(default=6.0, metadata={"description": "grey-level tolerance either side [grey]"})
    background_weight: float = field(default=0.2, metadata={"description": "weight of the worse-matching side's grey"})
    max_cost: float = field(default=3.0, metadata={"description": "largest accepted matching cost"})
    ambiguity_margin: float = field(default=0.5, metadata={"description": "runner-up must cost this much more"})

    def __post_init__(self):
        if not 0 < self.min_depth < self.max_depth:
            raise ValueError(f"need 0 < min_depth < max_depth, got {self.min_depth}, {self.max_depth}")
        for k in ("row_tolerance", "contrast_tolerance", "grey_tolerance", "max_cost"):
            if not getattr(self, k) > 0:
                raise ValueError(f"{k} must be > 0")
        if self.ambiguity_margin < 0 or self.background_weight < 0:
            raise ValueError("ambiguity_margin and background_weight must be >= 0")


def cost_matrix(L: Edges, R: Edges, f: float, d: float, settings: MatchSettings, height: int) -> np.ndarray:
    """(nL, nR) matching cost, inf where a constraint forbids the pair. Columns in the same frame."""
    s = settings
    if len(L) == 0 or len(R) == 0:
        return np.full((len(L), len(R)), np.inf)
    D = L.column[:, None] - R.column[None, :]
    dmin, dmax = 2.0 * d * f / s.max_depth, 2.0 * d * f / s.min_depth
    ok = (D >= dmin) & (D <= dmax) & (L.polarity[:, None] == R.polarity[None, :])
    ok &= (L.row_top[:, None] <= R.row_bottom[None, :]) & (R.row_top[None, :] <= L.row_bottom[:, None])
    lenL = L.row_bottom - L.row_top
    lenR = R.row_bottom - R.row_top
    tol = s.row_tolerance + s.row_tolerance_frac * np.maximum(lenL[:, None], lenR[None, :])
    # a run clipped by the image top/bottom (or the valid area) in both images says nothing there
    top_clip = (L.row_top[:, None] <= 1) & (R.row_top[None, :] <= 1)
    bot_clip = (L.row_bottom[:, None] >= height - 2) & (R.row_bottom[None, :] >= height - 2)
    dt = np.where(top_clip, 0.0, np.abs(L.row_top[:, None] - R.row_top[None, :]))
    db = np.where(bot_clip, 0.0, np.abs(L.row_bottom[:, None] - R.row_bottom[None, :]))
    c_ext = (dt + db) / (2.0 * tol)
    cmax = np.maximum(np.abs(L.contrast)[:, None], np.abs(R.contrast)[None, :])
    c_con = np.abs(L.contrast[:, None] - R.contrast[None, :]) / (s.contrast_tolerance + s.contrast_tolerance_frac * cmax)
    dgl = np.abs(L.grey_left[:, None] - R.grey_left[None, :])
    dgr = np.abs(L.grey_right[:, None] - R.grey_right[None, :])
    c_grey = (np.minimum(dgl, dgr) + s.background_weight * np.maximum(dgl, dgr)) / s.grey_tolerance
    cost = c_ext + c_con + c_grey
    cost[~ok] = np.inf
    cost[cost > s.max_cost] = np.inf
    return cost


def _ordering(pairs: list[tuple[int, int, float]], L: Edges, R: Edges) -> list[tuple[int, int, float]]:
    pairs = sorted(pairs, key=lambda p: L.column[p[0]])
    while len(pairs) > 1:
        xr = np.array([R.column[p[1]] for p in pairs])
        inv = (xr[:, None] > xr[None, :]) & (np.arange(len(xr))[:, None] < np.arange(len(xr))[None, :])
        counts = inv.sum(axis=0) + inv.sum(axis=1)
        if counts.max() == 0:
            break
        worst = max(range(len(pairs)), key=lambda k: (counts[k], pairs[k][2]))
        pairs.pop(worst)
    return pairs


def match_edges(L: Edges, R: Edges, f: float, d: float, settings: MatchSettings = MatchSettings(),
                height: int = 480) -> list[tuple[int, int, float]]:
    """Matches (i_left, j_right, cost) under the constraints of the module docstring."""
    C = cost_matrix(L, R, f, d, settings, height)
    if C.size == 0:
        return []
    m = settings.ambiguity_margin
    pairs = []
    for i in range(C.shape[0]):
        row = C[i]
        j = int(np.argmin(row))
        c = row[j]
        if not np.isfinite(c):
            continue
        col = C[:, j]
        if int(np.argmin(col)) != i:
            continue
        r2 = np.partition(row, 1)[1] if len(row) > 1 else np.inf
        c2 = np.partition(col, 1)[1] if len(col) > 1 else np.inf
        if r2 - c < m or c2 - c < m:
            continue
        pairs.append((i, j, float(c)))
    return _ordering(pairs, L, R)
