"""Smooth Driver (paper §2, ref [5]; SCIENCE.md §4): straight segments joined by symmetric clothoid
pairs, continuous curvature, trapezoidal speed on the straights. Pure module: numpy/scipy.

Corner geometry. At vertex V_i the path turns by the deflection Delta (|Delta| < pi). Each half of
the corner is a clothoid (Euler spiral) with curvature kappa = c * sigma (sigma the arc length from
its straight end, c [1/m^2] the sharpness) that turns Delta/2::

    L = sqrt(Delta / c)                     length of each half [m]
    kappa_peak = c L = sqrt(c Delta)        curvature at the corner's middle [1/m]
    a = sqrt(pi / c),  (X, Y) = a (C(L/a), S(L/a))    end point of a half, Fresnel integrals
                                                      C, S with scipy.special.fresnel's
                                                      normalisation C(z) = int_0^z cos(pi t^2/2) dt
    d_T = X + Y tan(Delta/2)                tangent length: vertex to where the clothoid leaves the straight

All lengths scale as 1/sqrt(c): d_T(c) = d_T(1)/sqrt(c).

Speed and sharpness. Through a corner the speed v is constant, so the lateral acceleration is
v^2 kappa <= v^2 sqrt(c Delta) and the lateral jerk v^3 c; with the heading along the tangent the
yaw rate is v kappa <= v sqrt(c Delta). At speed v the sharpest allowed corner is::

    c_max(v) = min(j_max / v^3, a_lat^2 / (v^4 Delta), w_max^2 / (v^2 Delta) [tangent heading only])

which decreases with v, so d_T(v) = d_T(1)/sqrt(c_max(v)) grows with v. Each corner gets a share
of the segments next to it: a segment between two corners is split in proportion to what each would
take at full speed (all of it goes to one corner when both fit); on a segment to the start or end
point the corner must also leave v^2/(2 a_max) to speed up from or stop to rest. The corner speed is
the largest v <= max_speed (bisection) whose d_T(v) (+ that stopping room) fits every share, and the
corner uses c = c_max(v). A corner that does not fit even at ``min_corner_speed`` does not fit
between its segments and is rejected with the reason. Corner speeds are then lowered (c kept, which
only relaxes the limits) so that each straight can change speed within max_accel; on the straights
the speed is trapezoidal (accelerate at max_accel, cruise, decelerate at max_accel).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import List, NamedTuple

import numpy as np
from scipy.special import fresnel

from mobi_base.trajectory import (HEADING_TANGENT, Limits, PathSample, Trajectory, forward_backward,
                                  heading_profile, time_parametrise, validate_points, wrap_angle)


@dataclass(frozen=True)
class SmoothDriverSettings:
    """Settings of the Smooth Driver planner (the base node builds this from its parameters)."""

    min_corner_speed: float = field(default=0.05, metadata={
        "description": "slowest corner speed [m/s]; a corner that only fits slower is rejected"})
    grid_step: float = field(default=0.002, metadata={
        "description": "arc-length grid of the speed profile [m]"})

    def __post_init__(self):
        for name in ("min_corner_speed", "grid_step"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")


class ClothoidPair(NamedTuple):
    """Closed-form geometry of one symmetric clothoid corner (lengths [m], curvature [1/m])."""

    L: float           # length of each half
    X: float           # half end point along the incoming straight
    Y: float           # half end point across it
    d_T: float         # tangent length from the vertex
    kappa_peak: float  # sqrt(c Delta)


def clothoid_pair(delta: float, c: float) -> ClothoidPair:
    """Geometry of a symmetric clothoid pair turning |delta| [rad] (0 < |delta| < pi) with sharpness c [1/m^2]."""
    d = abs(float(delta))
    L = math.sqrt(d / c)
    a = math.sqrt(math.pi / c)
    S, C = fresnel(L / a)
    X, Y = a * float(C), a * float(S)
    return ClothoidPair(L, X, Y, X + Y * math.tan(d / 2.0), math.sqrt(c * d))


def sharpest(v: float, delta: float, limits: Limits, tangent_heading: bool) -> float:
    """c_max(v) [1/m^2]: the sharpest corner of deflection |delta| allowed at speed v."""
    d = abs(delta)
    c = min(limits.max_lat_jerk / v ** 3, limits.max_lat_accel ** 2 / (v ** 4 * d))
    if tangent_heading:
        c = min(c, limits.max_yaw_rate ** 2 / (v ** 2 * d))
    return c


@dataclass(frozen=True)
class Corner:
    """One planned corner: at goal point ``index`` with signed deflection ``delta`` [rad], sharpness
    ``c`` [1/m^2], ``speed`` [m/s] as planned from its own room (the trajectory may go slower where a
    straight is too short to change speed, or the heading's yaw rate needs it)."""

    index: int
    delta: float
    c: float
    geometry: ClothoidPair
    speed: float
    s_start: float     # arc length where the first clothoid leaves the straight [m]

    @property
    def s_mid(self) -> float:
        return self.s_start + self.geometry.L


class _Piece(NamedTuple):
    kind: str          # "line", "in", "out"
    s0: float
    length: float
    p: np.ndarray      # line/in: start point; out: end point
    phi: float         # line/in: start direction; out: end direction
    turn: float        # +1 left, -1 right
    c: float


class SmoothDriverPath:
    """The geometric Smooth Driver path through ``vertices`` (N, 2); a trajectory.Path.

    Built by :func:`plan_corners`; ``pieces`` straight lines and clothoid halves in order,
    ``corners`` the :class:`Corner` list, ``vertex_s`` (N,) the arc length abeam each vertex
    (a corner's middle, the ends for the first and last points).
    """

    def __init__(self, pieces: List[_Piece], corners: List[Corner], vertex_s: np.ndarray):
        self.pieces = pieces
        self.corners = corners
        self.vertex_s = vertex_s
        self._s0 = np.array([p.s0 for p in pieces])
        self.length = float(pieces[-1].s0 + pieces[-1].length)

    def evaluate(self, s) -> PathSample:
        s = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, self.length)
        idx = np.clip(np.searchsorted(self._s0, s, side="right") - 1, 0, len(self.pieces) - 1)
        xy = np.empty((len(s), 2))
        tan, kap, dk = np.empty(len(s)), np.zeros(len(s)), np.zeros(len(s))
        for j in np.unique(idx):
            pc = self.pieces[j]
            m = idx == j
            sig = np.clip(s[m] - pc.s0, 0.0, pc.length)
            if pc.kind == "line":
                xy[m] = pc.p + sig[:, None] * np.array([math.cos(pc.phi), math.sin(pc.phi)])
                tan[m] = pc.phi
                continue
            a = math.sqrt(math.pi / pc.c)
            if pc.kind == "in":      # kappa = turn c sigma from the straight's end
                S, C = fresnel(sig / a)
                lx, ly = a * C, pc.turn * a * S
                ca, sa = math.cos(pc.phi), math.sin(pc.phi)
                xy[m] = pc.p + np.column_stack([ca * lx - sa * ly, sa * lx + ca * ly])
                tan[m] = pc.phi + pc.turn * pc.c * sig ** 2 / 2
                kap[m] = pc.turn * pc.c * sig
                dk[m] = pc.turn * pc.c
            else:                    # "out": mirror image, sigma' = distance left to the straight
                r = pc.length - sig
                S, C = fresnel(r / a)
                lx, ly = a * C, -pc.turn * a * S
                ca, sa = -math.cos(pc.phi), -math.sin(pc.phi)      # backwards from the end point
                xy[m] = pc.p + np.column_stack([ca * lx - sa * ly, sa * lx + ca * ly])
                tan[m] = pc.phi - pc.turn * pc.c * r ** 2 / 2
                kap[m] = pc.turn * pc.c * r
                dk[m] = -pc.turn * pc.c
        return PathSample(xy, tan, kap, dk)


