"""Three-wheel omnidirectional base kinematics (SCIENCE.md §3). Pure module: numpy only.

Convention (the one every Mobi module uses; the simulator imports this module):

* Body twist ``(vx, vy, w)`` in ``base_link``: vx forward [m/s], vy left [m/s], w counter-clockwise
  yaw rate [rad/s].
* Wheel i sits at angle ``alpha_i = alpha0 + 120 deg * i`` (``RobotGeometry.wheel_alpha``) on a circle
  of radius ``R = base_radius`` and drives tangentially; a positive wheel rate ``phi_dot_i`` [rad/s]
  pushes the body counter-clockwise about its centre (tangent direction ``(-sin a_i, cos a_i)``).
* Inverse kinematics (body twist -> wheel rates), wheel radius ``r``::

      phi_dot_i = (-sin a_i * vx + cos a_i * vy + R * w) / r          i.e.  phi_dot = K_inv @ v

* Forward kinematics (wheel rates -> body twist), the exact inverse of the 3x3 matrix above for
  wheels 120 deg apart::

      vx = (2r/3) * sum_i (-sin a_i) phi_dot_i
      vy = (2r/3) * sum_i ( cos a_i) phi_dot_i
      w  = r / (3R) * sum_i phi_dot_i                                   i.e.  v = K_fwd @ phi_dot

  ``forward`` uses ``numpy.linalg.inv`` of the inverse matrix so it stays exact for any (non-singular)
  wheel layout; for 120 deg spacing it equals the closed form above.

Note: ros2_controllers' omni_wheel_drive_controller writes the row as ``[sin t_i, -cos t_i, -R]``
(opposite spin sign). Mobi does not use that convention.

Pure spin ``(0, 0, w)`` gives three equal wheel rates ``R w / r``.
"""
from __future__ import annotations

import math
from typing import Tuple

import numpy as np

__all__ = [
    "inverse_matrix",
    "forward_matrix",
    "inverse",
    "forward",
    "saturate_twist",
    "saturation_scale",
]


def _params(geom) -> tuple[np.ndarray, float, float]:
    a = np.asarray(geom.wheel_alpha, dtype=float).reshape(-1)
    R = float(geom.base_radius)
    r = float(geom.wheel_radius)
    if a.shape != (3,):
        raise ValueError(f"kinematics: expected 3 wheel angles, got shape {a.shape}")
    if not (R > 0 and r > 0 and math.isfinite(R) and math.isfinite(r)):
        raise ValueError(f"kinematics: base_radius and wheel_radius must be positive, got R={R}, r={r}")
    return a, R, r


def inverse_matrix(geom) -> np.ndarray:
    """K_inv (3, 3) [rad/m, rad/m, rad]: ``phi_dot = K_inv @ (vx, vy, w)``.

    Row i = ``[-sin a_i, cos a_i, R] / r``.
    """
    a, R, r = _params(geom)
    return np.column_stack([-np.sin(a), np.cos(a), np.full(3, R)]) / r


def forward_matrix(geom) -> np.ndarray:
    """K_fwd (3, 3): ``(vx, vy, w) = K_fwd @ phi_dot``; the matrix inverse of :func:`inverse_matrix`.

    For wheels 120 deg apart: rows ``(2r/3)(-sin a_i)``, ``(2r/3) cos a_i``, ``r/(3R)``.
    """
    return np.linalg.inv(inverse_matrix(geom))


def inverse(vx: float, vy: float, w: float, geom) -> np.ndarray:
    """Wheel rates (3,) [rad/s] for the body twist (vx, vy [m/s] in base_link, w [rad/s])."""
    return inverse_matrix(geom) @ np.array([vx, vy, w], dtype=float)


def forward(wheel_rates, geom) -> Tuple[float, float, float]:
    """Body twist (vx, vy [m/s], w [rad/s]) in base_link from wheel rates (3,) [rad/s].

    Also valid for increments: wheel angle increments dphi (3,) [rad] give the body-frame
    displacement (dx, dy [m], dtheta [rad]) of a motion at constant body twist in base_link
    (to first order, or exactly for pure translation / pure rotation).
    """
    v = forward_matrix(geom) @ np.asarray(wheel_rates, dtype=float).reshape(3)
    return float(v[0]), float(v[1]), float(v[2])


def saturation_scale(wheel_rates, max_rate: float) -> float:
    """Factor s in (0, 1] so that ``max |s * wheel_rates| <= max_rate``; 1 when already inside."""
    if not max_rate > 0:
        raise ValueError(f"saturation_scale: max_rate must be positive, got {max_rate}")
    peak = float(np.max(np.abs(np.asarray(wheel_rates, dtype=float))))
    if peak <= max_rate:
        return 1.0
    return max_rate / peak


def saturate_twist(vx: float, vy: float, w: float, geom, max_rate: float | None = None
                   ) -> Tuple[float, float, float]:
    """Scale the body twist uniformly so no wheel exceeds ``max_rate`` [rad/s].

    ``max_rate`` defaults to ``geom.wheel_max_speed``. The direction of the twist (and so the
    path curvature) is kept; only its magnitude shrinks: returns ``s * (vx, vy, w)`` with
    ``s = min(1, max_rate / max_i |phi_dot_i|)``.
    """
    if max_rate is None:
        max_rate = float(geom.wheel_max_speed)
    s = saturation_scale(inverse(vx, vy, w, geom), max_rate)
    return vx * s, vy * s, w * s
