"""Relational frames (paper §3, Fig 4): the "stretchy" map. Pure module: numpy only.

A frame F_i is created at each stop; F_0 is ``map``. F_i is linked to F_{i-1} by the uncertain
relation T_{i-1,i} = (x, y, phi) (3,) [m, m, rad] with covariance (3, 3) (from ``base/new_frame``;
later replaced by the merged estimate). Every reading (a 2-D point with 2x2 covariance, paper eq 6)
is attached to the frame it was taken in and never re-expressed in storage.

Queries compound the links (SCIENCE.md §1, :mod:`mobi_common.se2`); links are independent, so
T_ik (i < k) = T_{i,i+1} ⊕ ... ⊕ T_{k-1,k} with C = J1 C J1ᵀ + J2 C_link J2ᵀ at each step, and
T_ki = ⊖T_ik. :meth:`FrameGraph.relation_via_map` gives the same by tail to tail from the map
(T_ik = (⊖T_0i) ⊕ T_0k, with the cross-covariance of the shared links).

A point p (2,) of frame j expressed in frame k: p_k = T_kj ⊕ p, the point transform::

    g(T, p) = R(phi) p + t,   dg/dT = [[1, 0, -(R p)_y], [0, 1, (R p)_x]],   dg/dp = R(phi)
    C_k = G_T C_kj G_Tᵀ + R C_p Rᵀ

and its inverse (a map point seen from a pose), the measurement model of the merge::

    h(X, p) = R(phi)ᵀ (p - t),   dh/dX = [-R(phi)ᵀ | (h_y, -h_x)ᵀ],   dh/dp = R(phi)ᵀ
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np

from mobi_common import se2

__all__ = [
    "rot", "transform_point", "transform_point_jacobians", "observe_point", "observe_point_jacobians",
    "Reading", "FrameGraph",
]


def rot(phi: float) -> np.ndarray:
    """R(phi) (2, 2)."""
    c, s = np.cos(phi), np.sin(phi)
    return np.array([[c, -s], [s, c]])


def transform_point(T, p) -> np.ndarray:
    """g(T, p) = R(phi) p + t: point p (2,) of the child frame in the parent frame of T (3,)."""
    T = np.asarray(T, dtype=float)
    return rot(T[2]) @ np.asarray(p, dtype=float) + T[:2]


def transform_point_jacobians(T, p) -> Tuple[np.ndarray, np.ndarray]:
    """(dg/dT (2, 3), dg/dp (2, 2)) of :func:`transform_point`."""
    R = rot(float(T[2]))
    rp = R @ np.asarray(p, dtype=float)
    return np.array([[1.0, 0.0, -rp[1]], [0.0, 1.0, rp[0]]]), R


def observe_point(X, p) -> np.ndarray:
    """h(X, p) = R(phi)ᵀ (p - t): point p (2,) of the parent frame seen from pose X (3,) in it."""
    X = np.asarray(X, dtype=float)
    return rot(X[2]).T @ (np.asarray(p, dtype=float) - X[:2])


def observe_point_jacobians(X, p) -> Tuple[np.ndarray, np.ndarray]:
    """(dh/dX (2, 3), dh/dp (2, 2)) of :func:`observe_point` (SCIENCE.md §8)."""
    Rt = rot(float(X[2])).T
    q = Rt @ (np.asarray(p, dtype=float) - np.asarray(X[:2], dtype=float))
    return np.column_stack([-Rt, [q[1], -q[0]]]), Rt


@dataclass
class Reading:
    """A sensed point S_j attached to frame ``frame``: xy (2,) [m] and cov (2, 2) [m²] in that frame."""

    id: int
    frame: int
    xy: np.ndarray
    cov: np.ndarray
    attrs: dict = field(default_factory=dict)


class FrameGraph:
    """Frames F_0 (map) .. F_n linked by uncertain transforms, with readings attached (paper Fig 4)."""

    def __init__(self, map_name: str = "map"):
        self.names: List[str] = [map_name]
        self.links: List[Tuple[np.ndarray, np.ndarray]] = []      # links[i-1] = T_{i-1,i}
        self.readings: Dict[int, Reading] = {}
        self._next_id = 0

    def __len__(self) -> int:
        return len(self.names)

    def add_frame(self, T, C, name: Optional[str] = None) -> int:
        """Append F_n linked to F_{n-1} by T (3,) with covariance C (3, 3); returns n."""
        T = np.array(T, dtype=float).reshape(3)
        C = np.array(C, dtype=float).reshape(3, 3)
        if not np.allclose(C, C.T, atol=1e-15) or np.any(np.linalg.eigvalsh(se2.symmetrize(C)) < -1e-15):
            raise ValueError("FrameGraph.add_frame: covariance must be symmetric positive semi-definite")
        T[2] = se2.wrap(T[2])
        self.links.append((T, C))
        self.names.append(name or f"F_{len(self.names)}")
        return len(self.names) - 1

    def set_link(self, i: int, T, C) -> None:
        """Replace T_{i-1,i} (e.g. by the merged estimate)."""
        if not 1 <= i < len(self.names):
            raise IndexError(f"FrameGraph: no link into frame {i}")
        self.links[i - 1] = (np.array(T, dtype=float).reshape(3), np.array(C, dtype=float).reshape(3, 3))

    def add_reading(self, frame: int, xy, cov, **attrs) -> int:
        """Attach a point reading to ``frame``; returns its id."""
        if not 0 <= frame < len(self.names):
            raise IndexError(f"FrameGraph: no frame {frame}")
        rid = self._next_id
        self._next_id += 1
        self.readings[rid] = Reading(rid, frame, np.array(xy, dtype=float).reshape(2),
                                     np.array(cov, dtype=float).reshape(2, 2), dict(attrs))
        return rid

    def relation(self, i: int, k: int) -> Tuple[np.ndarray, np.ndarray]:
        """T_ik (frame k in frame i) and its covariance by compounding (k > i) or inversion (k < i)."""
        n = len(self.names)
        if not (0 <= i < n and 0 <= k < n):
            raise IndexError(f"FrameGraph: frames {i}, {k} out of range 0..{n - 1}")
        if k < i:
            T, C = self.relation(k, i)
            return se2.inverse_cov(T, C)
        T, C = np.zeros(3), np.zeros((3, 3))
        for m in range(i, k):
            T, C = se2.compose_cov(T, C, *self.links[m])
        return T, C

    def relation_via_map(self, i: int, k: int) -> Tuple[np.ndarray, np.ndarray]:
        """T_ik by tail to tail from the map: (⊖T_0i) ⊕ T_0k with cov(T_0i, T_0k) of the shared links.

        For i <= k, T_0k = T_0i ⊕ T_ik, so cov(T_0i, T_0k) = C_0i J1(T_0i, T_ik)ᵀ.
        """
        T0i, C0i = self.relation(0, i)
        T0k, C0k = self.relation(0, k)
        a, b = (i, k) if i <= k else (k, i)
        Ta, Ca = self.relation(0, a)
        Tab, _ = self.relation(a, b)
        j1, _ = se2.compose_jacobians(Ta, Tab)
        cross_ab = Ca @ j1.T                      # cov(T_0a, T_0b)
        cross = cross_ab if i <= k else cross_ab.T
        return se2.tail_to_tail(T0i, C0i, T0k, C0k, cross)

    def point_in_frame(self, reading_id: int, k: int) -> Tuple[np.ndarray, np.ndarray]:
        """Reading ``reading_id`` expressed in frame k: (xy (2,), cov (2, 2)) = T_kj ⊕ p."""
        r = self.readings[reading_id]
        T, C = self.relation(k, r.frame)
        gT, gp = transform_point_jacobians(T, r.xy)
        cov = gT @ C @ gT.T + gp @ r.cov @ gp.T
        return transform_point(T, r.xy), 0.5 * (cov + cov.T)

    def readings_of(self, frame: int) -> List[Reading]:
        return [r for r in self.readings.values() if r.frame == frame]