def plan_corners(points, limits: Limits, heading_mode: int = HEADING_TANGENT,
                 settings: SmoothDriverSettings = SmoothDriverSettings()) -> SmoothDriverPath:
    """Corner geometry and corner speeds (before the straight-line reachability pass).

    Raises ValueError naming the corner when it reverses direction or does not fit between its
    segments at ``settings.min_corner_speed``.
    """
    V = validate_points(points)[:, :2]
    seg = np.diff(V, axis=0)
    ell = np.hypot(seg[:, 0], seg[:, 1])
    raw = np.arctan2(seg[:, 1], seg[:, 0])
    delta = np.zeros(len(V))                       # deflection at each vertex (0 at the ends)
    for i in range(1, len(V) - 1):
        d = wrap_angle(raw[i] - raw[i - 1])
        if abs(d) > math.pi - 1e-6:
            raise ValueError(f"corner at point {i} reverses direction (deflection "
                             f"{math.degrees(abs(d)):.1f} deg): a clothoid pair cannot turn 180 deg")
        delta[i] = d if abs(d) > 1e-9 else 0.0
    phi = raw[0] + np.concatenate([[0.0], np.cumsum(delta[1:-1])])     # unwrapped segment directions
    tangent = heading_mode == HEADING_TANGENT
    vmax = float(limits.max_speed)
    vmin = min(settings.min_corner_speed, vmax)
    # tangent length each corner would take at full speed
    want = np.zeros(len(V))
    unit = np.zeros(len(V))                      # d_T at c = 1
    for i in range(1, len(V) - 1):
        if delta[i] != 0.0:
            unit[i] = clothoid_pair(delta[i], 1.0).d_T
            want[i] = unit[i] / math.sqrt(sharpest(vmax, delta[i], limits, tangent))
    dT = np.zeros(len(V))
    corners: List[Corner] = []
    cval = np.zeros(len(V))
    vcorner = np.full(len(V), np.inf)
    for i in range(1, len(V) - 1):
        if delta[i] == 0.0:
            continue
        shares, extra = [], []
        for j, other in ((i - 1, i - 1), (i, i + 1)):          # segment j, the vertex at its other end
            if other == 0 or other == len(V) - 1:              # end segment: room to start / stop too
                shares.append(ell[j])
                extra.append(1.0 / (2.0 * limits.max_accel))
            elif want[i] + want[other] <= ell[j]:
                shares.append(ell[j] - want[other])
                extra.append(0.0)
            else:
                shares.append(ell[j] * want[i] / (want[i] + want[other]))
                extra.append(0.0)
        shares, extra = np.array(shares), np.array(extra)

        def excess(v, i=i, shares=shares, extra=extra):
            return float(np.max(unit[i] / math.sqrt(sharpest(v, delta[i], limits, tangent)) + extra * v * v - shares))

        if excess(vmin) > 0.0:
            need = unit[i] / math.sqrt(sharpest(vmin, delta[i], limits, tangent))
            raise ValueError(
                f"corner at point {i} (deflection {math.degrees(abs(delta[i])):.1f} deg) does not fit between "
                f"its segments: at the minimum corner speed {vmin:.3g} m/s its tangent length is {need:.3f} m "
                f"but only {float(np.min(shares - extra * vmin ** 2)):.3f} m is free "
                f"(segments {ell[i - 1]:.3f} m and {ell[i]:.3f} m)")
        if excess(vmax) <= 0.0:
            v = vmax
        else:                                   # bisection: excess(v) increases with v
            lo, hi = vmin, vmax
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if excess(mid) <= 0.0 else (lo, mid)
            v = lo
        v = min(v, vmax)
        c = sharpest(v, delta[i], limits, tangent)
        geo = clothoid_pair(delta[i], c)
        dT[i], cval[i], vcorner[i] = geo.d_T, c, v
        corners.append(Corner(i, float(delta[i]), c, geo, v, 0.0))
    # pieces
    pieces: List[_Piece] = []
    s = 0.0
    vertex_s = np.zeros(len(V))
    by_index = {k.index: k for k in corners}
    final_corners: List[Corner] = []
    for j in range(len(V) - 1):
        u = np.array([math.cos(phi[j]), math.sin(phi[j])])
        a0, a1 = dT[j], dT[j + 1]
        ls = ell[j] - a0 - a1
        if ls < -1e-9:
            raise ValueError(f"segment {j}-{j + 1}: its corners overlap ({a0 + a1:.3f} m of tangent on "
                             f"{ell[j]:.3f} m)")
        if delta[j] == 0.0 and 0 < j:
            vertex_s[j] = s
        if ls > 1e-12:
            pieces.append(_Piece("line", s, ls, V[j] + a0 * u, float(phi[j]), 0.0, 0.0))
            s += ls
        if j + 1 < len(V) - 1 and delta[j + 1] != 0.0:
            k = by_index[j + 1]
            t = 1.0 if k.delta > 0 else -1.0
            L = k.geometry.L
            u1 = np.array([math.cos(phi[j + 1]), math.sin(phi[j + 1])])
            pieces.append(_Piece("in", s, L, V[j + 1] - a1 * u, float(phi[j]), t, k.c))
            pieces.append(_Piece("out", s + L, L, V[j + 1] + a1 * u1, float(phi[j + 1]), t, k.c))
            final_corners.append(Corner(k.index, k.delta, k.c, k.geometry, k.speed, s))
            vertex_s[j + 1] = s + L
            s += 2 * L
    vertex_s[-1] = s
    return SmoothDriverPath(pieces, final_corners, vertex_s)


