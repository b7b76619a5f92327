"""Rigid-body motion of Mobi's three-wheel omnidirectional base, with motors, wheel errors and walls.

Pure module (numpy, no rclpy); seeded through the ``numpy.random.Generator`` it is given.

State: ``pose`` (3,) [m, m, rad] of base_link in ``map``; ``twist`` (3,) [m/s, m/s, rad/s] in
base_link (the motion actually made in the last step divided by dt); ``wheel_angle`` (3,) [rad] true
shaft angles; ``wheel_rate`` (3,) [rad/s] true shaft rates.

Motor (per wheel i, per step dt), command c_i [rad/s]::

    target  = clip(c_i, -max_speed, max_speed)
    change  = (target - rate_i) * (1 - exp(-dt / motor_tau))        (motor_tau = 0: change = target - rate_i)
    change *= min(1, max_accel dt / max_j |change_j|)                a shared acceleration limit: it
    rate_i += change                                                 keeps the direction of the change
    dphi_i  = (rate_i_old + rate_i_new) / 2 * dt                     shaft angle increment [rad]

Error model (what mobi_base fits its odometry covariance to). The shaft turns by ``dphi_i`` (the
encoder sees that exactly, up to its ticks), but the ground moves under wheel i by
``r * s_i`` with the effective rolling angle::

    s_i = (1 + eps_i) dphi_i + n_i
    eps_i ~ N(0, radius_sigma^2)              true radius r_i = r (1 + eps_i), drawn once per run
    n_i   ~ N(0, slip_sigma^2 * |dphi_i|)     slip, white from step to step (a random walk in
                                              the wheel's rolled distance, independent of dt)

The body's displacement over the step, in base_link at the start of the step, is
``(dx, dy, dth) = K_fwd @ s`` with K_fwd = mobi_base.kinematics.forward_matrix (SCIENCE.md §3), and
the pose advances along the arc of that constant twist (the SE(2) exponential). Consequences at
the default values below (r = 0.05 m, R = 0.25 m, alpha0 = 60 deg), for a straight drive along x:

* heading random walk: var(dth) per metre = r slip_sigma^2 (|sin a_0|+|sin a_1|+|sin a_2|) / (9 R^2)
  = 0.154 slip_sigma^2 = 3.1e-4 rad^2/m  (about 3.2 deg of heading sigma after 10 m);
* along-track: var(dx) per metre = (4 r / 9) slip_sigma^2 sum_i sin^2 a_i |sin a_i| = 5.8e-5 m^2/m
  (2.4 cm after 10 m) -- distance stays accurate while the heading drifts, as in the paper;
* per-run radius errors give a heading bias of -(sum_i eps_i sin a_i) / (3 R) rad/m, sigma
  1.6e-3 * (radius_sigma / 1e-3) rad/m -- at radius_sigma = 5e-4 that is 0.8e-3 rad/m (0.46 deg
  over 10 m), small against the slip walk; and a scale error of mean(eps) in distance;
* rotation in place: var(dth) = r slip_sigma^2 |dth| / (3 R) = 1.35e-4 rad^2 per rad turned.

Defaults: radius_sigma = 5e-4 (relative), slip_sigma = 0.045 rad^0.5, motor_tau = 0.05 s; the speed
and acceleration limits come from the robot description (wheels.max_speed, wheels.max_accel).

Collision. The body's outline is the bumper dodecagon (``mobi_common.description.bumper_polygon``,
robot frame). Obstacles are the world's faces (``World.segments``: walls, door panels and jambs,
square posts) and round posts. The penetration of an obstacle into the outline is the minimum
translation distance (separating-axis test for a segment; radius minus distance for a round post).
A step whose end pose would let any obstacle penetrate deeper than ``contact_depth`` (default: the
bumpers' ``depth``, i.e. the compliant shell is fully compressed) is clipped: the largest fraction
of the step's motion that keeps the penetration within ``contact_depth`` is found by bisection, the
body stops there, and the motors stall (the wheels turn only by the fraction of the step actually
made, their rates drop to the achieved rate). Motion that does not deepen the contact (backing off,
sliding along a wall) is allowed. No obstacle ever penetrates deeper than ``contact_depth``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mobi_common.description import RobotGeometry, bumper_polygon

__all__ = ["BodySettings", "OmniBody", "penetration", "outline_in_map", "se2_step"]


def _finite_nonneg(name: str, v: float) -> None:
    if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
        raise ValueError(f"{name}: must be a finite number >= 0, got {v!r}")


@dataclass(frozen=True)
class BodySettings:
    """Motor and error model of the simulated base (see the module docstring for the equations)."""

    radius_sigma: float = field(default=5e-4, metadata={
        "description": "relative sigma of each wheel's true radius, drawn once per run [-]"})
    slip_sigma: float = field(default=0.045, metadata={
        "description": "wheel slip: sigma of the rolled angle per sqrt(rad) of wheel rotation [rad^0.5]"})
    motor_tau: float = field(default=0.05, metadata={
        "description": "first-order motor time constant [s]; 0 = follows the command within the accel limit"})
    contact_depth: float = field(default=-1.0, metadata={
        "description": "deepest an obstacle may press into the bumper outline [m]; < 0 = bumpers.depth"})
    collide: bool = field(default=True, metadata={"description": "stop the body at obstacles"})

    def __post_init__(self):
        _finite_nonneg("radius_sigma", self.radius_sigma)
        _finite_nonneg("slip_sigma", self.slip_sigma)
        _finite_nonneg("motor_tau", self.motor_tau)
        if not (isinstance(self.contact_depth, (int, float)) and math.isfinite(self.contact_depth)):
            raise ValueError(f"contact_depth: must be a finite number, got {self.contact_depth!r}")
        if not self.radius_sigma < 0.2:
            raise ValueError(f"radius_sigma: {self.radius_sigma} is not a small relative error")


def se2_step(pose: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Pose (3,) after the body-frame displacement d = (dx, dy, dth) made at constant twist.

    p' = p + R(th) V(dth) (dx, dy), th' = th + dth, with
    V(w) = [[sin w / w, -(1 - cos w) / w], [(1 - cos w) / w, sin w / w]] (V(0) = I).
    """
    dx, dy, dth = float(d[0]), float(d[1]), float(d[2])
    x, y, th0 = pose.tolist() if isinstance(pose, np.ndarray) else (float(v) for v in pose)
    if abs(dth) < 1e-9:
        a = 1.0 - dth * dth / 6.0
        b = dth / 2.0
    else:
        a = math.sin(dth) / dth
        b = (1.0 - math.cos(dth)) / dth
    lx = a * dx - b * dy
    ly = b * dx + a * dy
    c, s = math.cos(th0), math.sin(th0)
    th = th0 + dth
    if not -math.pi <= th < math.pi:
        th = (th + math.pi) % (2.0 * math.pi) - math.pi
    return np.array([x + c * lx - s * ly, y + s * lx + c * ly, th])


