"""mobi_base.safety: contact runs, the creep's contact rules, the e-stop latch, the sonar guard's
closed forms, the link watchdog, the stop ramp."""
import math
import subprocess
import sys

import numpy as np
import pytest

from mobi_base import safety as sf

S = sf.SafetySettings()


def pressed(*ks, n=12):
    return [k in ks for k in range(n)]


def test_pure_module():
    code = "import sys, mobi_base.safety; assert 'rclpy' not in sys.modules, sorted(sys.modules)"
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("ks, runs", [
    ((), []), ((3,), [[3]]), ((2, 3), [[2, 3]]), ((11, 0, 1), [[11, 0, 1]]), ((0, 11), [[11, 0]]),
    ((1, 5, 6), [[1], [5, 6]]), (tuple(range(12)), [list(range(12))]),
])
def test_contact_runs(ks, runs):
    got = sf.contact_runs(pressed(*ks))
    assert sorted(map(sorted, got)) == sorted(map(sorted, runs))


def test_settings_are_validated():
    for bad in (dict(creep_max_speed=0.0), dict(guard_decel=-1.0), dict(link_timeout=float("nan")),
                dict(max_contacts=0), dict(frontal_half_angle=4.0), dict(guard_margin=-0.1)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            sf.SafetySettings(**bad)


# ---- guard closed forms -------------------------------------------------------------------------

def test_guard_speed_inverts_the_stopping_distance():
    a, L, m = 0.5, 0.15, 0.1
    for d in (0.11, 0.3, 0.8, 2.0, 7.5):
        v = sf.guard_speed(d, a, L, m)
        assert v > 0 and sf.stopping_distance(v, a, L, m) == pytest.approx(d, rel=1e-12)
    assert sf.guard_speed(m, a, L, m) == 0.0 and sf.guard_speed(0.0, a, L, m) == 0.0
    assert sf.guard_speed(math.inf, a, L, m) == math.inf
    assert sf.guard_speed(1.0, a, 0.0, 0.0) == pytest.approx(math.sqrt(2 * a * 1.0))   # v^2 = 2 a d
    vs = [sf.guard_speed(d, a, L, m) for d in np.linspace(0.1, 3, 50)]
    assert np.all(np.diff(vs) > 0)


def test_sonar_guard_free_distance_and_cap():
    angles = np.radians(np.arange(12) * 30.0)
    g = sf.SonarGuard(angles, 0.325, 0.345, S)
    assert g.free_distance(0.0, 0.0) == (math.inf, None)
    g.update(0, 1.2, 0.0)
    g.update(1, 0.5, 0.0)             # 30 deg off: (m + r) cos 30 - R
    g.update(3, 0.2, 0.0)             # 90 deg off: outside the cone
    d, k = g.free_distance(0.0, 0.1)
    assert k == 1 and d == pytest.approx((0.325 + 0.5) * math.cos(math.radians(30)) - 0.345)
    d, k = g.free_distance(math.radians(-30), 0.1)
    assert k == 0 and d == pytest.approx((0.325 + 1.2) * math.cos(math.radians(30)) - 0.345)
    cap, d, k = g.speed_cap(0.0, 0.1)
    assert cap == pytest.approx(sf.guard_speed(d, S.guard_decel, S.guard_latency, S.guard_margin))
    assert g.free_distance(0.0, 0.1 + S.sonar_max_age + 0.01) == (math.inf, None)   # stale
    g.update(0, -math.inf, 1.0)      # closer than the minimum range
    assert g.speed_cap(0.0, 1.0)[0] == 0.0
    g.update(0, 0.8, 2.0)
    g.update(0, math.inf, 2.1)       # no echo right after an echo: a dropout, the echo holds
    assert g.free_distance(-0.5, 2.1)[0] == pytest.approx((0.325 + 0.8) * math.cos(0.5) - 0.345)
    g.update(0, math.inf, 2.0 + S.sonar_max_age + 0.01)   # the echo is old: nothing ahead
    assert g.speed_cap(0.0, 2.0 + S.sonar_max_age + 0.01)[0] == math.inf
    with pytest.raises(ValueError, match="NaN"):
        g.update(0, math.nan, 2.0)
    with pytest.raises(ValueError, match="out of range"):
        g.update(12, 1.0, 2.0)


# ---- creep contact rules ------------------------------------------------------------------------

def run_monitor(seq, settings=S, direction=0.0, dt=0.02, speed=0.1):
    """Feed (pressed tuple, steps) pairs; return the first hard-contact text (or None) and the monitor."""
    m = sf.ContactMonitor(settings)
    t, x = 0.0, 0.0
    for ks, steps in seq:
        for _ in range(steps):
            t += dt
            x += speed * dt
            r = m.update(t, pressed(*ks), direction, x)
            if r is not None:
                return r, m
    return None, m


def test_a_brush_along_the_side_is_allowed():
    r, m = run_monitor([((2,), 20), ((2, 3), 10), ((3,), 40), ((3, 4), 10), ((4,), 20), ((), 20)])
    assert r is None and m.contacts == 1 and m.max_bumpers == 2


@pytest.mark.parametrize("seq, direction, text", [
    ([((2, 3, 4), 1)], 0.0, "planar"),
    ([((3, 9), 1)], 0.0, "separate contacts"),
    ([((1,), 1)], 0.0, "deg from the direction"),                      # bumper 1 is 30 deg off the front
    ([((4,), 1)], math.radians(100), "deg from the direction"),        # travelling towards bumper 4
    ([((2, 3), 60)], 0.0, "vertex contact"),                           # 1.2 s > max_pair_time
    ([((3,), 600)], 0.0, "travelled in contact"),                      # 12 s at 0.1 m/s = 1.2 m
])
def test_hard_contacts(seq, direction, text):
    r, _ = run_monitor(seq, direction=direction)
    assert r is not None and text in r, r


def test_contact_time_and_recurrence_bounds():
    r, _ = run_monitor([((3,), 600)], speed=0.0)                        # a stall: 12 s, no travel
    assert r is not None and "one contact for" in r
    knock = [((3,), 5), ((), 10)] * 6                                   # 6 separate knocks in 1.8 s
    r, m = run_monitor(knock)
    assert r is not None and "recurring" in r and m.contacts == S.max_contacts + 1
    chatter = [((3,), 2), ((), 2)] * 20                                 # 40 ms gaps < debounce
    r, m = run_monitor(chatter)
    assert r is None and m.contacts == 1


def test_a_door_edge_sliding_past_the_shell_presses_at_most_two_neighbours():
    """Against the simulator's bumper model: a point (wall end) passing the side of the shell at any
    depth between travel and depth presses one bumper, or the two meeting at a vertex, and the pair
    lasts at most 0.58 * depth of travel."""
    bm = pytest.importorskip("mobi_sim.bumper_model")
    from mobi_common.description import load_robot
    robot = load_robot()
    ring = bm.BumperRing.from_robot(robot)
    apo3 = 0.345 * math.cos(math.radians(13))                           # bumper 3 (odd, 13 deg half span)
    for delta in (0.011, 0.02, 0.029):
        model = bm.BumperModel(ring, np.array([[0.0, 0.0, 0.0, 5.0]]), ["jamb"])  # wall end at the origin
        y = -(apo3 - delta)                                             # robot passes with its left side
        pair_len, ds, seen = 0.0, 0.001, set()
        for x in np.arange(-0.6, 0.6, ds):
            res = model.press([x, y, 0.0])
            runs = sf.contact_runs(res.pressed)
            assert len(runs) <= 1 and all(len(r) <= 2 for r in runs), (delta, x, runs)
            if runs:
                seen.add(tuple(sorted(runs[0])))
                if len(runs[0]) == 2:
                    pair_len += ds
        assert (3,) in seen
        assert pair_len <= 2 * 0.58 * delta + 2 * ds                    # two vertex crossings


# ---- latch ----------------------------------------------------------------------------------

def test_latch_rising_edge_reset_and_gate():
    e = sf.EStopLatch()
    assert not e.on_bumpers(pressed())
    assert e.on_bumpers(pressed(0)) and e.active and e.reason == sf.REASON_BUMPER
    assert "bumpers [0]" in e.reason_text and e.bumpers[0]
    assert np.all(e.gate([0.3, 0.2, 0.1]) == 0.0)
    assert not e.on_bumpers(pressed(0, 1))                              # already latched: keeps the reason
    e.trip(sf.REASON_WATCHDOG, "x")
    assert e.reason == sf.REASON_BUMPER
    text = e.reset()
    assert not e.active and "acknowledged bumpers [0, 1]" in text
    assert not e.on_bumpers(pressed(0, 1))                              # still held: acknowledged
    g = e.gate([0.4, 0.0, 0.2])                                         # into bumpers 0 and 1: removed
    assert g[0] <= 1e-12 and g[2] == 0.2
    u1 = np.array([math.cos(math.pi / 6), math.sin(math.pi / 6)])
    assert g[:2] @ u1 <= 1e-12
    np.testing.assert_allclose(e.gate([-0.4, 0.0, 0.0]), [-0.4, 0.0, 0.0])   # backing off is free
    assert not e.on_bumpers(pressed(0))                                 # bumper 1 released
    assert e.on_bumpers(pressed(0, 1))                                  # ... pressed again: a new press
    assert e.trips == 2


def test_latch_in_a_creep():
    e = sf.EStopLatch()
    m = sf.ContactMonitor(S)
    assert not e.on_bumpers(pressed(3), m, 0.1, 0.0, 0.0)
    assert not e.active and e.ack[3]
    assert not e.on_bumpers(pressed(3), None, 0.2)                     # creep over, still held: no trip
    assert e.on_bumpers(pressed(2, 3, 4), sf.ContactMonitor(S), 0.3, 0.0, 0.0)
    assert e.reason == sf.REASON_HARD_CONTACT and "planar" in e.reason_text
    with pytest.raises(ValueError):
        e.on_bumpers([True] * 5)


# ---- watchdog and ramp ----------------------------------------------------------------------

def test_link_watchdog_states():
    w = sf.LinkWatchdog(1.0)
    assert not w.update(100.0) and w.state == "waiting"                # nothing heard: not armed
    w.activity(10.0)
    assert not w.update(10.9) and not w.update(11.0)
    assert w.update(11.01) and w.tripped and w.tripped_at == 11.01
    assert not w.update(12.0)                                           # trips once
    w.activity(12.0)                                                    # a heartbeat: still stopped
    assert w.tripped
    assert w.stale(0.0).startswith("unstamped") and "before the link watchdog tripped" in w.stale(10.5)
    assert w.stale(11.5) == ""
    assert w.command(12.5) and w.state == "ok"
    assert not w.command(12.6)
    assert w.stale(0.0) == "" and w.stale(11.0) != "" and w.stale(12.5) == ""   # after the trip cleared
    assert w.silence(13.0) == pytest.approx(0.4)
    off = sf.LinkWatchdog(0.0)
    off.activity(0.0)
    assert not off.update(1e6)
    with pytest.raises(ValueError):
        sf.LinkWatchdog(-1.0)


def test_stop_ramp():
    r = sf.StopRamp([0.4, 0.3, 0.2], 1.0, 0.5, 1.0)                    # |v| = 0.5 -> 1 s; w 0.2 -> 0.2 s
    assert r.duration == pytest.approx(1.0)
    np.testing.assert_allclose(r(1.5), [0.2, 0.15, 0.1])
    assert np.all(r(2.0) == 0.0) and r.done(2.0) and not r.done(1.9)


def test_guard_text_reads_back_to_the_echoing_point():
    """The guard's OBSTRUCTED message (what the planner gets) gives back the sensor, the free distance,
    the travel direction, and from them the echoing point on that sensor's axis."""
    angles = [2 * math.pi * k / 12 for k in range(12)]
    g = sf.SonarGuard(angles, 0.30, 0.325, S)
    g.update(11, 0.33, 10.0)                                    # sonar_11 (-30 deg) sees 0.33 m
    direction = math.radians(11.0)
    free, k = g.free_distance(direction, 10.0)
    assert k == 11
    text = "obstructed: " + sf.guard_text(k, free, direction, 0.0)
    k2, free2, d2 = sf.parse_guard_text(text)
    assert (k2, free2) == (11, round(free, 2)) and abs(d2 - direction) < math.radians(0.5)
    p = sf.guard_obstacle(k2, free2, d2, angles, 0.325)
    true = (0.30 + 0.33) * np.array([math.cos(angles[11]), math.sin(angles[11])])
    assert np.linalg.norm(p - true) < 0.01, (p, true)
    assert sf.parse_guard_text("obstructed: something else") is None
    assert sf.guard_obstacle(12, 0.1, 0.0, angles, 0.325) is None
