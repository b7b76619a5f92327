"""Uncertain planar transforms (Smith & Cheeseman; SCIENCE.md §1). Pure module: numpy only.

A pose / relation is ``x = (x, y, phi)``: shape (3,) [m, m, rad]; ``x_ij`` is frame j expressed in
frame i (origin of j in i, heading of j in i). Covariances are (3, 3) over (x, y, phi) [m², m·rad,
rad²]. Angles are wrapped to (-pi, pi].

Compounding (head to tail) ``x3 = x1 ⊕ x2``::

    x3 = x1 + x2 cos(phi1) - y2 sin(phi1)
    y3 = y1 + x2 sin(phi1) + y2 cos(phi1)
    phi3 = wrap(phi1 + phi2)

    J1 = d x3 / d x1 = [[1, 0, -(y3 - y1)], [0, 1, x3 - x1], [0, 0, 1]]
    J2 = d x3 / d x2 = [[c1, -s1, 0], [s1, c1, 0], [0, 0, 1]]
    C3 = J1 C1 J1ᵀ + J2 C2 J2ᵀ + J1 C12 J2ᵀ + J2 C12ᵀ J1ᵀ        (C12 = cov(x1, x2))

Inverse ``x' = ⊖x``::

    x' = -x cos(phi) - y sin(phi),  y' = x sin(phi) - y cos(phi),  phi' = -phi
    J⊖ = [[-c, -s, y'], [s, -c, -x'], [0, 0, -1]],   C' = J⊖ C J⊖ᵀ

Tail to tail ``x_jk = (⊖x_ij) ⊕ x_ik``; merging two estimates of one quantity (Kalman)::

    K = C1 (C1 + C2)⁻¹,   x = x1 + K wrap(x2 - x1),   C = C1 - K C1
"""
from __future__ import annotations

import math
from typing import Optional, Tuple

import numpy as np

__all__ = [
    "wrap", "compose", "compose_jacobians", "inverse", "inverse_jacobian",
    "compose_cov", "inverse_cov", "tail_to_tail", "tail_to_tail_jacobians", "merge",
    "difference", "symmetrize", "relative_cov",
]

TWO_PI = 2.0 * math.pi


def wrap(a):
    """Wrap angle(s) [rad] to (-pi, pi]; scalars give a float, arrays an array of the same shape."""
    w = math.pi - np.mod(math.pi - np.asarray(a, dtype=float), TWO_PI)
    return float(w) if np.ndim(w) == 0 else w


def _pose(x, name="pose") -> np.ndarray:
    p = np.asarray(x, dtype=float)
    if p.shape[-1:] != (3,):
        raise ValueError(f"se2: {name} must have shape (..., 3), got {p.shape}")
    return p


def _cov(c, name="covariance") -> np.ndarray:
    m = np.asarray(c, dtype=float)
    if m.shape != (3, 3):
        raise ValueError(f"se2: {name} must have shape (3, 3), got {m.shape}")
    return m


def symmetrize(c: np.ndarray) -> np.ndarray:
    """(C + Cᵀ)/2: removes round-off asymmetry."""
    return 0.5 * (c + c.T)


def compose(x1, x2) -> np.ndarray:
    """x1 ⊕ x2, (..., 3) broadcasting over leading axes; heading wrapped to (-pi, pi]."""
    a, b = _pose(x1, "x1"), _pose(x2, "x2")
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 0] + b[..., 0] * c - b[..., 1] * s
    out[..., 1] = a[..., 1] + b[..., 0] * s + b[..., 1] * c
    out[..., 2] = wrap(a[..., 2] + b[..., 2])
    return out


def compose_jacobians(x1, x2) -> Tuple[np.ndarray, np.ndarray]:
    """(J1, J2), each (3, 3): partial derivatives of x1 ⊕ x2 with respect to x1 and x2."""
    a, b = _pose(x1, "x1"), _pose(x2, "x2")
    c, s = math.cos(a[2]), math.sin(a[2])
    dx = b[0] * c - b[1] * s          # x3 - x1
    dy = b[0] * s + b[1] * c          # y3 - y1
    j1 = np.array([[1.0, 0.0, -dy], [0.0, 1.0, dx], [0.0, 0.0, 1.0]])
    j2 = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return j1, j2


def inverse(x) -> np.ndarray:
    """⊖x, (..., 3): the relation read backwards (x_ji from x_ij)."""
    p = _pose(x)
    c, s = np.cos(p[..., 2]), np.sin(p[..., 2])
    out = np.empty(p.shape)
    out[..., 0] = -p[..., 0] * c - p[..., 1] * s
    out[..., 1] = p[..., 0] * s - p[..., 1] * c
    out[..., 2] = wrap(-p[..., 2])
    return out


