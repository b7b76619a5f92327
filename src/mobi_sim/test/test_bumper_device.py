"""The sonar and bumper devices on a minimal in-process node (a Probe-spun node on a private
context): correctly typed, stamped messages at the right rates, truth that matches."""
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from sensor_msgs.msg import Range
from std_msgs.msg import String

from mobi_common.description import load_robot
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from mobi_common.testing import Probe
from mobi_interfaces.msg import BumperState
from mobi_sim.bumper_device import BumperDevice, BumperDeviceSettings
from mobi_sim.bumper_model import BumperRing
from mobi_sim.sonar_device import SonarDevice, SonarDeviceSettings
from mobi_sim.world import load_world

# a deep reliable reader: the tests publish bursts faster than the probe's executor takes them
DEEP = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE)
WORLD = load_world()
ROBOT = load_robot()


def stamp_s(h):
    return h.stamp.sec + 1e-9 * h.stamp.nanosec


@pytest.fixture
def probe():
    p = Probe("sim_devices_probe")
    try:
        yield p
    finally:
        p.close()


def _matched(probe, pub):
    probe.wait_for(lambda: pub.get_subscription_count() >= 1, 10.0, f"subscriber on {pub.topic_name}")


def test_sonar_device_publishes_ranges_and_truth(probe):
    probe.subscribe("sonar/range", Range, qos=DEEP)
    probe.subscribe("sim/truth/sonar", String, qos=DEEP)
    dev = SonarDevice(probe.node, WORLD, ROBOT, np.random.default_rng(3))
    _matched(probe, dev._pub)
    _matched(probe, dev._truth)
    body = SimpleNamespace(pose=np.array([5.0, 0.0, 0.0]))
    for i in range(201):                       # 0.2 s of sim time at 1 kHz physics
        dev.step(i * 1e-3, body)
    # 3 slots of 4 sensors at 10 Hz per sensor: a slot every 1/30 s, due at 0, 1/30, ..., 6/30
    n = 7 * 4
    assert dev.fired == n
    msgs = probe.wait_for_messages("sonar/range", n, timeout=10.0)
    truth = probe.wait_for_messages("sim/truth/sonar", n, timeout=10.0)
    assert len(msgs) == n
    fov = ROBOT["sonar"]["field_of_view"]
    by_sensor = {}
    for m in msgs:
        assert isinstance(m, Range)
        assert m.radiation_type == Range.ULTRASOUND
        assert m.field_of_view == pytest.approx(fov, rel=1e-6)
        assert m.min_range == pytest.approx(0.15, rel=1e-6) and m.max_range == pytest.approx(10.7, rel=1e-6)
        assert m.header.frame_id.startswith("sonar_")
        assert math.isinf(m.range) or m.min_range <= m.range <= m.max_range
        by_sensor.setdefault(int(m.header.frame_id[6:]), []).append(stamp_s(m.header))
    assert sorted(by_sensor) == list(range(12))
    # sensor 0 is in the first slot: fired at 0, 0.1, 0.2 s of sim time (10 Hz)
    np.testing.assert_allclose(sorted(by_sensor[0]), [0.0, 0.1, 0.2], atol=1e-9)
    slot_of = {k: i for i, sl in enumerate(dev.slots) for k in sl}
    for k, st in by_sensor.items():
        np.testing.assert_allclose(np.diff(sorted(st)), 0.1, atol=1e-6)
        assert min(st) == pytest.approx(slot_of[k] / 30.0, abs=1e-6)
    # the truth label of each reading: same frame, stamp and range
    labels = [json.loads(t.data) for t in truth]
    for m, lab in zip(msgs, labels):
        assert lab["frame_id"] == m.header.frame_id
        assert lab["stamp"] == pytest.approx(stamp_s(m.header), abs=1e-9)
        r = lab["range"]
        assert (float(r) == m.range) if isinstance(r, str) else r == pytest.approx(m.range, rel=1e-5)
        assert lab["mechanism"] in ("plane", "diffuse", "dihedral", "edge", "post", "multipath", "crosstalk", "none")
    # sensor 3 looks north at the plaster wall y = 1 from y = 0.325: a plane echo at 0.675 m
    north = [lab for lab in labels if lab["sensor"] == 3]
    assert north and all(lab["mechanism"] == "plane" and lab["owner"] == "corridor_north" for lab in north)
    for lab in north:
        assert lab["true_range"] == pytest.approx(1.0 - 0.325, abs=1e-9)
        assert lab["range"] == pytest.approx(0.675, rel=0.05)


