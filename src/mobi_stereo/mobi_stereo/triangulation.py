"""Triangulation of matched vertical edges and their covariance (SCIENCE.md section 7). Pure numpy.

Head frame (level optical frame midway between the cameras, X right, Z forward, metres); image
coordinates x = u - c_x [px] in the level (de-tilted) images; left camera at X = -d, right at +d,
baseline 2d, focal length f [px], disparity D = x_l - x_r > 0:

    X = d (x_l + x_r) / D,      Z = 2 d f / D

    J = d(X, Z)/d(x_l, x_r) = (2 d / D^2) [[-x_r, x_l], [-f, f]]

    Sigma = J diag(s_l^2, s_r^2) J^T; with s_l = s_r = s:
    Sigma = (4 d^2 s^2 / D^4) [[x_l^2 + x_r^2, +f (x_l + x_r)], [+f (x_l + x_r), 2 f^2]]

(the paper's eq 6/13 is in a mirrored frame and has the opposite off-diagonal sign).

Into base_link (x forward, y left, REP-103): the head looks along pan, so
p_base = t_head + R(pan) (Z, -X) and Sigma_base = A Sigma A^T + s_pan^2 g g^T + s_tilt^2 k k^T with
A = R(pan) [[0, 1], [-1, 0]], g = d p_base / d pan = (-y_rel, x_rel) and k = d p / d tilt: a tilt
error de-tilts the images about the baseline axis, scaling both x by (1 + y_row tilt_err / f), which
leaves X and moves Z by -Z y_row / f per radian (y_row: the edge's mean row relative to the level
principal point).
"""
from __future__ import annotations

import numpy as np


def triangulate(xl, xr, f: float, d: float):
    """(X, Z) [m] in the head frame for image x (relative to c_x) ``xl``, ``xr`` (n,) [px]."""
    xl = np.asarray(xl, dtype=float)
    xr = np.asarray(xr, dtype=float)
    D = xl - xr
    return d * (xl + xr) / D, 2.0 * d * f / D


def jacobian(xl, xr, f: float, d: float) -> np.ndarray:
    """(n, 2, 2) d(X, Z)/d(x_l, x_r)."""
    xl = np.atleast_1d(np.asarray(xl, dtype=float))
    xr = np.atleast_1d(np.asarray(xr, dtype=float))
    k = 2.0 * d / (xl - xr) ** 2
    J = np.empty((len(xl), 2, 2))
    J[:, 0, 0] = -k * xr
    J[:, 0, 1] = k * xl
    J[:, 1, 0] = -k * f
    J[:, 1, 1] = k * f
    return J


def covariance(xl, xr, f: float, d: float, sigma_l, sigma_r=None) -> np.ndarray:
    """(n, 2, 2) covariance [m^2] of (X, Z) from image-edge sigmas [px] (J diag(s_l^2, s_r^2) J^T)."""
    J = jacobian(xl, xr, f, d)
    sl = np.broadcast_to(np.asarray(sigma_l, dtype=float), (len(J),))
    sr = sl if sigma_r is None else np.broadcast_to(np.asarray(sigma_r, dtype=float), (len(J),))
    S = np.zeros((len(J), 2, 2))
    S[:, 0, 0] = sl ** 2
    S[:, 1, 1] = sr ** 2
    return J @ S @ np.transpose(J, (0, 2, 1))


def covariance_closed_form(xl, xr, f: float, d: float, sigma) -> np.ndarray:
    """(n, 2, 2) SCIENCE.md section 7 closed form for equal sigmas (for tests and docs)."""
    xl = np.atleast_1d(np.asarray(xl, dtype=float))
    xr = np.atleast_1d(np.asarray(xr, dtype=float))
    D = xl - xr
    c = 4.0 * d * d * np.asarray(sigma, dtype=float) ** 2 / D ** 4
    out = np.empty((len(xl), 2, 2))
    out[:, 0, 0] = c * (xl ** 2 + xr ** 2)
    out[:, 0, 1] = out[:, 1, 0] = c * f * (xl + xr)
    out[:, 1, 1] = c * 2.0 * f * f
    return out


def head_to_base(XZ: np.ndarray, cov: np.ndarray, pan: float, head_xy=(0.0, 0.0),
                 sigma_pan: float = 0.0, sigma_tilt: float = 0.0, y_row=None, f: float = 1.0):
    """Head-frame points (n, 2) (X, Z) and covariances (n, 2, 2) -> base_link (n, 2), (n, 2, 2).

    ``head_xy`` the pan axis in base_link [m]; ``sigma_pan``/``sigma_tilt`` head angle sigmas [rad];
    ``y_row`` (n,) mean row of each edge relative to the level principal point [px] (tilt term).
    """
    XZ = np.asarray(XZ, dtype=float).reshape(-1, 2)
    c, s = np.cos(pan), np.sin(pan)
    Rp = np.array([[c, -s], [s, c]])
    A = Rp @ np.array([[0.0, 1.0], [-1.0, 0.0]])
    rel = XZ @ A.T
    p = rel + np.asarray(head_xy, dtype=float)
    C = A @ cov @ A.T
    if sigma_pan > 0:
        g = np.column_stack([-rel[:, 1], rel[:, 0]])
        C = C + sigma_pan ** 2 * g[:, :, None] * g[:, None, :]
    if sigma_tilt > 0 and y_row is not None:
        kz = -XZ[:, 1] * np.asarray(y_row, dtype=float) / f            # dZ / dtilt
        k = np.column_stack([np.zeros_like(kz), kz]) @ A.T
        C = C + sigma_tilt ** 2 * k[:, :, None] * k[:, None, :]
    return p, C
