"""cmd_vel limiting and the command watchdog. Pure module: no ROS, time passed in explicitly.

Twists are (vx, vy, w) in base_link [m/s, m/s, rad/s]. The base is omnidirectional, so the linear
part is limited as a vector (its direction kept), the yaw part on its own:

* speed:        |(vx, vy)| <= max_speed (scaled along its direction);  |w| <= max_yaw_rate
* acceleration: per control step of dt seconds the linear twist moves towards its target by at most
  max_accel * dt (vector magnitude, direction of the change kept), the yaw rate by max_yaw_accel * dt.
* watchdog:     once no command has arrived for cmd_timeout seconds the target becomes zero and
  the twist ramps down uniformly (all three components scaled by the same factor, so the robot
  stops along its current path) to zero within stop_time seconds — decelerating at
  max(max_accel, |v0| / stop_time) and max(max_yaw_accel, |w0| / stop_time) from the twist
  (v0, w0) held when the watchdog fired. With the defaults the command is zero 0.1 + 0.15 = 0.25 s
  after the last message. The motors then need up to peak wheel rate / wheel_max_accel
  ((0.4 + 0.25 * 0.6) / 0.05 = 11 rad/s at 40 rad/s^2: 0.275 s) plus their lag:
  :func:`stop_latency_bound` gives the bound; measured on mobi_sim's OmniBody (tau = 0.05 s) the
  robot is below 1 cm/s and 0.02 rad/s within 0.45 s of silence in the worst direction.

Wheel-speed saturation (no wheel beyond its motor limit) is :func:`mobi_base.kinematics.saturate_twist`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional, Tuple

import numpy as np

from mobi_base import kinematics

__all__ = ["VelocityLimits", "TwistLimiter", "clamp_twist", "ramp_towards", "stop_latency_bound"]


@dataclass(frozen=True)
class VelocityLimits:
    """Limits applied to every body twist the base sends to its wheels."""

    max_speed: float = field(default=0.4, metadata={
        "description": "maximum linear speed |(vx, vy)| [m/s]"})
    max_accel: float = field(default=0.5, metadata={
        "description": "maximum linear acceleration magnitude [m/s^2]"})
    max_yaw_rate: float = field(default=0.6, metadata={
        "description": "maximum yaw rate |w| [rad/s]"})
    max_yaw_accel: float = field(default=1.5, metadata={
        "description": "maximum yaw acceleration [rad/s^2]"})
    cmd_timeout: float = field(default=0.1, metadata={
        "description": "silence on cmd_vel after which the watchdog stops the robot [s]"})
    stop_time: float = field(default=0.15, metadata={
        "description": "time within which the watchdog ramps the twist to zero after it fires [s]"})

    def __post_init__(self):
        for name in ("max_speed", "max_accel", "max_yaw_rate", "max_yaw_accel", "cmd_timeout", "stop_time"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"VelocityLimits.{name} must be a positive finite number, got {v!r}")


def stop_latency_bound(lim: VelocityLimits, geom, motor_tau: float = 0.05) -> float:
    """Upper bound [s] on the time from the last cmd_vel to a stopped robot (to within ~1 % of speed).

    cmd_timeout + max(stop_time, peak wheel rate / wheel_max_accel) + 2 motor_tau, where the peak
    wheel rate at the limits is (max_speed + R max_yaw_rate) / r. geom: RobotGeometry.
    """
    peak = (lim.max_speed + geom.base_radius * lim.max_yaw_rate) / geom.wheel_radius
    return lim.cmd_timeout + max(lim.stop_time, peak / geom.wheel_max_accel) + 2.0 * motor_tau


def clamp_twist(twist, lim: VelocityLimits) -> np.ndarray:
    """Speed limits: scale (vx, vy) to |v| <= max_speed, clip w to ±max_yaw_rate. Returns (3,)."""
    t = np.array(twist, dtype=float).reshape(3)
    v = math.hypot(t[0], t[1])
    if v > lim.max_speed:
        t[:2] *= lim.max_speed / v
    t[2] = min(max(t[2], -lim.max_yaw_rate), lim.max_yaw_rate)
    return t


def ramp_towards(cur, tgt, max_lin: float, max_yaw: float) -> np.ndarray:
    """Move twist ``cur`` towards ``tgt`` by at most ``max_lin`` [m/s] (vector) and ``max_yaw`` [rad/s]."""
    cur = np.asarray(cur, dtype=float)
    tgt = np.asarray(tgt, dtype=float)
    out = np.empty(3)
    d = tgt[:2] - cur[:2]
    n = math.hypot(d[0], d[1])
    out[:2] = tgt[:2] if n <= max_lin else cur[:2] + d * (max_lin / n)
    dw = tgt[2] - cur[2]
    out[2] = tgt[2] if abs(dw) <= max_yaw else cur[2] + math.copysign(max_yaw, dw)
    return out


class TwistLimiter:
    """Stateful limiter + watchdog. ``command(twist, now)`` on each cmd_vel; ``step(now, dt)`` at the
    control rate returns the twist (3,) to send. ``now`` [s] on one clock (sim time in the node)."""

    def __init__(self, limits: VelocityLimits):
        self.limits = limits
        self.output = np.zeros(3)
        self.target = np.zeros(3)
        self.last_command_time: Optional[float] = None
        self._stopping_from: Optional[np.ndarray] = None   # twist when the watchdog fired
        self._stop_scale = 1.0

    def command(self, twist, now: float) -> np.ndarray:
        """Accept a new commanded twist (3,); returns the speed-clamped target. Raises on non-finite."""
        t = np.asarray(twist, dtype=float).reshape(3)
        if not np.all(np.isfinite(t)):
            raise ValueError(f"TwistLimiter.command: non-finite twist {t}")
        self.target = clamp_twist(t, self.limits)
        self.last_command_time = float(now)
        self._stopping_from = None
        return self.target

    def timed_out(self, now: float) -> bool:
        """True when no command arrived yet, the last is older than cmd_timeout, or the clock went
        back past it (a reset sim clock counts as silence, never as a fresh command)."""
        if self.last_command_time is None:
            return True
        age = now - self.last_command_time
        return age > self.limits.cmd_timeout or age < 0.0

    def stop(self) -> None:
        """Immediate stop (e-stop): output and target zero, watchdog re-armed."""
        self.output = np.zeros(3)
        self.target = np.zeros(3)
        self.last_command_time = None
        self._stopping_from = None

    def step(self, now: float, dt: float) -> Tuple[np.ndarray, bool]:
        """Advance by dt [s] (> 0) at time now [s]; returns (twist (3,), timed_out)."""
        if not dt > 0:
            raise ValueError(f"TwistLimiter.step: dt must be positive, got {dt}")
        lim = self.limits
        if self.timed_out(now):
            if self._stopping_from is None:
                self._stopping_from = self.output.copy()
                self._stop_scale = 1.0
            v0 = self._stopping_from
            speed0, yaw0 = math.hypot(v0[0], v0[1]), abs(v0[2])
            # fraction of v0 removed per second: the faster of the two deceleration budgets,
            # each at least 1/stop_time, so the ramp ends within stop_time.
            rate = 0.0
            if speed0 > 0:
                rate = max(rate, max(lim.max_accel, speed0 / lim.stop_time) / speed0)
            if yaw0 > 0:
                rate = max(rate, max(lim.max_yaw_accel, yaw0 / lim.stop_time) / yaw0)
            self._stop_scale = max(0.0, self._stop_scale - rate * dt)
            self.output = v0 * self._stop_scale
            self.target = np.zeros(3)
            return self.output.copy(), True
        self.output = ramp_towards(self.output, self.target, lim.max_accel * dt, lim.max_yaw_accel * dt)
        return self.output.copy(), False


def wheel_schedule(geom, legs, dt: float) -> np.ndarray:
    """Open-loop wheel commands (n, 3) [rad/s] for ``legs`` [((vx, vy, w), duration [s]), ...]:
    each leg's body twist through the limiter (acceleration limits, ramp down at the end), then a
    1.5 s stop to settle. ``geom``: RobotGeometry; ``dt`` [s]. Drives the seeded odometry
    consistency runs (test_odometry_consistency.py, tools/fit_odometry.py)."""
    lim = TwistLimiter(VelocityLimits(max_speed=1.0, max_accel=0.5, max_yaw_rate=1.5, max_yaw_accel=1.5,
                                      cmd_timeout=0.05, stop_time=0.5))
    k_inv = kinematics.inverse_matrix(geom)
    out, t = [], 0.0
    for twist, dur in legs:
        for tw, du in ((np.array(twist, float), dur), (np.zeros(3), 1.5)):
            t_end = t + du
            while t < t_end - 1e-9:
                if np.any(tw):
                    lim.command(tw, t)
                v, _ = lim.step(t, dt)
                out.append(k_inv @ v)
                t += dt
    return np.array(out)
