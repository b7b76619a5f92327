"""Dead reckoning from wheel encoders with the covariance model of SCIENCE.md §2 (paper eqs 3-5).

Pure module: numpy only (and :mod:`mobi_common.se2`, :mod:`mobi_base.kinematics`).

Motion. Between two encoder readings the wheel angles change by ``dphi`` (3,) [rad]. Forward
kinematics gives the body-frame increment ``d = K_fwd @ dphi = (dx, dy, dth)`` — the body twist
times the step duration, in ``base_link`` at the start of the step. Integrating
``p_dot = blockdiag(R(phi(t)), 1) · K_fwd · phi_dot_wheels`` exactly for a twist that is constant over
the step (a circular arc) gives the relation of the step (end of step in start-of-step frame)::

    x_step = ( V(dth) @ (dx, dy), dth ),   V(t) = [[sin t / t, -(1 - cos t)/t], [(1 - cos t)/t, sin t / t]]

and the pose in ``odom`` is compounded: ``x_odom,k+1 = x_odom,k ⊕ x_step`` (SCIENCE.md §1).

Covariance. Per step, with travelled distance ``dr = |(dx, dy)|`` [m] and rotation ``dth`` [rad], the
model in (along, cross, phi) coordinates of the direction of travel is::

    Σ_r = [[k_r dr, 0,          0                    ],
           [0,      q dr³ / 3,  q dr² / 2            ],
           [0,      q dr² / 2,  q dr + k_phi |dth|   ]]  +  k_xy_phi |dth| · diag(1, 1, 0)

The last term is Mobi's one addition to SCIENCE.md §2: an omnidirectional base turning in place
slips sideways too (its centre wanders), so each radian turned adds isotropic position variance
k_xy_phi [m²/rad]. It is rotation invariant and, for rotation in place, closed under compounding.

Σ_r is rotated into the start-of-step frame by the direction of travel ``Δθ`` (the chord direction
``atan2(dy, dx) + dth / 2``), x-y block only: ``Σ_step = G Σ_r Gᵀ, G = blockdiag(R(Δθ), 1)``, and
accumulated by compounding: ``Σ_k+1 = J1 Σ_k J1ᵀ + J2 Σ_step J2ᵀ``. For straight travel the model
is closed under compounding: two halves of a segment compound to exactly the whole segment's Σ_r
(cross-track error grows as dr³ from the heading random walk q — the paper's "accurate in distance,
heading off by a few degrees").

Units: k_r [m²/m], q [rad²/m], k_phi [rad²/rad], k_xy_phi [m²/rad]. Defaults: fitted to mobi_sim's
default error model by tools/fit_odometry.py (docs/base.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional, Tuple

import numpy as np

from mobi_common import se2
from mobi_base import kinematics

__all__ = [
    "OdometrySettings", "body_increment", "step_relation", "travel_direction",
    "model_covariance", "step_covariance", "accumulate", "dead_reckon", "Odometry",
]


def _nonneg(name: str, v: float) -> None:
    if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0):
        raise ValueError(f"OdometrySettings.{name} must be a finite number >= 0, got {v!r}")


@dataclass(frozen=True)
class OdometrySettings:
    """Covariance model of the encoder odometry (SCIENCE.md §2), fitted to mobi_sim (docs/base.md)."""

    k_r: float = field(default=7.0e-5, metadata={
        "description": "along-track variance per metre travelled [m^2/m] (sigma_along^2 = k_r * dr)"})
    q: float = field(default=3.21e-4, metadata={
        "description": "heading random walk per metre travelled [rad^2/m] (sigma_phi^2 = q dr, "
                       "sigma_cross^2 = q dr^3/3, sigma_cross_phi = q dr^2/2)"})
    k_phi: float = field(default=1.46e-4, metadata={
        "description": "heading variance per radian turned [rad^2/rad] (sigma_phi^2 += k_phi |dphi|)"})
    k_xy_phi: float = field(default=1.69e-5, metadata={
        "description": "position variance per axis per radian turned [m^2/rad] (centre wander when "
                       "turning; sigma_along^2 and sigma_cross^2 += k_xy_phi |dphi|)"})

    def __post_init__(self):
        for name in ("k_r", "q", "k_phi", "k_xy_phi"):
            _nonneg(name, getattr(self, name))


def body_increment(dphi, k_fwd: np.ndarray) -> np.ndarray:
    """(dx, dy, dth) (3,) [m, m, rad] in base_link = K_fwd (3, 3) @ wheel angle increments (3,) [rad]."""
    return k_fwd @ np.asarray(dphi, dtype=float).reshape(3)


def step_relation(d) -> np.ndarray:
    """Exact-arc relation (3,) of one step from the body increment d = (dx, dy, dth).

    x_step = (V(dth) (dx, dy), dth) with V the SE(2) left Jacobian (series for |dth| < 1e-6).
    """
    dx, dy, t = float(d[0]), float(d[1]), float(d[2])
    if abs(t) < 1e-6:
        a = 1.0 - t * t / 6.0            # sin t / t
        b = t / 2.0 - t ** 3 / 24.0      # (1 - cos t) / t
    else:
        a = math.sin(t) / t
        b = (1.0 - math.cos(t)) / t
    return np.array([a * dx - b * dy, b * dx + a * dy, t])


def travel_direction(d) -> float:
    """Direction of travel Δθ [rad] in the start-of-step frame: chord of the arc, atan2(dy, dx) + dth/2."""
    return math.atan2(float(d[1]), float(d[0])) + 0.5 * float(d[2])


def model_covariance(dr: float, dth: float, s: OdometrySettings) -> np.ndarray:
    """Σ_r (3, 3) in (along [m], cross [m], phi [rad]) for distance dr [m] and rotation dth [rad]."""
    dr = abs(float(dr))
    turn = abs(float(dth))
    return np.array([
        [s.k_r * dr + s.k_xy_phi * turn, 0.0, 0.0],
        [0.0, s.q * dr ** 3 / 3.0 + s.k_xy_phi * turn, s.q * dr ** 2 / 2.0],
        [0.0, s.q * dr ** 2 / 2.0, s.q * dr + s.k_phi * turn],
    ])


def step_covariance(d, s: OdometrySettings, heading: float = 0.0) -> np.ndarray:
    """Σ_step (3, 3) of one step in its start frame: G Σ_r Gᵀ with G = blockdiag(R(Δθ), 1).

    With ``heading`` = φ of the start pose the result is expressed in the outer frame instead:
    J2 G Σ_r Gᵀ J2ᵀ, since J2 G = blockdiag(R(φ + Δθ), 1).
    """
    dx, dy, dth = float(d[0]), float(d[1]), float(d[2])
    dr = math.hypot(dx, dy)
    turn = abs(dth)
    a = s.k_r * dr + s.k_xy_phi * turn              # along variance
    b = s.q * dr ** 3 / 3.0 + s.k_xy_phi * turn     # cross variance
    e = s.q * dr * dr / 2.0                         # cross-heading covariance
    f = s.q * dr + s.k_phi * turn                   # heading variance
    t = math.atan2(dy, dx) + 0.5 * dth + heading    # travel direction Δθ (+ φ)
    c, sn = math.cos(t), math.sin(t)
    # G Σ_r Gᵀ with G = blockdiag(R(t), 1), written out
    return np.array([
        [a * c * c + b * sn * sn, (a - b) * c * sn, -e * sn],
        [(a - b) * c * sn, a * sn * sn + b * c * c, e * c],
        [-e * sn, e * c, f],
    ])


def accumulate(pose, cov, d, s: OdometrySettings) -> Tuple[np.ndarray, np.ndarray]:
    """Compound one step onto (pose (3,), cov (3, 3)): returns (pose ⊕ x_step, J1 Σ J1ᵀ + J2 Σ_step J2ᵀ).

    Same result as ``se2.compose_cov(pose, cov, step_relation(d), step_covariance(d, s))``, written
    out in scalars (the odometry runs at the encoder rate)."""
    a, b, t = step_relation(d)
    x, y, phi = float(pose[0]), float(pose[1]), float(pose[2])
    c, sn = math.cos(phi), math.sin(phi)
    dx = a * c - b * sn                # x3 - x1
    dy = a * sn + b * c                # y3 - y1
    p = cov
    p00, p01, p02, p11, p12, p22 = p[0, 0], p[0, 1], p[0, 2], p[1, 1], p[1, 2], p[2, 2]
    n01 = p01 + dx * p02 - dy * p12 - dx * dy * p22
    n02 = p02 - dy * p22
    n12 = p12 + dx * p22
    n = np.array([
        [p00 - 2.0 * dy * p02 + dy * dy * p22, n01, n02],
        [n01, p11 + 2.0 * dx * p12 + dx * dx * p22, n12],
        [n02, n12, p22],
    ])
    n += step_covariance(d, s, heading=phi)
    return np.array([x + dx, y + dy, se2.wrap(phi + t)]), n


def dead_reckon(increments, s: OdometrySettings, pose0=(0.0, 0.0, 0.0)) -> Tuple[np.ndarray, np.ndarray]:
    """Batch form of K :func:`accumulate` steps from pose0 with zero initial covariance.

    increments (K, 3) body increments (dx, dy, dth). Returns (poses (K+1, 3) with poses[0] = pose0,
    heading wrapped; covariance (3, 3) of poses[K]). Uses the closed form of the compounded
    Jacobians: the product of the J1's from step k+1 to the end is [[I, perp(p_K - p_k+1)], [0, 1]],
    so Σ_K = Σ_k M_k Σ'_k M_kᵀ with M_k = [[1, 0, -(y_K - y_k+1)], [0, 1, x_K - x_k+1], [0, 0, 1]] and
    Σ'_k = the step covariance in the outer frame (heading φ_k).
    """
    d = np.asarray(increments, dtype=float).reshape(-1, 3)
    p0 = np.asarray(pose0, dtype=float).reshape(3)
    k = len(d)
    poses = np.empty((k + 1, 3))
    poses[0] = p0
    if k == 0:
        return poses, np.zeros((3, 3))
    dx, dy, t = d[:, 0], d[:, 1], d[:, 2]
    small = np.abs(t) < 1e-6
    ts = np.where(small, 1.0, t)
    a = np.where(small, 1.0 - t * t / 6.0, np.sin(ts) / ts)
    b = np.where(small, t / 2.0 - t ** 3 / 24.0, (1.0 - np.cos(ts)) / ts)
    rx, ry = a * dx - b * dy, b * dx + a * dy              # step relations (chords)
    phi = p0[2] + np.concatenate([[0.0], np.cumsum(t)])     # unwrapped headings
    c, sn = np.cos(phi[:-1]), np.sin(phi[:-1])
    poses[1:, 0] = p0[0] + np.cumsum(c * rx - sn * ry)
    poses[1:, 1] = p0[1] + np.cumsum(sn * rx + c * ry)
    poses[:, 2] = se2.wrap(phi)
    # step covariances in the outer frame
    dr = np.hypot(dx, dy)
    turn = np.abs(t)
    va = s.k_r * dr + s.k_xy_phi * turn
    vb = s.q * dr ** 3 / 3.0 + s.k_xy_phi * turn
    e = s.q * dr * dr / 2.0
    f = s.q * dr + s.k_phi * turn
    ang = np.arctan2(dy, dx) + 0.5 * t + phi[:-1]
    cg, sg = np.cos(ang), np.sin(ang)
    q00 = va * cg * cg + vb * sg * sg
    q01 = (va - vb) * cg * sg
    q11 = va * sg * sg + vb * cg * cg
    q02, q12, q22 = -e * sg, e * cg, f
    # lever arms to the end and M Q Mᵀ summed
    lx = poses[-1, 0] - poses[1:, 0]
    ly = poses[-1, 1] - poses[1:, 1]
    out = np.empty((3, 3))
    out[0, 0] = np.sum(q00 - 2.0 * ly * q02 + ly * ly * q22)
    out[0, 1] = np.sum(q01 + lx * q02 - ly * q12 - lx * ly * q22)
    out[0, 2] = np.sum(q02 - ly * q22)
    out[1, 1] = np.sum(q11 + 2.0 * lx * q12 + lx * lx * q22)
    out[1, 2] = np.sum(q12 + lx * q22)
    out[2, 2] = np.sum(q22)
    out[1, 0], out[2, 0], out[2, 1] = out[0, 1], out[0, 2], out[1, 2]
    return poses, out


class Odometry:
    """Encoder dead reckoning: the pose in odom and the motion since the last :meth:`new_frame`.

    ``update(angles)`` takes absolute wheel angles (3,) [rad] (the encoder readings); the first call
    only sets the reference. State: ``pose`` (3,) [m, m, rad] of base_link in odom, ``cov`` (3, 3);
    ``frame_pose``/``frame_cov``: relation T_{i-1,i} accumulated since the previous new_frame.
    """

    def __init__(self, geom, settings: OdometrySettings, pose=(0.0, 0.0, 0.0), cov=None):
        self.settings = settings
        self.k_fwd = kinematics.forward_matrix(geom)
        self.encoder_ticks = int(getattr(geom, "encoder_ticks", 0) or 0)
        self.reset(pose, cov)

    def reset(self, pose=(0.0, 0.0, 0.0), cov=None) -> None:
        self.pose = np.array(pose, dtype=float).reshape(3)
        self.pose[2] = se2.wrap(self.pose[2])
        self.cov = np.zeros((3, 3)) if cov is None else np.array(cov, dtype=float).reshape(3, 3)
        self.frame_pose = np.zeros(3)
        self.frame_cov = np.zeros((3, 3))
        self.last_angles: Optional[np.ndarray] = None
        self.last_increment = np.zeros(3)
        self.distance = 0.0          # total path length [m]
        self.rotation = 0.0          # total |rotation| [rad]

    @property
    def initialized(self) -> bool:
        return self.last_angles is not None

    def update(self, angles) -> np.ndarray:
        """Integrate the step to the new absolute wheel angles (3,) [rad]; returns the body increment (3,)."""
        a = np.asarray(angles, dtype=float).reshape(3)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"Odometry.update: non-finite wheel angles {a}")
        if self.last_angles is None:
            self.last_angles = a.copy()
            self.last_increment = np.zeros(3)
            return self.last_increment
        d = self.update_increment(a - self.last_angles)
        self.last_angles = a.copy()
        return d

    def update_increment(self, dphi) -> np.ndarray:
        """Integrate wheel angle increments dphi (3,) [rad]; returns the body increment (dx, dy, dth)."""
        d = body_increment(dphi, self.k_fwd)
        self.last_increment = d
        if not np.any(d):
            return d
        self.pose, self.cov = accumulate(self.pose, self.cov, d, self.settings)
        self.frame_pose, self.frame_cov = accumulate(self.frame_pose, self.frame_cov, d, self.settings)
        self.distance += math.hypot(d[0], d[1])
        self.rotation += abs(d[2])
        return d

    def new_frame(self) -> Tuple[np.ndarray, np.ndarray]:
        """Return (T_{i-1,i} (3,), its covariance (3, 3)) since the previous call and restart it."""
        out = (self.frame_pose.copy(), self.frame_cov.copy())
        self.frame_pose = np.zeros(3)
        self.frame_cov = np.zeros((3, 3))
        return out

    def twist(self, dt: float) -> Tuple[np.ndarray, np.ndarray]:
        """Body twist (vx, vy, w) (3,) [m/s, m/s, rad/s] of the last step over ``dt`` [s] and its covariance.

        Cov = (Σ_step + K_fwd diag(tick²/6) K_fwdᵀ) / dt²: the model's step covariance plus the
        quantization of two encoder readings (tick = 2π/encoder_ticks; difference of two uniform
        errors has variance tick²/6).
        """
        if not dt > 0:
            raise ValueError(f"Odometry.twist: dt must be positive, got {dt}")
        d = self.last_increment
        c = step_covariance(d, self.settings)
        if self.encoder_ticks > 0:
            tick = 2.0 * math.pi / self.encoder_ticks
            c = c + self.k_fwd @ (np.eye(3) * tick * tick / 6.0) @ self.k_fwd.T
        return d / dt, c / (dt * dt)