def outline_in_map(outline: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Robot-frame polygon (k, 2) placed at pose (3,): map coordinates (k, 2)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return outline @ np.array([[c, s], [-s, c]]) + pose[:2]


class _Obstacles:
    """World obstacles arranged for fast penetration queries against a convex outline."""

    def __init__(self, world, reach: float):
        if world is None:
            self.segs = np.zeros((0, 4))
            self.posts = np.zeros((0, 3))
        else:
            self.segs = np.asarray(world.segments, dtype=float).reshape(-1, 4)
            self.posts = np.asarray(world.posts, dtype=float).reshape(-1, 3)
        self.owners = (list(world.seg_owner) + list(world.post_owner)) if world is not None else []
        self.a = self.segs[:, 0:2]
        ab = self.segs[:, 2:4] - self.a
        self.ab = ab
        L2 = np.einsum("ij,ij->i", ab, ab)
        self.inv_L2 = 1.0 / np.where(L2 > 0, L2, 1.0)
        L = np.sqrt(L2)
        self.n = np.column_stack([-ab[:, 1], ab[:, 0]]) / np.where(L > 0, L, 1.0)[:, None]
        self.reach = reach   # circumradius of the outline [m]
        self._cache_centre = None
        self._cache = (np.zeros(0, dtype=int), np.zeros(0, dtype=int))
        self._cache_radius = 0.0

    _EMPTY = (np.zeros(0, dtype=int), np.zeros(0, dtype=int))

    def candidates(self, centre: np.ndarray, margin: float):
        """Like :meth:`near`, served from a cache refreshed when the body has moved 0.5 m: the
        obstacles within reach + 1 m of the cache centre and the clearance (distance to the
        nearest obstacle minus reach) there. Within the clearance nothing can be touched."""
        if self._cache_centre is not None:
            moved = math.hypot(centre[0] - self._cache_centre[0], centre[1] - self._cache_centre[1])
            if moved + margin <= 0.5:
                if moved + margin < self._clear:
                    return self._EMPTY
                return self.near(centre, margin, self._cache)
        self._cache_centre = (float(centre[0]), float(centre[1]))
        d = []
        if len(self.segs):
            t = np.clip(np.einsum("ij,ij->i", centre - self.a, self.ab) * self.inv_L2, 0.0, 1.0)
            q = self.a + t[:, None] * self.ab - centre
            d.append(np.sqrt(np.einsum("ij,ij->i", q, q)))
        else:
            d.append(np.zeros(0))
        if len(self.posts):
            d.append(np.hypot(self.posts[:, 0] - centre[0], self.posts[:, 1] - centre[1]) - self.posts[:, 2])
        else:
            d.append(np.zeros(0))
        self._clear = min([float(x.min()) for x in d if len(x)] + [math.inf]) - self.reach
        self._cache = (np.nonzero(d[0] <= self.reach + 1.0 + margin)[0],
                       np.nonzero(d[1] <= self.reach + 1.0 + margin)[0])
        return self.near(centre, margin, self._cache)

    def near(self, centre: np.ndarray, margin: float, among=None):
        """Indices of segments and posts within reach + margin of ``centre`` (optionally only
        among the (segment, post) index arrays ``among``)."""
        s_all, p_all = among if among is not None else (None, None)
        if len(self.segs) and (s_all is None or len(s_all)):
            a = self.a if s_all is None else self.a[s_all]
            ab = self.ab if s_all is None else self.ab[s_all]
            il2 = self.inv_L2 if s_all is None else self.inv_L2[s_all]
            ca = centre - a
            t = np.clip((ca[:, 0] * ab[:, 0] + ca[:, 1] * ab[:, 1]) * il2, 0.0, 1.0)
            qx = ca[:, 0] - t * ab[:, 0]
            qy = ca[:, 1] - t * ab[:, 1]
            lim = (self.reach + margin) ** 2
            si = np.nonzero(qx * qx + qy * qy <= lim)[0]
            if s_all is not None:
                si = s_all[si]
        else:
            si = np.zeros(0, dtype=int)
        if len(self.posts) and (p_all is None or len(p_all)):
            posts = self.posts if p_all is None else self.posts[p_all]
            dp = np.hypot(posts[:, 0] - centre[0], posts[:, 1] - centre[1]) - posts[:, 2]
            pi = np.nonzero(dp <= self.reach + margin)[0]
            if p_all is not None:
                pi = p_all[pi]
        else:
            pi = np.zeros(0, dtype=int)
        return si, pi


def _penetration_of(poly: np.ndarray, obs: _Obstacles, si: np.ndarray, pi: np.ndarray):
    """Deepest penetration [m] of the chosen obstacles into the convex CCW polygon ``poly`` (k, 2).

    Returns (depth, owner index or -1). Segment: minimum translation distance by the separating-axis
    test over the polygon's edge normals and the segment's normal. Post: radius - signed distance
    from its centre to the polygon.
    """
    best, who = 0.0, -1
    edges = np.empty_like(poly)
    edges[:-1] = poly[1:] - poly[:-1]
    edges[-1] = poly[0] - poly[-1]
    en = np.empty_like(poly)                                   # outward normals (CCW polygon)
    en[:, 0] = edges[:, 1]
    en[:, 1] = -edges[:, 0]
    en /= np.sqrt(en[:, 0] ** 2 + en[:, 1] ** 2)[:, None]
    if len(si):
        pp = poly @ en.T                                         # (k verts, k axes)
        pmin, pmax = pp.min(axis=0), pp.max(axis=0)              # (k,)
        a = obs.segs[si, 0:2] @ en.T                             # (S, k)
        b = obs.segs[si, 2:4] @ en.T
        smin, smax = np.minimum(a, b), np.maximum(a, b)
        ov = np.minimum(pmax - smin, smax - pmin)                # (S, k) overlap on polygon axes
        nn = obs.n[si]                                           # (S, 2) segment normals
        c = np.einsum("ij,ij->i", obs.segs[si, 0:2], nn)         # segment's projection on its normal
        q = poly @ nn.T                                          # (k, S)
        ov2 = np.minimum(q.max(axis=0) - c, c - q.min(axis=0))   # (S,)
        mtd = np.minimum(ov.min(axis=1), ov2)
        mtd = np.where(mtd > 0, mtd, 0.0)
        j = int(np.argmax(mtd))
        if mtd[j] > best:
            best, who = float(mtd[j]), int(si[j])
    if len(pi):
        for j in pi:
            cx, cy, r = obs.posts[j]
            cen = np.array([cx, cy])
            sd = np.einsum("ij,ij->i", cen - poly, en)           # signed distance to each edge line
            if np.all(sd <= 0):                                  # centre inside
                depth = r + float(-sd.max())
            else:
                t = np.clip(np.einsum("ij,ij->i", cen - poly, edges) /
                            np.einsum("ij,ij->i", edges, edges), 0.0, 1.0)
                d = cen - (poly + t[:, None] * edges)
                depth = r - float(np.sqrt(np.einsum("ij,ij->i", d, d)).min())
            if depth > best:
                best, who = depth, len(obs.segs) + int(j)
    return best, who


def penetration(world, outline: np.ndarray, pose: np.ndarray) -> tuple[float, str | None]:
    """Deepest penetration [m] of any obstacle of ``world`` into ``outline`` (k, 2, robot frame,
    CCW convex) placed at ``pose`` (3,), and the owner of that obstacle (None when clear)."""
    reach = float(np.hypot(outline[:, 0], outline[:, 1]).max())
    obs = _Obstacles(world, reach)
    si, pi = obs.near(np.asarray(pose[:2], dtype=float), 0.0)
    d, who = _penetration_of(outline_in_map(outline, pose), obs, si, pi)
    return d, (obs.owners[who] if who >= 0 else None)


class OmniBody:
    """The simulated base. ``step(dt, wheel_cmd)`` advances motors, wheels and body by dt [s].

    Parameters: ``robot`` the robot description dict (``load_robot()``), ``world`` a World or None
    (no obstacles), ``start`` (3,) pose in map, ``settings`` BodySettings, ``rng`` a
    numpy Generator (draws the per-run radius errors now, the slip at every step).
    Raises ValueError when the start pose already overlaps an obstacle.
    """

    def __init__(self, robot: dict, world, start, settings: BodySettings | None = None,
                 rng: np.random.Generator | None = None):
        from mobi_base.kinematics import forward_matrix

        self.settings = settings or BodySettings()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.geom = RobotGeometry.from_description(robot)
        self.K_fwd = forward_matrix(self.geom)
        self.max_speed = float(self.geom.wheel_max_speed)
        self.max_accel = float(self.geom.wheel_max_accel)
        self.outline = bumper_polygon(robot)                         # (12, 2) robot frame, CCW
        depth = float(robot["bumpers"]["depth"])
        self.contact_depth = depth if self.settings.contact_depth < 0 else float(self.settings.contact_depth)
        self.world = world
        reach = float(np.hypot(self.outline[:, 0], self.outline[:, 1]).max())
        self._obs = _Obstacles(world if self.settings.collide else None, reach)
        self.eps = self.rng.normal(0.0, self.settings.radius_sigma, 3) if self.settings.radius_sigma > 0 \
            else np.zeros(3)
        self.true_radii = self.geom.wheel_radius * (1.0 + self.eps)   # (3,) [m]
        self._eps = tuple(float(e) for e in self.eps)
        self._K = tuple(float(k) for k in self.K_fwd.reshape(-1))
        self._has_obstacles = bool(self._obs.segs.size or self._obs.posts.size)
        self.pose = np.array(start, dtype=float).reshape(3)
        if not np.all(np.isfinite(self.pose)):
            raise ValueError(f"start pose must be finite, got {self.pose}")
        self.twist = np.zeros(3)
        self.wheel_angle = np.zeros(3)
        self.wheel_rate = np.zeros(3)
        self.in_contact = False          # the last step was clipped by an obstacle
        self.contact_owner: str | None = None
        self.distance = 0.0              # path length travelled [m]
        d, who = self.penetration()
        if d > self.contact_depth + 1e-12:
            raise ValueError(f"start pose {self.pose.tolist()} overlaps {who!r} by {d:.3f} m "
                             f"(allowed {self.contact_depth:.3f} m)")

    # ------------------------------------------------------------------
    def penetration(self, pose=None) -> tuple[float, str | None]:
        """Deepest obstacle penetration [m] into the bumper outline at ``pose`` (default: now)."""
        p = self.pose if pose is None else np.asarray(pose, dtype=float)
        si, pi = self._obs.near(p[:2], 1e-9)
        if not len(si) and not len(pi):
            return 0.0, None
        d, who = _penetration_of(outline_in_map(self.outline, p), self._obs, si, pi)
        return d, (self._obs.owners[who] if who >= 0 else None)

    def outline_map(self) -> np.ndarray:
        """The bumper dodecagon (12, 2) in map at the current pose."""
        return outline_in_map(self.outline, self.pose)

    # ------------------------------------------------------------------
    def step(self, dt: float, wheel_cmd) -> None:
        """Advance by ``dt`` [s] > 0 with wheel rate set-points ``wheel_cmd`` (3,) [rad/s].

        The hot path is written on Python floats (3-vectors are cheaper that way than in numpy);
        it implements exactly the equations of the module docstring.
        """
        c0, c1, c2 = float(wheel_cmd[0]), float(wheel_cmd[1]), float(wheel_cmd[2])
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"step: dt must be positive, got {dt}")
        if not (math.isfinite(c0) and math.isfinite(c1) and math.isfinite(c2)):
            raise ValueError(f"step: wheel command must be finite, got {[c0, c1, c2]}")
        r0, r1, r2 = self.wheel_rate.tolist()
        # motor: first order towards the clipped set-point, shared acceleration limit
        ms = self.max_speed
        tau = self.settings.motor_tau
        gain = 1.0 if tau <= 0 else -math.expm1(-dt / tau)
        h0 = (min(max(c0, -ms), ms) - r0) * gain
        h1 = (min(max(c1, -ms), ms) - r1) * gain
        h2 = (min(max(c2, -ms), ms) - r2) * gain
        peak = max(abs(h0), abs(h1), abs(h2))
        amax = self.max_accel * dt
        if peak > amax:
            k = amax / peak
            h0, h1, h2 = h0 * k, h1 * k, h2 * k
        n0, n1, n2 = r0 + h0, r1 + h1, r2 + h2
        # shaft increments (trapezoid) and effective rolling angles
        d0, d1, d2 = 0.5 * (r0 + n0) * dt, 0.5 * (r1 + n1) * dt, 0.5 * (r2 + n2) * dt
        e0, e1, e2 = self._eps
        s0, s1, s2 = (1.0 + e0) * d0, (1.0 + e1) * d1, (1.0 + e2) * d2
        sig = self.settings.slip_sigma
        if sig > 0:
            z0, z1, z2 = self.rng.standard_normal(3).tolist()
            s0 += z0 * sig * math.sqrt(abs(d0))
            s1 += z1 * sig * math.sqrt(abs(d1))
            s2 += z2 * sig * math.sqrt(abs(d2))
        k00, k01, k02, k10, k11, k12, k20, k21, k22 = self._K
        disp = (k00 * s0 + k01 * s1 + k02 * s2,              # (dx, dy, dth) in base_link
                k10 * s0 + k11 * s1 + k12 * s2,
                k20 * s0 + k21 * s1 + k22 * s2)
        new_pose = se2_step(self.pose, disp)
        frac = 1.0
        self.in_contact = False
        self.contact_owner = None
        if self._has_obstacles:
            frac, new_pose = self._clip(disp, new_pose)
        if frac < 1.0:
            # motors stall: the wheels turn only as far as the body went
            d0, d1, d2 = d0 * frac, d1 * frac, d2 * frac
            n0, n1, n2 = d0 / dt, d1 / dt, d2 / dt
            disp = (disp[0] * frac, disp[1] * frac, disp[2] * frac)
        a0, a1, a2 = self.wheel_angle.tolist()
        self.wheel_angle = np.array([a0 + d0, a1 + d1, a2 + d2])
        self.wheel_rate = np.array([n0, n1, n2])
        self.twist = np.array([disp[0] / dt, disp[1] / dt, disp[2] / dt])
        self.distance += math.hypot(disp[0], disp[1])
        self.pose = new_pose

    def _clip(self, disp: np.ndarray, new_pose: np.ndarray):
        """Largest fraction of the step's displacement that keeps penetration <= contact_depth."""
        disp = np.asarray(disp, dtype=float)
        lim = self.contact_depth + 1e-12
        margin = math.hypot(disp[0], disp[1]) + abs(disp[2]) * self._obs.reach + 1e-9
        si, pi = self._obs.candidates(self.pose[:2], margin)
        if not len(si) and not len(pi):
            return 1.0, new_pose
        d1, who = _penetration_of(outline_in_map(self.outline, new_pose), self._obs, si, pi)
        if d1 <= lim:
            return 1.0, new_pose
        d0, _ = _penetration_of(outline_in_map(self.outline, self.pose), self._obs, si, pi)
        if d1 <= d0 + 1e-12:
            return 1.0, new_pose          # not deepening an existing contact (e.g. sliding along)
        # root of g(f) = pen(f) - bound on [0, 1], g(0) <= 0 < g(1): Illinois (regula falsi) steps,
        # keeping the best feasible fraction; ends when the bracket is below 1e-6 of the step
        bound = max(lim, d0)
        self.in_contact = True
        self.contact_owner = self._obs.owners[who] if who >= 0 else None
        if d0 >= bound - 1e-9:
            return 0.0, self.pose.copy()  # already in full contact and pushing deeper: stay
        lo, hi = 0.0, 1.0
        glo, ghi = d0 - bound, d1 - bound
        best = self.pose.copy()
        side = 0
        for _ in range(40):
            if hi - lo < 1e-6:
                break
            f = hi - ghi * (hi - lo) / (ghi - glo) if ghi != glo else 0.5 * (lo + hi)
            if not lo < f < hi:
                f = 0.5 * (lo + hi)
            p = se2_step(self.pose, disp * f)
            gm = _penetration_of(outline_in_map(self.outline, p), self._obs, si, pi)[0] - bound
            if gm <= 0:
                lo, glo, best = f, gm, p
                if side == -1:
                    ghi *= 0.5
                side = -1
            else:
                hi, ghi = f, gm
                if side == 1:
                    glo *= 0.5
                side = 1
        return lo, best