def test_bumper_device_publishes_at_rate_and_on_change(probe):
    probe.subscribe("bumpers", BumperState, qos=DEEP)
    probe.subscribe("sim/truth/contacts", String, qos=DEEP)
    dev = BumperDevice(probe.node, WORLD, ROBOT, np.random.default_rng(0))
    _matched(probe, dev._pub)
    _matched(probe, dev._truth)
    ring = BumperRing.from_robot(ROBOT)
    apo3 = ring.edges((0, 0, 0))[4][3]
    body = SimpleNamespace(pose=np.array([5.0, 0.0, 0.0]))
    for i in range(200):                            # free for 0.2 s: 50 Hz -> due at 0, 0.02, ..., 0.18
        dev.step(i * 1e-3, body)
    body.pose = np.array([5.0, 1.0 - apo3 + 0.015, 0.0])  # bumper 3 (north) 15 mm into corridor_north
    dev.step(0.2005, body)                           # a change: published at once, off the 50 Hz grid
    msgs = probe.wait_for_messages("bumpers", 11, timeout=10.0)
    truth = probe.wait_for_messages("sim/truth/contacts", 11, timeout=10.0)
    assert len(msgs) == 11 == dev.published
    stamps = [stamp_s(m.header) for m in msgs]
    np.testing.assert_allclose(stamps[:10], np.arange(10) * 0.02, atol=1e-9)
    assert stamps[10] == pytest.approx(0.2005, abs=1e-9)
    for m in msgs:
        assert isinstance(m, BumperState) and m.header.frame_id == "base_link" and len(m.pressed) == 12
    assert not any(any(m.pressed) for m in msgs[:10])
    assert [k for k, p in enumerate(msgs[10].pressed) if p] == [2, 3, 4]   # planar contact
    lab = json.loads(truth[10].data)
    assert lab["pressed"] == [2, 3, 4] and lab["frame_id"] == "map"
    assert lab["stamp"] == pytest.approx(0.2005, abs=1e-9)
    for c in lab["contacts"]:
        assert c["owner"] == "corridor_north" and c["point"][1] == pytest.approx(1.0, abs=1e-9)
    centre = [c for c in lab["contacts"] if c["bumper"] == 3][0]
    assert centre["penetration"] == pytest.approx(0.015, abs=1e-6)
    assert centre["point"][0] == pytest.approx(5.0, abs=1e-6)


def test_in_lockstep_a_periodic_state_waits_for_the_tick_and_a_change_does_not(probe):
    """``defer`` (the sim in lockstep): the 50 Hz state of an unchanged ring is held until
    ``after_tick`` (no answer depends on it: it goes out while the base works); a change goes out
    at once, before the tick, and drops the held state it supersedes."""
    probe.subscribe("bumpers", BumperState, qos=DEEP)
    dev = BumperDevice(probe.node, WORLD, ROBOT, np.random.default_rng(0))
    dev.defer = True
    _matched(probe, dev._pub)
    ring = BumperRing.from_robot(ROBOT)
    apo3 = ring.edges((0, 0, 0))[4][3]
    body = SimpleNamespace(pose=np.array([5.0, 0.0, 0.0]))
    dev.step(0.0, body)                              # the first state is a change: out at once
    for k in range(1, 5):                            # one 20 ms period of 5 ms steps: due at 0.02
        dev.step(k * 0.005, body)
    assert dev.published == 1
    dev.after_tick()                                 # the tick is out: the held state follows
    assert dev.published == 2
    dev.step(0.04, body)                             # due and held ...
    body.pose = np.array([5.0, 1.0 - apo3 + 0.015, 0.0])
    dev.step(0.045, body)                            # ... then a press in the same period: at once
    assert dev.published == 3
    dev.after_tick()                                 # the held unpressed state was dropped
    assert dev.published == 3
    msgs = probe.wait_for_messages("bumpers", 3, timeout=10.0)
    assert [stamp_s(m.header) for m in msgs] == pytest.approx([0.0, 0.02, 0.045], abs=1e-9)
    assert not any(msgs[1].pressed) and [k for k, p in enumerate(msgs[2].pressed) if p] == [2, 3, 4]


