"""Bumper interpretation: a pressed[12] vector -> Gaussian contacts in base_link (paper section 4.2,
Fig 5; SCIENCE.md section 6). Pure module: numpy only, no rclpy and no message types.

Geometry (``mobi_common.description.bumper_polygon``): bumper k is the edge A_k -> B_k = A_{k+1} of
the counter-clockwise dodecagon, length L_k, unit direction t_k, outward normal n_k (t_k turned
-90 deg, at angle phi_k = k * 30 deg), exterior angle beta_k at vertex A_k (30 deg here). The shell
is ``depth`` d thick and its tape switch closes after ``travel`` t. The simulator's rule
(``mobi_sim.bumper_model``): bumper k is pressed when an obstacle point inside its strip
(0 <= s <= L_k along t_k) reaches a penetration delta >= t below the edge; the body never lets an
obstacle deeper than d. So every contact lies between t and d below the pressed edge.

One object at a time (the paper's assumption), per run of adjacent pressed bumpers:

* one bumper k (KIND_SINGLE, Fig 5b: a post or a door edge on the face): the obstacle point is
  uniform over the part of the strip where it presses bumper k alone: depth delta in [t, d] and
  ``delta tan(beta_k) <= s <= L_k - delta tan(beta_{k+1})`` (closer to a vertex it is also inside
  the neighbour's strip, deeper than t there: two bumpers). A trapezoid; its exact mean and
  covariance (polygon moments) are ~ the paper's ``L^2/12`` along and ``(d - t)^2/12`` across.
  normal = phi_k: a point on the face pushes along n_k; a face can press bumper k alone only with
  its normal within beta of n_k, so normal_sigma = beta / sqrt(3) (uniform over +-beta).
* two adjacent k, k+1 (KIND_CORNER, Fig 5a): the vertex V = A_{k+1}. The obstacle lies in the
  wedge of the two strips' ends, between the rays V - r n_k and V - r n_{k+1}; a face (a wall)
  puts its deepest points on those rays at r in [t, d] / cos(beta/2) (on average), a point inside.
  Mean V - r_bar c b (b the unit bisector of n_k and n_{k+1}, c = cos(beta/2)); covariance
  diag(sigma_r^2 c^2, (r_bar^2 + sigma_r^2) sin^2(beta/2)) in (b, b_perp), with r uniform over
  [t, d] / c: r_bar = (t + d) / (2 c), sigma_r^2 = (d - t)^2 / (12 c^2). The wall's normal lies
  between n_k and n_{k+1} (the vertex is its deepest point): normal = angle of b, normal_sigma =
  (beta/2) / sqrt(3), the sigma of a uniform over that bound.
* three adjacent k-1, k, k+1 (KIND_PLANAR, Fig 5c): a plane facing the central bumper k. Its
  deepest point on bumper k is at one end of the edge for any tilt (the middle only when exactly
  parallel), at depth in [t, d]: mean the edge's middle at depth (t + d)/2, variance L_k^2 / 4
  along (the two ends) and (d - t)^2 / 12 across. The tilt psi from n_k is bounded by the shell:
  both neighbours pressed and no vertex deeper than d needs L_k sin|psi| <= d - t cos(beta), and
  the depth window that presses all three shrinks linearly with |psi|: a triangular density on
  [-psi_max, psi_max], normal_sigma = psi_max / sqrt(6).
* anything else: four or more adjacent, or two runs only one unpressed bumper apart (a face-on
  plane presses k-1 and k+1 before k: one object, or two? undecidable) -> every pressed bumper of
  the set goes to ``ambiguous`` and no contact is inferred from them. Runs at least two bumpers
  apart on both sides cannot come from one convex object and are each interpreted on their own
  (the one-object assumption relaxed per run).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["KIND_SINGLE", "KIND_CORNER", "KIND_PLANAR", "Contact", "Interpretation", "BumperGeometry",
           "pressed_runs", "interpret", "polygon_moments"]

KIND_SINGLE = 1
KIND_CORNER = 2
KIND_PLANAR = 3


@dataclass(frozen=True)
class Contact:
    """One interpreted contact in base_link.

    kind: KIND_*; mean (2,) [m]; cov (2, 2) [m^2]; normal [rad] direction from the robot to the
    obstacle; normal_sigma [rad] its 1-sigma; bumpers: the pressed bumpers it explains."""

    kind: int
    mean: np.ndarray
    cov: np.ndarray
    normal: float
    normal_sigma: float
    bumpers: tuple


@dataclass(frozen=True)
class Interpretation:
    """contacts: the interpreted contacts; ambiguous: pressed bumpers no one-object rule explains."""

    contacts: tuple
    ambiguous: tuple


def _rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def polygon_moments(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centroid (2,) and covariance (2, 2) of the uniform density over the simple polygon P (m, 2).

    Green's theorem: A = 1/2 sum c_i, c_i = x_i y_{i+1} - x_{i+1} y_i; C_x = sum (x_i + x_{i+1}) c_i / 6A;
    I_xx = sum (x_i^2 + x_i x_{i+1} + x_{i+1}^2) c_i / 12A (raw second moments; likewise yy, and
    I_xy = sum (x_i y_{i+1} + 2 x_i y_i + 2 x_{i+1} y_{i+1} + x_{i+1} y_i) c_i / 24A); cov = I - C C^T.
    """
    P = np.asarray(P, float)
    x, y = P[:, 0], P[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    c = x * y1 - x1 * y
    A = 0.5 * c.sum()
    if abs(A) < 1e-15:
        raise ValueError("polygon_moments: degenerate polygon")
    C = np.array([((x + x1) * c).sum(), ((y + y1) * c).sum()]) / (6.0 * A)
    ixx = ((x * x + x * x1 + x1 * x1) * c).sum() / (12.0 * A)
    iyy = ((y * y + y * y1 + y1 * y1) * c).sum() / (12.0 * A)
    ixy = ((x * y1 + 2 * x * y + 2 * x1 * y1 + x1 * y) * c).sum() / (24.0 * A)
    return C, np.array([[ixx, ixy], [ixy, iyy]]) - np.outer(C, C)


@dataclass(frozen=True)
class BumperGeometry:
    """The bumper ring in base_link: polygon (K, 2) [m] counter-clockwise, depth d and travel t [m]."""

    polygon: np.ndarray
    depth: float
    travel: float

    def __post_init__(self):
        p = np.asarray(self.polygon, float).reshape(-1, 2)
        object.__setattr__(self, "polygon", p)
        area = 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))
        if len(p) < 3 or not area > 0:
            raise ValueError("BumperGeometry: polygon must have >= 3 vertices, counter-clockwise")
        if not (math.isfinite(self.depth) and math.isfinite(self.travel) and 0 < self.travel < self.depth):
            raise ValueError(f"BumperGeometry: need 0 < travel < depth, got travel={self.travel}, depth={self.depth}")

    @classmethod
    def from_robot(cls, robot: dict) -> "BumperGeometry":
        """From a robot description dict (``mobi_common.description.load_robot``)."""
        from mobi_common.description import bumper_polygon

        b = robot["bumpers"]
        return cls(polygon=bumper_polygon(robot), depth=float(b["depth"]), travel=float(b["travel"]))

    @property
    def count(self) -> int:
        return len(self.polygon)

    def edge(self, k: int):
        """Bumper k: A (2,), t (2,) unit, n (2,) outward unit, L [m]."""
        A = self.polygon[k % self.count]
        d = self.polygon[(k + 1) % self.count] - A
        L = float(np.hypot(*d))
        t = d / L
        return A, t, np.array([t[1], -t[0]]), L

    def normal_angle(self, k: int) -> float:
        """phi_k [rad]: direction of bumper k's outward normal."""
        n = self.edge(k)[2]
        return math.atan2(n[1], n[0])

    def exterior_angle(self, k: int) -> float:
        """beta [rad] at vertex A_k, between bumpers k-1 and k."""
        n0, n1 = self.edge(k - 1)[2], self.edge(k)[2]
        return math.atan2(n0[0] * n1[1] - n0[1] * n1[0], float(n0 @ n1))

    # ------------------------------------------------------------------ the three kinds
    def single(self, k: int) -> Contact:
        """KIND_SINGLE for bumper k: uniform over its one-bumper trapezoid (module docstring)."""
        A, t, n, L = self.edge(k)
        d, tr = self.depth, self.travel
        g0, g1 = math.tan(self.exterior_angle(k)), math.tan(self.exterior_angle(k + 1))
        trap = np.array([[tr * g0, tr], [L - tr * g1, tr], [L - d * g1, d], [d * g0, d]])   # (s, delta)
        m, S = polygon_moments(trap)
        J = np.column_stack([t, -n])                              # p = A + s t - delta n
        beta = 0.5 * (self.exterior_angle(k) + self.exterior_angle(k + 1))
        return Contact(KIND_SINGLE, A + J @ m, J @ S @ J.T, self.normal_angle(k), beta / math.sqrt(3.0), (k,))

    def corner(self, k: int) -> Contact:
        """KIND_CORNER for bumpers k, k+1 (the vertex A_{k+1} between them; module docstring)."""
        K = self.count
        V = self.polygon[(k + 1) % K]
        n0, n1 = self.edge(k)[2], self.edge(k + 1)[2]
        beta = self.exterior_angle(k + 1)
        b = (n0 + n1) / np.linalg.norm(n0 + n1)
        c, s = math.cos(beta / 2), math.sin(beta / 2)
        d, tr = self.depth, self.travel
        r_bar = 0.5 * (tr + d) / c
        var_r = (d - tr) ** 2 / (12.0 * c * c)
        R = np.column_stack([b, [-b[1], b[0]]])
        S = R @ np.diag([var_r * c * c, (r_bar ** 2 + var_r) * s * s]) @ R.T
        return Contact(KIND_CORNER, V - r_bar * c * b, S, math.atan2(b[1], b[0]), 0.5 * beta / math.sqrt(3.0),
                       (k % K, (k + 1) % K))

    def planar(self, k: int) -> Contact:
        """KIND_PLANAR centred on bumper k (k-1, k, k+1 pressed; module docstring)."""
        K = self.count
        A, t, n, L = self.edge(k)
        d, tr = self.depth, self.travel
        J = np.column_stack([t, -n])
        S = J @ np.diag([L * L / 4.0, (d - tr) ** 2 / 12.0]) @ J.T
        beta = 0.5 * (self.exterior_angle(k) + self.exterior_angle(k + 1))
        psi_max = math.asin(min(1.0, (d - tr * math.cos(beta)) / L))
        return Contact(KIND_PLANAR, A + 0.5 * L * t - 0.5 * (tr + d) * n, S, self.normal_angle(k),
                       psi_max / math.sqrt(6.0), ((k - 1) % K, k % K, (k + 1) % K))


