"""Key -> body velocity command logic of ``mobi teleop`` (pure: no rclpy, no terminal).

The omni base translates in any direction and rotates independently (docs/base.md), so the keys
are teleop_twist_keyboard's grid read as directions on the floor, plus two rotation keys:

    u  i  o        forward-left   forward   forward-right
    j  k  l        left (strafe)  STOP      right (strafe)
    m  ,  .        back-left      back      back-right
    a / d          rotate left (counter-clockwise, +z) / right (clockwise)
    q / z          all speeds one step up / down
    w / x          linear speed one step up / down
    e / c          angular speed one step up / down
    space, k       stop now
    R then y       reset a latched e-stop (base/reset_estop); any other key cancels
    Ctrl-C, Ctrl-D quit

A key holds its motion while it repeats: with no key for ``key_timeout`` (longer than a terminal's
auto-repeat delay) the motion ends, the command is zero for ``stop_tail`` (an explicit stop the
base acts on at once) and then the tool falls silent, leaving the base's cmd_vel watchdog to hold
it stopped (and to stop it if the tool dies). Diagonal keys move at the linear speed along the
diagonal, not faster: (vx, vy) = v (dx, dy) / |(dx, dy)|. Units: m/s, rad/s, body frame (REP-103:
x forward, y left, z up). Times are seconds of one monotonic clock chosen by the caller.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Optional

#: key -> (dx, dy) direction on the floor, body frame
TRANSLATE = {"i": (1, 0), ",": (-1, 0), "j": (0, 1), "l": (0, -1),
             "u": (1, 1), "o": (1, -1), "m": (-1, 1), ".": (-1, -1)}
#: key -> sign of the yaw rate
ROTATE = {"a": 1, "d": -1}
STOP_KEYS = {" ", "k"}
#: key -> (linear step, angular step)
SPEED_KEYS = {"q": (1, 1), "z": (-1, -1), "w": (1, 0), "x": (-1, 0), "e": (0, 1), "c": (0, -1)}
RESET_KEY = "R"
CONFIRM_KEY = "y"
QUIT_KEYS = {"\x03", "\x04"}

NAMES = {"i": "forward", ",": "back", "j": "left", "l": "right", "u": "forward-left",
         "o": "forward-right", "m": "back-left", ".": "back-right", "a": "rotate left", "d": "rotate right"}

HELP = """\
Mobi teleop: hold a key to move, release to stop.
   u    i    o        a / d : rotate left / right
   j    k    l        q / z : all speeds up / down
   m    ,    .        w / x : linear speed up / down    e / c : angular speed up / down
 space or k: stop     R then y: reset a latched e-stop     Ctrl-C: quit"""


@dataclass(frozen=True)
class TeleopSettings:
    linear_steps: tuple = field(default=(0.05, 0.1, 0.15, 0.2, 0.3, 0.4),
                                metadata={"description": "linear speeds the q/z and w/x keys step through [m/s]"})
    angular_steps: tuple = field(default=(0.1, 0.2, 0.3, 0.45, 0.6),
                                 metadata={"description": "yaw rates the q/z and e/c keys step through [rad/s]"})
    linear_index: int = field(default=3, metadata={"description": "starting linear step (0.2 m/s)"})
    angular_index: int = field(default=2, metadata={"description": "starting angular step (0.3 rad/s)"})
    key_timeout: float = field(default=0.6, metadata={
        "description": "a motion ends this long after its key's last repeat [s]; above a terminal's "
                       "auto-repeat delay (X: 0.5-0.66 s)"})
    stop_tail: float = field(default=0.3, metadata={"description": "zero commands after a motion ends [s]"})
    confirm_timeout: float = field(default=5.0, metadata={"description": "the e-stop reset's confirmation window [s]"})

    def __post_init__(self):
        for name in ("linear_steps", "angular_steps"):
            steps = getattr(self, name)
            if not steps or any(not (s > 0 and math.isfinite(s)) for s in steps) or list(steps) != sorted(steps):
                raise ValueError(f"{name}: increasing positive speeds, got {steps}")
        if not 0 <= self.linear_index < len(self.linear_steps):
            raise ValueError(f"linear_index {self.linear_index} outside 0..{len(self.linear_steps) - 1}")
        if not 0 <= self.angular_index < len(self.angular_steps):
            raise ValueError(f"angular_index {self.angular_index} outside 0..{len(self.angular_steps) - 1}")
        for name in ("key_timeout", "stop_tail", "confirm_timeout"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0")


def with_start_speeds(s: TeleopSettings, linear: float | None, angular: float | None) -> TeleopSettings:
    """``s`` starting at the step nearest to ``linear`` / ``angular`` (None: unchanged)."""
    kw = {}
    if linear is not None:
        kw["linear_index"] = min(range(len(s.linear_steps)), key=lambda i: abs(s.linear_steps[i] - linear))
    if angular is not None:
        kw["angular_index"] = min(range(len(s.angular_steps)), key=lambda i: abs(s.angular_steps[i] - angular))
    return dataclasses.replace(s, **kw)


@dataclass
class EStopView:
    """What the base last said on base/estop (None: nothing heard yet)."""
    active: Optional[bool] = None
    reason: str = ""
    latched: bool = True      # False: the link watchdog's stop, which the next command clears


class Teleop:
    """The state machine; ``key(ch, now)`` returns actions for the caller ("reset_estop", "quit")."""

    def __init__(self, settings: TeleopSettings = TeleopSettings()):
        self.s = settings
        self.linear_index = settings.linear_index
        self.angular_index = settings.angular_index
        self.direction: tuple[float, float, float] | None = None   # (dx, dy, dw) of the held key
        self.motion_name = "stopped"
        self.last_key_time = -math.inf
        self.stopped_at = -math.inf          # when the last motion ended (for the zero tail)
        self.confirm_until: float | None = None
        self.estop = EStopView()
        self.note = ""

    # --- speeds ---------------------------------------------------------------------------
    @property
    def linear(self) -> float:
        return self.s.linear_steps[self.linear_index]

    @property
    def angular(self) -> float:
        return self.s.angular_steps[self.angular_index]

    def _step(self, dl: int, da: int) -> None:
        self.linear_index = min(max(self.linear_index + dl, 0), len(self.s.linear_steps) - 1)
        self.angular_index = min(max(self.angular_index + da, 0), len(self.s.angular_steps) - 1)

    # --- keys -----------------------------------------------------------------------------
    def key(self, ch: str, now: float) -> list[str]:
        if ch in QUIT_KEYS:
            self._end_motion(now)
            return ["quit"]
        if self.confirm_until is not None:
            pending, self.confirm_until = self.confirm_until, None
            if ch == CONFIRM_KEY and now <= pending:
                self.note = "resetting the e-stop..."
                return ["reset_estop"]
            self.note = "e-stop reset cancelled" if now <= pending else "e-stop reset: confirmation timed out"
            # the key also does what it normally does (a motion key moves)
        if ch == RESET_KEY:
            self._end_motion(now)
            if self.estop.active and self.estop.latched:
                self.confirm_until = now + self.s.confirm_timeout
                self.note = f"reset the latched e-stop ({self.estop.reason})? press y to confirm"
            else:
                self.note = ("the link watchdog's stop clears on the next motion key" if self.estop.active
                         else "no latched e-stop to reset")
            return []
        if ch in TRANSLATE:
            dx, dy = TRANSLATE[ch]
            self._move((dx, dy, 0.0), NAMES[ch], now)
        elif ch in ROTATE:
            self._move((0.0, 0.0, float(ROTATE[ch])), NAMES[ch], now)
        elif ch in STOP_KEYS:
            self._end_motion(now)
        elif ch in SPEED_KEYS:
            self._step(*SPEED_KEYS[ch])
            if self.direction is not None:       # a speed key does not end the motion it scales
                self.last_key_time = now
        elif ch in ("\r", "\n"):
            pass
        else:
            self.note = f"unknown key {ch!r}"
        return []

    def _move(self, direction, name: str, now: float) -> None:
        self.direction = direction
        self.motion_name = name
        self.last_key_time = now
        if not self.note.startswith("reset"):
            self.note = ""

    def _end_motion(self, now: float) -> None:
        if self.direction is not None:
            self.stopped_at = now
        self.direction = None
        self.motion_name = "stopped"

    def set_estop(self, active: bool, reason: str, latched: bool = True) -> None:
        self.estop = EStopView(bool(active), reason, bool(latched))
        if not active and self.confirm_until is not None:
            self.confirm_until = None

    def reset_answer(self, success: bool, message: str) -> None:
        self.note = f"e-stop reset: {message}" if success else f"e-stop reset failed: {message}"

    # --- output ---------------------------------------------------------------------------
    def update(self, now: float) -> None:
        """End a motion whose key stopped repeating; expire a pending confirmation."""
        if self.direction is not None and now - self.last_key_time > self.s.key_timeout:
            self.stopped_at = self.last_key_time + self.s.key_timeout
            self.direction = None
            self.motion_name = "stopped"
        if self.confirm_until is not None and now > self.confirm_until:
            self.confirm_until = None
            self.note = "e-stop reset: confirmation timed out"

    def command(self, now: float) -> tuple[float, float, float] | None:
        """(vx, vy, wz) to publish now; zeros during the stop tail; None: publish nothing."""
        self.update(now)
        if self.direction is not None:
            dx, dy, dw = self.direction
            norm = math.hypot(dx, dy)
            if norm > 0:
                return (self.linear * dx / norm, self.linear * dy / norm, 0.0)
            return (0.0, 0.0, self.angular * dw)
        if now - self.stopped_at <= self.s.stop_tail:
            return (0.0, 0.0, 0.0)
        return None

    def status(self) -> str:
        if self.estop.active is None:
            es = "e-stop: unknown (no base/estop yet)"
        elif self.estop.active and self.estop.latched:
            es = f"E-STOP LATCHED ({self.estop.reason}): R to reset"
        elif self.estop.active:
            es = f"e-stop: link watchdog ({self.estop.reason}); a motion key clears it"
        else:
            es = "e-stop: clear"
        text = (f"speed {self.linear:.2f} m/s  turn {self.angular:.2f} rad/s | {self.motion_name} | {es}")
        if self.note:
            text += f" | {self.note}"
        return text
