"""Trajectory follower of the onboard base: feed-forward plus pose feedback, with time scaling.

Pure module (numpy + mobi_base.kinematics, no rclpy). Called once per control cycle with the
measured pose (odom frame) and the cycle length ``dt`` [s] given explicitly; returns the body twist
(base_link) to command for the next cycle.

Control law, per cycle (reference time tau, time scale sigma = d tau / dt in [0, 1])::

    e_w  = p_ref(tau) - p                      position error (2,) in odom [m]
    e_b  = R(-theta) e_w                       in base_link: (along x, along y)
    e_th = wrap(theta_ref(tau) - theta)        [rad]
    fb   = (k_x e_b,x, k_y e_b,y, k_th e_th)   clipped to max_correction_speed / _yaw_rate
    ff_w = (pose_ref(tau + sigma dt) - pose_ref(tau)) / dt      mean reference velocity over the cycle
    twist = (R(-theta_mid) ff_w,xy + fb_xy,  ff_w,th + fb_th),   theta_mid = theta + w dt / 2

For a perfect omnidirectional base the error then obeys e_{k+1} = (I - K dt) e_k (exponential
convergence at rate k for k dt << 1); the mean-velocity feed-forward and the mid-cycle rotation
make the nominal tracking exact to second order in dt.

Time scaling. The wheel rates are linear in the twist, phi_dot = K_inv twist (kinematics), so
phi_dot(sigma) = sigma a + b with a = K_inv ff(1), b = K_inv fb. The follower takes the largest
sigma <= sigma_wanted with |phi_dot_i| <= margin * wheel_max_speed for every wheel: when the wheels
would saturate the reference time advances more slowly, so the robot slows down *along* the path
instead of leaving it. Optional caps on the body speed and yaw rate are met the same way. sigma
recovers towards 1 at ``scale_recovery_rate`` [1/s]. If the feedback alone saturates (sigma = 0
infeasible) the whole twist is scaled down uniformly.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mobi_base import kinematics
from mobi_base.trajectory import Trajectory, wrap_angle


@dataclass(frozen=True)
class FollowerSettings:
    """Gains and tolerances of the trajectory follower."""

    k_x: float = field(default=4.0, metadata={"description": "feedback gain on the forward (base_link x) error [1/s]"})
    k_y: float = field(default=4.0, metadata={"description": "feedback gain on the lateral (base_link y) error [1/s]"})
    k_theta: float = field(default=4.0, metadata={"description": "feedback gain on the heading error [1/s]"})
    max_correction_speed: float = field(default=0.2, metadata={
        "description": "largest feedback translation speed [m/s]"})
    max_correction_yaw_rate: float = field(default=0.5, metadata={
        "description": "largest feedback yaw rate [rad/s]"})
    wheel_speed_margin: float = field(default=0.95, metadata={
        "description": "fraction of the wheel speed limit the follower may command"})
    scale_recovery_rate: float = field(default=2.0, metadata={
        "description": "rate at which the time scale may return towards 1 [1/s]"})
    goal_tolerance_xy: float = field(default=0.005, metadata={"description": "position tolerance at the end [m]"})
    goal_tolerance_yaw: float = field(default=0.005, metadata={"description": "heading tolerance at the end [rad]"})
    settle_timeout: float = field(default=2.0, metadata={
        "description": "time allowed after the reference ends to reach the tolerances [s]"})

    def __post_init__(self):
        for f in ("k_x", "k_y", "k_theta", "max_correction_speed", "max_correction_yaw_rate",
                  "scale_recovery_rate", "goal_tolerance_xy", "goal_tolerance_yaw", "settle_timeout"):
            v = getattr(self, f)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{f} must be a finite number > 0, got {v!r}")
        if not (isinstance(self.wheel_speed_margin, (int, float)) and 0 < self.wheel_speed_margin <= 1):
            raise ValueError(f"wheel_speed_margin must be in (0, 1], got {self.wheel_speed_margin!r}")


@dataclass(frozen=True)
class FollowerOutput:
    """One control cycle's result.

    twist (3,) [m/s, m/s, rad/s] body twist in base_link to command; wheel_rates (3,) [rad/s] its
    inverse kinematics; error_body (3,) [m, m, rad] reference minus measured pose in base_link;
    position_error [m] = |e_xy|; yaw_error [rad]; tau [s] reference time; progress in [0, 1];
    time_scale sigma; saturated: the wheel limit bound this cycle; done / converged: finished, and
    whether within tolerance (False: the settle timeout ran out).
    """

    twist: np.ndarray
    wheel_rates: np.ndarray
    error_body: np.ndarray
    position_error: float
    yaw_error: float
    tau: float
    progress: float
    time_scale: float
    saturated: bool
    done: bool
    converged: bool


class Follower:
    """Follows one :class:`Trajectory` (make a new one per goal).

    ``geom``: mobi_common.description.RobotGeometry (wheel layout and speed limit).
    ``max_speed`` [m/s] / ``max_yaw_rate`` [rad/s]: optional caps on the commanded body twist
    (e.g. the base's own velocity limits, so that a later clamp never bites); they are met by the
    same time scaling as the wheel limit (|sigma a + b| <= m: a quadratic in sigma for the speed).
    """

    def __init__(self, trajectory: Trajectory, geom, settings: FollowerSettings = FollowerSettings(),
                 max_speed: float | None = None, max_yaw_rate: float | None = None):
        self.traj = trajectory
        self.settings = settings
        self.K_inv = kinematics.inverse_matrix(geom)
        self.wheel_limit = settings.wheel_speed_margin * float(geom.wheel_max_speed)
        for name, v in (("max_speed", max_speed), ("max_yaw_rate", max_yaw_rate)):
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"follower: {name} must be a finite number > 0, got {v!r}")
        self.max_speed = max_speed
        self.max_yaw_rate = max_yaw_rate
        self.tau = 0.0
        self.sigma = 1.0
        self.time = 0.0
        self._after_end = 0.0
        self._sq = 0.0
        self._n = 0
        self.max_error = 0.0
        self.done = False
        self.converged = False

    @property
    def rms_error(self) -> float:
        """RMS of the position error over the cycles run so far [m]."""
        return math.sqrt(self._sq / self._n) if self._n else 0.0

    @staticmethod
    def _max_scale(a: np.ndarray, b: np.ndarray, m: float, hi: float) -> float:
        """Largest sigma in [0, hi] with |sigma a_i + b_i| <= m for all i (0 if none)."""
        if np.any(np.abs(b) > m):
            return 0.0
        s = hi
        for ai, bi in zip(a, b):
            if ai > 1e-12:
                s = min(s, (m - bi) / ai)
            elif ai < -1e-12:
                s = min(s, (m + bi) / -ai)
        return max(s, 0.0)

    @staticmethod
    def _max_scale_norm(a: np.ndarray, b: np.ndarray, m: float, hi: float) -> float:
        """Largest sigma in [0, hi] with |sigma a + b| <= m (vectors (2,)): the larger root of
        |a|^2 s^2 + 2 a.b s + |b|^2 - m^2 = 0 (0 if |b| > m)."""
        bb = float(b @ b)
        if bb > m * m:
            return 0.0
        aa, ab = float(a @ a), float(a @ b)
        if aa < 1e-24:
            return hi
        return min(hi, max((-ab + math.sqrt(max(ab * ab - aa * (bb - m * m), 0.0))) / aa, 0.0))

    def step(self, pose, dt: float) -> FollowerOutput:
        """One control cycle: measured pose (3,) [m, m, rad] in the trajectory frame, cycle dt [s]."""
        p = np.asarray(pose, dtype=float).reshape(-1)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise ValueError(f"follower: pose must be 3 finite numbers, got {np.asarray(pose).tolist()}")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"follower: dt must be > 0, got {dt!r}")
        st = self.settings
        ref, _ = self.traj.sample(self.tau)
        c, s = math.cos(p[2]), math.sin(p[2])
        ew = ref[:2] - p[:2]
        eb = np.array([c * ew[0] + s * ew[1], -s * ew[0] + c * ew[1]])
        eth = wrap_angle(ref[2] - p[2])
        err = math.hypot(ew[0], ew[1])
        self._sq += err * err
        self._n += 1
        self.max_error = max(self.max_error, err)
        self.time += dt
        T = self.traj.duration
        if self.done:
            return self._output(np.zeros(3), eb, eth, err, False)
        if self.tau >= T:
            self._after_end += dt
            if err <= st.goal_tolerance_xy and abs(eth) <= st.goal_tolerance_yaw:
                self.done, self.converged = True, True
                return self._output(np.zeros(3), eb, eth, err, False)
            if self._after_end > st.settle_timeout:
                self.done, self.converged = True, False
                return self._output(np.zeros(3), eb, eth, err, False)
        # feedback in base_link
        fb = np.array([st.k_x * eb[0], st.k_y * eb[1]])
        nf = math.hypot(fb[0], fb[1])
        if nf > st.max_correction_speed:
            fb *= st.max_correction_speed / nf
        fbw = float(np.clip(st.k_theta * eth, -st.max_correction_yaw_rate, st.max_correction_yaw_rate))
        # feed-forward for a full-speed step, then time scaling
        want = min(1.0, self.sigma + st.scale_recovery_rate * dt)
        ref1, _ = self.traj.sample(self.tau + want * dt)
        ff1 = (ref1 - ref) / dt
        thm = p[2] + 0.5 * (ff1[2] + fbw) * dt
        cm, sm = math.cos(thm), math.sin(thm)
        ffb1 = np.array([cm * ff1[0] + sm * ff1[1], -sm * ff1[0] + cm * ff1[1], ff1[2]]) / want
        a = self.K_inv @ ffb1
        b = self.K_inv @ np.array([fb[0], fb[1], fbw])
        sigma = self._max_scale(a, b, self.wheel_limit, want)
        fbv = np.array([fb[0], fb[1], fbw])
        if self.max_speed is not None:
            sigma = self._max_scale_norm(ffb1[:2], fbv[:2], self.max_speed, sigma)
        if self.max_yaw_rate is not None:
            sigma = self._max_scale(ffb1[2:], fbv[2:], self.max_yaw_rate, sigma)
        saturated = sigma < want - 1e-12
        self.sigma = sigma
        tau_new = min(self.tau + sigma * dt, T) if self.tau < T else self.tau
        ref2, _ = self.traj.sample(tau_new)
        ff = (ref2 - ref) / dt
        thm = p[2] + 0.5 * (ff[2] + fbw) * dt
        cm, sm = math.cos(thm), math.sin(thm)
        twist = np.array([cm * ff[0] + sm * ff[1] + fb[0], -sm * ff[0] + cm * ff[1] + fb[1], ff[2] + fbw])
        self.tau = tau_new
        # final guard: never command beyond the limits (uniform scaling keeps the direction)
        f = float(np.max(np.abs(self.K_inv @ twist))) / self.wheel_limit
        if self.max_speed is not None:
            f = max(f, math.hypot(twist[0], twist[1]) / self.max_speed)
        if self.max_yaw_rate is not None:
            f = max(f, abs(twist[2]) / self.max_yaw_rate)
        if f > 1.0:
            twist /= f
            saturated = True
        return self._output(twist, eb, eth, err, saturated)

    def _output(self, twist, eb, eth, err, saturated) -> FollowerOutput:
        return FollowerOutput(twist=twist, wheel_rates=self.K_inv @ twist,
                              error_body=np.array([eb[0], eb[1], eth]), position_error=err,
                              yaw_error=float(eth), tau=self.tau, progress=self.traj.progress(self.tau),
                              time_scale=self.sigma, saturated=bool(saturated), done=self.done,
                              converged=self.converged)
