"""The teleop's key -> command logic (pure): directions, speeds, release, e-stop reset confirmation."""
import math
import subprocess
import sys

import pytest

from mobi_cli.teleop_keys import TRANSLATE, Teleop, TeleopSettings, with_start_speeds

S = TeleopSettings()


def test_core_imports_no_rclpy():
    code = "import sys, mobi_cli.teleop_keys, mobi_cli.stats, mobi_cli.yaml_msg; print('rclpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


@pytest.mark.parametrize("key,direction", sorted(TRANSLATE.items()))
def test_eight_directions_at_the_linear_speed(key, direction):
    t = Teleop(S)
    t.key(key, 0.0)
    vx, vy, wz = t.command(0.0)
    assert wz == 0.0
    assert math.hypot(vx, vy) == pytest.approx(S.linear_steps[S.linear_index], abs=1e-12)
    ang = math.atan2(direction[1], direction[0])
    assert math.atan2(vy, vx) == pytest.approx(ang, abs=1e-12)


def test_forward_left_strafe_and_rotation_signs():
    t = Teleop(S)
    t.key("i", 0.0)
    assert t.command(0.0) == (0.2, 0.0, 0.0)
    t.key("j", 0.1)
    assert t.command(0.1) == (0.0, 0.2, 0.0)        # y left (REP-103)
    t.key("a", 0.2)
    assert t.command(0.2) == (0.0, 0.0, 0.3)        # counter-clockwise = +z
    t.key("d", 0.3)
    assert t.command(0.3) == (0.0, 0.0, -0.3)


def test_release_gives_zero_tail_then_silence():
    t = Teleop(S)
    t.key("i", 0.0)
    t.key("i", 0.5)                                  # auto-repeat keeps it going
    assert t.command(1.0)[0] > 0
    assert t.command(0.5 + S.key_timeout - 1e-6)[0] > 0
    assert t.command(0.5 + S.key_timeout + 0.01) == (0.0, 0.0, 0.0)
    assert t.command(0.5 + S.key_timeout + S.stop_tail - 0.01) == (0.0, 0.0, 0.0)
    assert t.command(0.5 + S.key_timeout + S.stop_tail + 0.01) is None
    assert t.motion_name == "stopped"


def test_stop_key_stops_at_once():
    t = Teleop(S)
    t.key("o", 0.0)
    t.key(" ", 0.1)
    assert t.command(0.1) == (0.0, 0.0, 0.0)
    assert t.command(0.1 + S.stop_tail + 0.01) is None
    assert Teleop(S).command(0.0) is None            # nothing pressed ever: silent


def test_speed_steps_clamp_at_the_table_ends():
    t = Teleop(S)
    for _ in range(10):
        t.key("q", 0.0)
    assert (t.linear, t.angular) == (S.linear_steps[-1], S.angular_steps[-1])
    for _ in range(10):
        t.key("x", 0.0)
    assert t.linear == S.linear_steps[0] and t.angular == S.angular_steps[-1]
    t.key("c", 0.0)
    assert t.angular == S.angular_steps[-2]
    t.key("u", 1.0)
    vx, vy, _ = t.command(1.0)
    assert vx == pytest.approx(S.linear_steps[0] / math.sqrt(2)) and vy == pytest.approx(vx)


def test_reset_needs_a_latched_estop_and_confirmation():
    t = Teleop(S)
    assert t.key("R", 0.0) == []                     # nothing latched
    t.set_estop(True, "bumper")
    assert "LATCHED" in t.status()
    assert t.key("R", 1.0) == []
    assert "press y" in t.note
    assert t.key("n", 1.5) == []                     # any other key cancels
    assert t.key("y", 1.6) == []                     # a late y is just a key
    t.key("R", 2.0)
    assert t.key("y", 2.0 + S.confirm_timeout - 0.1) == ["reset_estop"]
    t.key("R", 10.0)
    assert t.key("y", 10.0 + S.confirm_timeout + 0.1) == []       # timed out


def test_watchdog_stop_is_not_reset_by_key():
    t = Teleop(S)
    t.set_estop(True, "link watchdog", latched=False)
    assert t.key("R", 0.0) == [] and t.confirm_until is None
    assert "LATCHED" not in t.status()


def test_quit_and_settings_validation():
    t = Teleop(S)
    t.key("i", 0.0)
    assert t.key("\x03", 0.1) == ["quit"]
    assert t.command(0.1) == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        TeleopSettings(linear_steps=(0.2, 0.1))
    with pytest.raises(ValueError):
        TeleopSettings(linear_index=99)
    assert with_start_speeds(S, 0.31, 0.59).linear_steps[with_start_speeds(S, 0.31, None).linear_index] == 0.3