def test_device_settings_are_checked():
    with pytest.raises(ValueError, match="crosstalk_guard"):
        SonarDeviceSettings(firing_order=tuple(range(12)), sensors_per_slot=4, crosstalk_guard=3).slots(12)
    with pytest.raises(ValueError, match="divide"):
        SonarDeviceSettings(sensors_per_slot=5)
    with pytest.raises(ValueError, match="permutation"):
        SonarDeviceSettings(firing_order=(0, 1, 2), sensors_per_slot=1).slots(12)
    with pytest.raises(ValueError, match="repeats"):
        SonarDeviceSettings(firing_order=(0, 0, 1), sensors_per_slot=1)
    assert SonarDeviceSettings().slots(12) == [[0, 3, 6, 9], [1, 4, 7, 10], [2, 5, 8, 11]]
    with pytest.raises(ValueError, match="50"):
        BumperDeviceSettings(rate=20.0)


def test_bumper_device_skips_work_only_while_clear(probe):
    # driving at 1 mm per step into corridor_north: the clearance shortcut must never hide a press
    dev = BumperDevice(probe.node, WORLD, ROBOT, np.random.default_rng(0))
    body = SimpleNamespace(pose=np.array([6.5, 0.0, 0.2]))
    first = None
    for i in range(700):
        body.pose = np.array([6.5, 0.0 + 1e-3 * i, 0.2])
        dev.step(i * 5e-3, body)
        truth = dev.model.press(body.pose).pressed
        np.testing.assert_array_equal(dev._last, truth)
        if truth.any() and first is None:
            first = i
    assert first is not None
    # the first press comes when the wall is `travel` inside the deepest bumper: with yaw 0.2 the
    # neighbours of the north bumper reach it first (p / cos 30 deg on a face-on wall is deeper)
    ring = BumperRing.from_robot(ROBOT)
    res = dev.model.press(np.array([6.5, 1e-3 * first, 0.2]))
    assert res.penetration.max() >= ring.travel and dev.model.press(
        np.array([6.5, 1e-3 * (first - 1), 0.2])).penetration.max() < ring.travel


def test_a_non_finite_body_pose_is_a_counted_rejection(probe):
    from mobi_common.node_util import Diagnostics

    probe.node.diag = Diagnostics(probe.node, "test")
    sonar = SonarDevice(probe.node, WORLD, ROBOT, np.random.default_rng(0))
    bump = BumperDevice(probe.node, WORLD, ROBOT, np.random.default_rng(0))
    bad = SimpleNamespace(pose=np.array([np.nan, 0.0, 0.0]))
    for i in range(50):
        sonar.step(i * 1e-3, bad)
        bump.step(i * 1e-3, bad)
    assert sonar.fired == 0 and bump.published == 0
    assert probe.node.diag.counts["sonar_bad_pose"] == 50
    assert probe.node.diag.counts["bumpers_bad_pose"] == 50
    good = SimpleNamespace(pose=np.array([5.0, 0.0, 0.0]))
    sonar.step(0.07, good)                                  # the slot due at 2/30 s fires
    bump.step(0.07, good)
    assert sonar.fired == 4 and bump.published == 1          # recovers at once


