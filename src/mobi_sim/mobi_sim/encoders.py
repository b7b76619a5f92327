"""Wheel shaft encoders: true shaft angles -> measured angles quantized to ticks.

Pure module (numpy, no rclpy). Each wheel's encoder counts whole ticks of ``2 pi / N`` rad
(N = ``wheels.encoder_ticks`` of the robot description, after quadrature, unless overridden)::

    count_i    = floor(phi_i / tick + o_i) - floor(o_i)          o_i ~ U[0, 1) drawn once per run
    measured_i = count_i * tick                                   [rad]

so a reading is 0 at phi = 0, never differs from the truth by one tick or more
(measured - phi in (-tick, tick)), and a difference of two readings has error variance tick^2 / 6
at most (tick^2 / 12 per end, uniform) -- negligible against wheel slip (omni_body), which is
where the odometry error comes from: the shaft angle is measured, the ground under the wheel is not.
With ``random_phase = False`` the offsets are 0 (count = floor(phi / tick)).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["EncoderSettings", "Encoders"]


@dataclass(frozen=True)
class EncoderSettings:
    """Encoder quantization."""

    ticks_per_rev: int = field(default=0, metadata={
        "description": "encoder ticks per wheel revolution after quadrature; 0 = robot description's"})
    random_phase: bool = field(default=True, metadata={
        "description": "draw each encoder's tick phase once per run (else ticks at multiples of 2 pi / N)"})

    def __post_init__(self):
        if isinstance(self.ticks_per_rev, bool) or not isinstance(self.ticks_per_rev, int) \
                or self.ticks_per_rev < 0:
            raise ValueError(f"ticks_per_rev: must be an integer >= 0, got {self.ticks_per_rev!r}")


class Encoders:
    """``read(wheel_angle_true (3,)) -> (3,)`` measured angles [rad], quantized to ticks."""

    def __init__(self, robot: dict, settings: EncoderSettings | None = None,
                 rng: np.random.Generator | None = None):
        self.settings = settings or EncoderSettings()
        n = self.settings.ticks_per_rev or int(robot["wheels"]["encoder_ticks"])
        if n <= 0:
            raise ValueError(f"encoder ticks must be positive, got {n}")
        self.ticks_per_rev = n
        self.tick = 2.0 * math.pi / n                               # [rad]
        count = len(robot["wheels"]["names"])
        if self.settings.random_phase:
            rng = rng if rng is not None else np.random.default_rng(0)
            self.phase = rng.uniform(0.0, 1.0, count)
        else:
            self.phase = np.zeros(count)

    def counts(self, wheel_angle_true) -> np.ndarray:
        """Integer tick counts (3,) for the true shaft angles (3,) [rad]."""
        phi = np.asarray(wheel_angle_true, dtype=float)
        return (np.floor(phi / self.tick + self.phase) - np.floor(self.phase)).astype(np.int64)

    def read(self, wheel_angle_true) -> np.ndarray:
        """Measured shaft angles (3,) [rad]: tick counts times the tick angle."""
        return self.counts(wheel_angle_true) * self.tick