def pressed_runs(pressed) -> list[list[int]]:
    """Maximal runs of adjacent pressed bumpers, cyclic, each in counter-clockwise order.

    pressed: (K,) bool. All K pressed: one run starting at 0."""
    p = np.asarray(pressed, bool).reshape(-1)
    K = len(p)
    if p.all():
        return [list(range(K))]
    runs = []
    for s in range(K):
        if p[s] and not p[(s - 1) % K]:
            run = [s]
            while p[(run[-1] + 1) % K]:
                run.append((run[-1] + 1) % K)
            runs.append(run)
    return runs


def _gap_after(run: list[int], runs: list[list[int]], K: int) -> int:
    """Unpressed bumpers between the end of ``run`` and the start of the next run (cyclic)."""
    starts = {r[0] for r in runs}
    g, k = 0, (run[-1] + 1) % K
    while k not in starts:
        g, k = g + 1, (k + 1) % K
    return g


def interpret(pressed, geom: BumperGeometry) -> Interpretation:
    """Contacts for the pressed switches (K,) bool, by the rules of the module docstring."""
    p = np.asarray(pressed, bool).reshape(-1)
    if len(p) != geom.count:
        raise ValueError(f"interpret: {len(p)} switches for a ring of {geom.count} bumpers")
    runs = pressed_runs(p)
    K = geom.count
    if len(runs) > 1 and any(_gap_after(r, runs, K) < 2 for r in runs):
        return Interpretation((), tuple(int(k) for k in np.nonzero(p)[0]))
    contacts, ambiguous = [], []
    for run in runs:
        if len(run) == 1:
            contacts.append(geom.single(run[0]))
        elif len(run) == 2:
            contacts.append(geom.corner(run[0]))
        elif len(run) == 3:
            contacts.append(geom.planar(run[1]))
        else:
            ambiguous.extend(run)
    return Interpretation(tuple(contacts), tuple(sorted(int(k) for k in ambiguous)))