def smooth_driver_trajectory(points, limits: Limits, heading_mode: int = HEADING_TANGENT, dt: float = 0.01,
                             start_heading: float | None = None,
                             settings: SmoothDriverSettings = SmoothDriverSettings()) -> Trajectory:
    """SMOOTH_DRIVER mode: rest-to-rest trajectory through the vertices ``points`` (N, 2|3).

    Constant speed through every clothoid pair, trapezoidal speed on the straights. With a heading
    other than the tangent, each piece's speed is also capped at max_yaw_rate / max|theta'(s)| over
    the piece (a constant cap per piece keeps the straights trapezoidal). Heading targets of
    HEADING_INTERPOLATE are reached abeam each vertex (a corner's middle). Raises ValueError with
    the reason for an invalid goal.
    """
    if not isinstance(limits, Limits):
        raise ValueError(f"limits must be a Limits, got {type(limits).__name__}")
    pts = validate_points(points)
    path = plan_corners(pts, limits, heading_mode, settings)
    heading = heading_profile(heading_mode, path, path.vertex_s, pts[:, 2], start_heading)
    # grid: every piece boundary is a node
    nodes, caps = [], []
    for pc in path.pieces:
        n = max(int(math.ceil(pc.length / settings.grid_step)), 2)
        ss = pc.s0 + np.linspace(0.0, pc.length, n + 1)
        if heading_mode == HEADING_TANGENT:
            cap = limits.max_speed
        else:
            dense = pc.s0 + np.linspace(0.0, pc.length, 4 * n + 1)
            inner = path.vertex_s[(path.vertex_s > pc.s0) & (path.vertex_s < pc.s0 + pc.length)]
            mids = 0.5 * (path.vertex_s[:-1] + path.vertex_s[1:])
            mids = mids[(mids > pc.s0) & (mids < pc.s0 + pc.length)]
            q = np.concatenate([dense, inner, mids])
            peak = float(np.max(np.abs(heading.dtheta(q))))
            cap = limits.max_speed if peak <= 0 else min(limits.max_speed, limits.max_yaw_rate / peak)
        nodes.append(ss)
        caps.append(cap)
    # per-piece speeds: corners constant; corner speed <= caps of its two halves and neighbours
    kinds = [pc.kind for pc in path.pieces]
    cap = np.array(caps, dtype=float)
    corner_of = {}
    ci = 0
    for j, k in enumerate(kinds):
        if k == "in":
            corner_of[j] = corner_of[j + 1] = ci
            ci += 1
    vc = np.array([k.speed for k in path.corners], dtype=float)
    for j, c in corner_of.items():
        vc[c] = min(vc[c], cap[j])
        for nb in (j - 1, j + 1):
            if 0 <= nb < len(kinds) and kinds[nb] == "line":
                vc[c] = min(vc[c], cap[nb])
    # reachability: boundary speeds between pieces, forward then backward
    fixed = np.full(len(kinds) + 1, np.inf)   # speed bound at each piece boundary
    fixed[0] = fixed[-1] = 0.0                 # rest to rest
    for j, c in corner_of.items():
        fixed[j] = min(fixed[j], vc[c])
        fixed[j + 1] = min(fixed[j + 1], vc[c])
    lens = np.array([pc.length for pc in path.pieces])
    lin = np.array([k == "line" for k in kinds])
    b2 = fixed ** 2
    for j in range(len(kinds)):
        step = 2 * limits.max_accel * lens[j] if lin[j] else 0.0
        b2[j + 1] = min(b2[j + 1], b2[j] + step)
    for j in range(len(kinds) - 1, -1, -1):
        step = 2 * limits.max_accel * lens[j] if lin[j] else 0.0
        b2[j] = min(b2[j], b2[j + 1] + step)
    entry = np.sqrt(b2)
    for j, c in corner_of.items():
        vc[c] = min(vc[c], entry[j], entry[j + 1])
    # node ceilings
    s_all, ceil_all = [], []
    for j, (ss, pc) in enumerate(zip(nodes, path.pieces)):
        cj = vc[corner_of[j]] if j in corner_of else cap[j]
        s_all.append(ss if j == 0 else ss[1:])
        ceil_all.append(np.full(len(ss) if j == 0 else len(ss) - 1, cj))
    s_grid = np.concatenate(s_all)
    ceil = np.concatenate(ceil_all)
    # a boundary node takes the lower of its two pieces
    k = 0
    for j, ss in enumerate(nodes[:-1]):
        k += len(ss) - (1 if j > 0 else 0)
        nxt = vc[corner_of[j + 1]] if (j + 1) in corner_of else cap[j + 1]
        ceil[k - 1] = min(ceil[k - 1], nxt)
    v = forward_backward(s_grid, ceil, limits.max_accel)
    traj = time_parametrise(path, s_grid, v, heading, dt, kind="smooth_driver")
    return traj