def inverse_jacobian(x) -> np.ndarray:
    """J⊖ (3, 3) = d(⊖x)/dx = [[-c, -s, y'], [s, -c, -x'], [0, 0, -1]] with (x', y') = ⊖x."""
    p = _pose(x)
    c, s = math.cos(p[2]), math.sin(p[2])
    xi = -p[0] * c - p[1] * s
    yi = p[0] * s - p[1] * c
    return np.array([[-c, -s, yi], [s, -c, -xi], [0.0, 0.0, -1.0]])


def compose_cov(x1, c1, x2, c2, c12: Optional[np.ndarray] = None) -> Tuple[np.ndarray, np.ndarray]:
    """(x1 ⊕ x2, C3) with C3 = J1 C1 J1ᵀ + J2 C2 J2ᵀ (+ J1 C12 J2ᵀ + J2 C12ᵀ J1ᵀ).

    ``c12`` (3, 3) is cov(x1, x2) (rows x1, columns x2); None = independent.
    """
    c1, c2 = _cov(c1, "c1"), _cov(c2, "c2")
    j1, j2 = compose_jacobians(x1, x2)
    c3 = j1 @ c1 @ j1.T + j2 @ c2 @ j2.T
    if c12 is not None:
        cross = j1 @ _cov(c12, "c12") @ j2.T
        c3 = c3 + cross + cross.T
    return compose(x1, x2), symmetrize(c3)


def inverse_cov(x, c) -> Tuple[np.ndarray, np.ndarray]:
    """(⊖x, J⊖ C J⊖ᵀ)."""
    j = inverse_jacobian(x)
    return inverse(x), symmetrize(j @ _cov(c) @ j.T)


def tail_to_tail_jacobians(x_ij, x_ik) -> Tuple[np.ndarray, np.ndarray]:
    """(Jij, Jik), (3, 3) each: derivatives of x_jk = (⊖x_ij) ⊕ x_ik w.r.t. x_ij and x_ik.

    Chain rule: Jij = J1(⊖x_ij, x_ik) · J⊖(x_ij), Jik = J2(⊖x_ij, x_ik).
    """
    inv = inverse(x_ij)
    j1, j2 = compose_jacobians(inv, x_ik)
    return j1 @ inverse_jacobian(x_ij), j2


def tail_to_tail(x_ij, c_ij, x_ik, c_ik, c_ij_ik: Optional[np.ndarray] = None
                 ) -> Tuple[np.ndarray, np.ndarray]:
    """x_jk = (⊖x_ij) ⊕ x_ik with covariance (frames j and k both known from frame i).

    C_jk = Jij C_ij Jijᵀ + Jik C_ik Jikᵀ (+ Jij C_ij,ik Jikᵀ + its transpose), ``c_ij_ik`` = cov(x_ij, x_ik).
    """
    jij, jik = tail_to_tail_jacobians(x_ij, x_ik)
    c = jij @ _cov(c_ij, "c_ij") @ jij.T + jik @ _cov(c_ik, "c_ik") @ jik.T
    if c_ij_ik is not None:
        cross = jij @ _cov(c_ij_ik, "c_ij_ik") @ jik.T
        c = c + cross + cross.T
    return compose(inverse(x_ij), x_ik), symmetrize(c)


def relative_cov(x_i, c_i, c_now, floor: float = 0.0) -> np.ndarray:
    """Covariance (3, 3) of the motion since pose ``x_i`` of one growing estimate (odometry:
    covariance ``c_i`` there, ``c_now`` now), in the frame of ``x_i``: (c_now - c_i) rotated into
    it, its eigenvalues clipped to at least ``floor`` (positive semi-definite)."""
    c, s = math.cos(float(x_i[2])), math.sin(float(x_i[2]))
    r = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    d = r @ (_cov(c_now, "c_now") - _cov(c_i, "c_i")) @ r.T
    w, v = np.linalg.eigh(symmetrize(d))
    return (v * np.maximum(w, floor)) @ v.T


def difference(x2, x1) -> np.ndarray:
    """Componentwise x2 - x1 with the angle wrapped: the innovation used by :func:`merge` and NEES."""
    d = _pose(x2, "x2") - _pose(x1, "x1")
    d = np.array(d, dtype=float)
    d[..., 2] = wrap(d[..., 2])
    return d


def merge(x1, c1, x2, c2) -> Tuple[np.ndarray, np.ndarray]:
    """Kalman fusion of two independent estimates (x1, C1), (x2, C2) of the same pose.

    K = C1 (C1 + C2)⁻¹; x = x1 + K wrap(x2 - x1) (heading wrapped); C = C1 - K C1 (symmetrized).
    Raises ValueError when C1 + C2 is singular.
    """
    c1, c2 = _cov(c1, "c1"), _cov(c2, "c2")
    s = c1 + c2
    try:
        k = np.linalg.solve(s.T, c1.T).T      # C1 S⁻¹ without forming S⁻¹
    except np.linalg.LinAlgError:
        raise ValueError("se2.merge: C1 + C2 is singular") from None
    x = _pose(x1, "x1") + k @ difference(x2, x1)
    x = np.array(x, dtype=float)
    x[2] = wrap(x[2])
    return x, symmetrize(c1 - k @ c1)
