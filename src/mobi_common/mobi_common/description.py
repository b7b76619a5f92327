"""The robot description (``config/robot.yaml``), loaded once and shared by every node.

Pure module: no rclpy. ``load_robot(path=None)`` returns a nested ``dict`` validated for the keys
the stack uses, and :class:`RobotGeometry` gives typed access to the parts most code needs.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

DEFAULT_ROBOT = Path(__file__).resolve().parent.parent / "config" / "robot.yaml"


class DescriptionError(ValueError):
    """A robot description file that cannot be used; the message names the file and key."""


def default_robot_path() -> Path:
    """The shipped robot.yaml: the ament share copy if installed, else the source tree's."""
    try:
        from ament_index_python.packages import get_package_share_directory

        p = Path(get_package_share_directory("mobi_common")) / "config" / "robot.yaml"
        if p.is_file():
            return p
    except Exception:  # noqa: BLE001 - ament index absent: fall back to the source tree
        pass
    return DEFAULT_ROBOT


_REQUIRED = {
    "body": ["radius", "height"],
    "wheels": ["names", "alpha0", "base_radius", "radius", "max_speed", "max_accel", "encoder_ticks"],
    "sonar": ["count", "first_angle", "mount_radius", "field_of_view", "min_range", "max_range"],
    "bumpers": ["count", "circumradius", "half_span_even", "half_span_odd", "depth", "travel"],
    "cameras": ["baseline", "focal_length", "width", "height", "head_height"],
    "pan_tilt": ["pan_limits", "tilt_limits", "max_speed"],
}


def load_robot(path: str | os.PathLike | None = None) -> dict:
    """Read and check a robot description. Raises DescriptionError naming file, key and problem."""
    p = Path(path) if path else default_robot_path()
    try:
        data = yaml.safe_load(p.read_text())
    except OSError as e:
        raise DescriptionError(f"{p}: cannot read: {e.strerror or e}") from None
    except yaml.YAMLError as e:
        raise DescriptionError(f"{p}: not valid YAML: {e}") from None
    if not isinstance(data, dict) or data.get("format") != "mobi_robot/1":
        raise DescriptionError(f"{p}: format: expected 'mobi_robot/1'")
    for section, keys in _REQUIRED.items():
        sec = data.get(section)
        if not isinstance(sec, dict):
            raise DescriptionError(f"{p}: {section}: missing section")
        for k in keys:
            if k not in sec:
                raise DescriptionError(f"{p}: {section}.{k}: missing")
    for section, key in [("body", "radius"), ("wheels", "radius"), ("wheels", "base_radius"),
                         ("cameras", "baseline"), ("cameras", "focal_length")]:
        v = data[section][key]
        if not isinstance(v, (int, float)) or not v > 0:
            raise DescriptionError(f"{p}: {section}.{key}: must be a positive number, got {v!r}")
    data["_path"] = str(p)
    return data


@dataclass(frozen=True)
class RobotGeometry:
    """Typed view of the description. Angles [rad] counter-clockwise from base_link x."""

    body_radius: float
    wheel_alpha: np.ndarray       # (3,) wheel angles alpha_i [rad]
    base_radius: float            # R, centre to wheel [m]
    wheel_radius: float           # r [m]
    wheel_max_speed: float        # [rad/s]
    wheel_max_accel: float        # [rad/s^2]
    encoder_ticks: int
    sonar_angles: np.ndarray      # (12,) sensor axes [rad]
    sonar_mount_radius: float
    sonar_fov: float              # full cone [rad]
    sonar_min_range: float
    sonar_max_range: float

    @classmethod
    def from_description(cls, d: dict) -> "RobotGeometry":
        w, s = d["wheels"], d["sonar"]
        n = len(w["names"])
        alpha = np.array([w["alpha0"] + 2.0 * math.pi * i / n for i in range(n)])
        return cls(
            body_radius=float(d["body"]["radius"]),
            wheel_alpha=alpha,
            base_radius=float(w["base_radius"]),
            wheel_radius=float(w["radius"]),
            wheel_max_speed=float(w["max_speed"]),
            wheel_max_accel=float(w["max_accel"]),
            encoder_ticks=int(w["encoder_ticks"]),
            sonar_angles=np.array([s["first_angle"] + 2.0 * math.pi * k / s["count"] for k in range(s["count"])]),
            sonar_mount_radius=float(s["mount_radius"]),
            sonar_fov=float(s["field_of_view"]),
            sonar_min_range=float(s["min_range"]),
            sonar_max_range=float(s["max_range"]),
        )


def bumper_polygon(d: dict) -> np.ndarray:
    """Vertices (12, 2) [m] of the bumper dodecagon in base_link, counter-clockwise.

    Bumper k is the edge from vertex k to vertex k+1 (mod 12), centred on angle k*30 deg;
    even bumpers span +-half_span_even, odd ones +-half_span_odd (a nonregular dodecagon whose
    spans add up to 360 deg). Vertex k sits at angle k*30 deg - half_span_k on the circumradius.
    """
    b = d["bumpers"]
    n = int(b["count"])
    rc = float(b["circumradius"])
    he, ho = float(b["half_span_even"]), float(b["half_span_odd"])
    if not math.isclose((n // 2) * 2.0 * (he + ho), 2.0 * math.pi, rel_tol=1e-9):
        raise DescriptionError(f"{d.get('_path', 'robot description')}: bumpers: half spans do not close the dodecagon")
    step = 2.0 * math.pi / n
    start = np.array([k * step - (he if k % 2 == 0 else ho) for k in range(n)])
    return np.column_stack([rc * np.cos(start), rc * np.sin(start)])