def test_batched_sonar_publishes_every_slot_at_its_own_pose_and_stamp(probe):
    """With ``batch`` set (as the sim node does) the slots due in a burst are queued and fired
    together at flush: same count, stamps and order as unbatched firing, each slot at the pose
    of the step it fell due in (the body moves during the burst)."""
    probe.subscribe("sonar/range", Range, qos=DEEP)
    probe.subscribe("sim/truth/sonar", String, qos=DEEP)
    dev = SonarDevice(probe.node, WORLD, ROBOT, np.random.default_rng(3))
    dev.batch = True
    _matched(probe, dev._pub)
    _matched(probe, dev._truth)
    body = SimpleNamespace(pose=np.array([5.0, 0.0, 0.0]))
    for i in range(101):                       # 0.1 s at 1 kHz; the body moves 1 mm per step in x
        body.pose[0] = 5.0 + 1e-3 * i          # in place, as OmniBody does: the queue must copy
        dev.step(i * 1e-3, body)
    assert dev.fired == 0 and len(dev._pending) == 4          # slots due at 0, 1/30, 2/30, 3/30 s
    dev.flush()
    assert dev.fired == 16 and not dev._pending
    msgs = probe.wait_for_messages("sonar/range", 16, timeout=10.0)
    truth = [json.loads(m.data) for m in probe.wait_for_messages("sim/truth/sonar", 16, timeout=10.0)]
    stamps = [stamp_s(m.header) for m in msgs]
    assert stamps == sorted(stamps)
    expected = np.repeat([k / 30 for k in range(4)], 4)
    assert np.allclose(stamps, expected, atol=1e-6)
    ring = dev.model.ring
    for m, tr in zip(msgs, truth):
        k = int(m.header.frame_id.removeprefix("sonar_"))
        t = tr["stamp"]
        step = math.ceil(t * 1e3 - 1e-6)        # the step at which the slot fell due
        S, th = ring.sensor_poses([5.0 + 1e-3 * step, 0.0, 0.0], [k])
        assert np.allclose(tr["origin"], S[0], atol=1e-9) and tr["sensor"] == k
    # a device stepped without flushes never holds more than max_batch slots
    dev.max_batch = 2
    for i in range(101, 300):
        dev.step(i * 1e-3, body)
        assert len(dev._pending) < 2


def test_fire_many_is_the_physics_of_one_slot_at_a_time():
    """fire_many over several slots = fire per slot (no fading, no noise: deterministic), and
    crosstalk stays within a slot even when two slots fire from the same pose."""
    from mobi_sim.sonar_model import SonarModel, SonarModelSettings, SonarRing, SonarScene

    model = SonarModel(SonarScene.from_world(WORLD), SonarRing.from_robot(ROBOT),
                       SonarModelSettings(fading_sigma=0.0, noise_rel=0.0))
    rng = np.random.default_rng(0)
    shots = [([1.0, 0.0, 0.0], [0, 3, 6, 9]), ([1.0, 0.0, 0.0], [1, 4, 7, 10]),
             ([6.0, 0.3, 0.7], [2, 5, 8, 11]), ([12.0, -0.2, 2.0], [0, 6])]
    many = model.fire_many(shots, rng)
    assert [len(m) for m in many] == [4, 4, 4, 2]
    mechs = set()
    for (pose, sensors), got in zip(shots, many):
        one = model.fire(pose, sensors, rng, simultaneous=True)
        for a, b in zip(got, one):
            assert (a.sensor, a.mechanism, a.owner, a.via) == (b.sensor, b.mechanism, b.owner, b.via)
            assert a.true_range == pytest.approx(b.true_range, abs=1e-12) or (
                math.isinf(a.true_range) and math.isinf(b.true_range))
            if a.mechanism == "crosstalk":
                assert int(a.via.removeprefix("sonar_")) in sensors
            mechs.add(a.mechanism)
    assert len(mechs) >= 3
    assert model.fire_many([], rng) == []
