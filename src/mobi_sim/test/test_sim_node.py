"""The sim node in-process (its own context and executor thread) against a Probe: wheel commands move
the ground truth as the kinematics says, /clock and wheels/state are right, bad input is a counted
rejection, devices plug in (or are reported missing), and the rate parameter paces the clock."""
import math
import textwrap
import threading
import time
from contextlib import contextmanager

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from mobi_base.kinematics import forward, inverse
from mobi_common import se2
from mobi_common.description import RobotGeometry, load_robot
from mobi_common.node_util import RELIABLE_QOS, SENSOR_QOS
from mobi_common.testing import Probe
from mobi_sim import topics
from mobi_sim.sim_node import SimNode
from mobi_sim.testing import running_sim
from mobi_sim.world import WorldError

GEOM = RobotGeometry.from_description(load_robot())
NAMES = ["wheel_0", "wheel_1", "wheel_2"]
EXACT = dict(radius_sigma=0.0, slip_sigma=0.0, motor_tau=0.0)


#: In-process tests share the GIL with their probe: an unbounded (rate 0) sim with no devices runs
#: ~1000x real time and starves a probe in the same process of CPU (measured: it received ~40 of
#: 50 000 wheel states per second). Tests that must see the stream run the sim at this bounded
#: rate instead; out-of-process runs (launcher, bench) use rate 0.
FAST = 20.0


def command(v) -> JointState:
    return JointState(name=list(NAMES), velocity=[float(x) for x in v])


def yaw_of(msg: Odometry) -> float:
    q = msg.pose.pose.orientation
    return 2.0 * math.atan2(q.z, q.w)


def pose_of(msg: Odometry) -> np.ndarray:
    return np.array([msg.pose.pose.position.x, msg.pose.pose.position.y, yaw_of(msg)])


def t_of(msg) -> float:
    st = msg.header.stamp
    return st.sec + st.nanosec * 1e-9


def arc(twist, T):
    vx, vy, w = twist
    th = w * T
    return np.array([(vx * math.sin(th) - vy * (1 - math.cos(th))) / w,
                     (vx * (1 - math.cos(th)) + vy * math.sin(th)) / w, th])


def relative(p1, p2):
    """p2 seen from p1 (p1^-1 composed with p2)."""
    return se2.compose(se2.inverse(p1), p2)


def test_wheel_command_moves_ground_truth_as_the_kinematics_says():
    cmd = inverse(0.3, -0.1, 0.25, GEOM)
    with running_sim(rate=FAST, collide=False, command_timeout=0.0, **EXACT) as sim, Probe("p1") as probe:
        probe.subscribe(topics.GROUND_TRUTH, Odometry, SENSOR_QOS)
        pub = probe.node.create_publisher(JointState, topics.WHEELS_COMMAND, RELIABLE_QOS)
        probe.wait_for(lambda: pub.get_subscription_count() > 0, 10, "sim subscribed to wheels/command")
        pub.publish(command(cmd))
        want = np.array(forward(cmd, GEOM))
        msgs = probe.messages[topics.GROUND_TRUTH]

        def moving():
            ok = [m for m in msgs if np.allclose([m.twist.twist.linear.x, m.twist.twist.linear.y,
                                                  m.twist.twist.angular.z], want, atol=1e-9)]
            return ok if len(ok) >= 20 else None

        ok = probe.wait_for(moving, 20, "ground truth moving with the commanded twist")
        a, b = ok[1], ok[-1]
        assert a.header.frame_id == "map" and a.child_frame_id == "base_link"
        T = t_of(b) - t_of(a)
        assert T > 0.3
        got, expect = relative(pose_of(a), pose_of(b)), arc(want, T)
        np.testing.assert_allclose(got[:2], expect[:2], atol=1e-9)
        assert abs(math.remainder(got[2] - expect[2], 2 * math.pi)) < 1e-9     # yaw, wrapped
        assert sim.diag.counts == {}


def test_clock_and_wheel_state():
    with running_sim(rate=FAST, collide=False, command_timeout=0.0, **EXACT) as sim, Probe("p2") as probe:
        probe.subscribe(topics.WHEELS_STATE, JointState, SENSOR_QOS)
        clock_sub = probe.subscribe(topics.CLOCK, Clock, topics.CLOCK_QOS, keep=200)
        clocks = probe.wait_for_messages(topics.CLOCK, 20, 20)
        probe.node.destroy_subscription(clock_sub)
        ts = [c.clock.sec + c.clock.nanosec * 1e-9 for c in list(clocks)]
        assert all(b > a for a, b in zip(ts, ts[1:]))                        # strictly increasing
        dt_ns = int(round(1e9 / 200.0))
        assert all((c.clock.sec * 1_000_000_000 + c.clock.nanosec) % dt_ns == 0 for c in clocks)
        pub = probe.node.create_publisher(JointState, topics.WHEELS_COMMAND, RELIABLE_QOS)
        probe.wait_for(lambda: pub.get_subscription_count() > 0, 10, "match")
        cmd = np.array([2.0, -1.0, 0.5])
        pub.publish(command(cmd))
        states = probe.messages[topics.WHEELS_STATE]
        probe.wait_for(lambda: sum(1 for m in states if abs(m.velocity[0] - 2.0) < 0.01) >= 10, 20,
                       "wheel state at the commanded rate")
        tick = 2 * math.pi / int(load_robot()["wheels"]["encoder_ticks"])
        ms = list(states)
        for m in ms:
            assert list(m.name) == NAMES
            q = np.array(m.position) / tick
            np.testing.assert_allclose(q, np.round(q), atol=1e-6)             # whole ticks
            assert round(t_of(m) * 1e9) % 20_000_000 == 0                     # 50 Hz, sim time
        # velocity is the difference quotient of the quantized positions
        for a, b in zip(ms, ms[1:]):
            if round((t_of(b) - t_of(a)) * 1e9) == 20_000_000:
                np.testing.assert_allclose(b.velocity, (np.array(b.position) - np.array(a.position)) / 0.02,
                                           atol=1e-6)
        late = [m for m in ms if abs(m.velocity[0] - 2.0) < 0.01]
        np.testing.assert_allclose(late[-1].velocity, cmd, atol=2 * tick / 0.02)


def test_malformed_commands_are_counted_rejections():
    bad = [
        JointState(name=[], velocity=[1.0, 1.0, 1.0]),
        JointState(name=list(NAMES), velocity=[1.0, 1.0]),
        JointState(name=["wheel_0", "wheel_1", "pan"], velocity=[1.0, 1.0, 1.0]),
        JointState(name=list(NAMES), velocity=[1.0, float("nan"), 1.0]),
        JointState(name=["wheel_0", "wheel_1"], velocity=[1.0, 1.0]),
        JointState(name=["wheel_0", "wheel_0", "wheel_1"], velocity=[1.0, 1.0, 1.0]),
        JointState(name=list(NAMES), velocity=[1.0, float("inf"), 1.0]),
    ]
    with running_sim(rate=FAST, **EXACT) as sim, Probe("p3") as probe:
        probe.subscribe(topics.GROUND_TRUTH, Odometry, SENSOR_QOS)
        probe.subscribe("/diagnostics", DiagnosticArray, 10)
        pub = probe.node.create_publisher(JointState, topics.WHEELS_COMMAND, RELIABLE_QOS)
        probe.wait_for(lambda: pub.get_subscription_count() > 0, 10, "match")
        for m in bad:
            pub.publish(m)
        want = {"rejected.wheel_command_no_names": "1", "rejected.wheel_command_length": "1",
                "rejected.wheel_command_unknown_joint": "1", "rejected.wheel_command_not_finite": "2",
                "rejected.wheel_command_missing_wheel": "1", "rejected.wheel_command_duplicate": "1"}

        def reported():
            for d in probe.messages.get("/diagnostics", []):
                for st in d.status:
                    if st.name.startswith("sim:"):
                        vals = {kv.key: kv.value for kv in st.values}
                        if all(vals.get(k) == v for k, v in want.items()):
                            return st
            return None

        st = probe.wait_for(reported, 15, "the rejections on /diagnostics")
        assert st.level == bytes([1])                                           # WARN
        gt = probe.wait_for_messages(topics.GROUND_TRUTH, 5, 10)
        np.testing.assert_allclose(pose_of(gt[-1]), [1.0, 0.0, 0.0], atol=1e-12)  # never moved
        assert sim.body.distance == 0.0


def test_command_timeout_stops_the_motors():
    with running_sim(rate=FAST, collide=False, command_timeout=0.3, **EXACT) as sim, Probe("p4") as probe:
        probe.subscribe(topics.GROUND_TRUTH, Odometry, SENSOR_QOS)
        pub = probe.node.create_publisher(JointState, topics.WHEELS_COMMAND, RELIABLE_QOS)
        probe.wait_for(lambda: pub.get_subscription_count() > 0, 10, "match")
        t_sent = time.monotonic()
        pub.publish(command(inverse(0.2, 0.0, 0.0, GEOM)))
        msgs = probe.messages[topics.GROUND_TRUTH]
        probe.wait_for(lambda: any(m.twist.twist.linear.x > 0.19 for m in msgs), 10, "moving")
        i0 = next(i for i, m in enumerate(msgs) if m.twist.twist.linear.x > 0.19)
        stopped = probe.wait_for(lambda: next((m for m in msgs[i0:] if m.twist.twist.linear.x == 0.0), None),
                                 10, "stopped after the timeout")
        assert time.monotonic() - t_sent >= 0.3                                   # wall time too
        assert t_of(stopped) - t_of(msgs[i0]) >= 0.3 - 0.02
        assert sim._timed_out


@pytest.mark.wall_clock
def test_rate_one_runs_near_real_time_and_rate_zero_faster():
    def measure(rate, advance):
        with running_sim(rate=rate) as sim, Probe("pr") as probe:
            probe.wait_for(lambda: sim.clock.t > 0.05, 10, "sim started")
            w0, s0 = time.monotonic(), sim.clock.t
            probe.wait_for(lambda: sim.clock.t - s0 >= advance, 10 + 3 * advance, f"{advance} s of sim time")
            return (sim.clock.t - s0) / (time.monotonic() - w0)

    rtf1 = measure(1.0, 1.5)
    assert 0.6 < rtf1 < 1.15, rtf1                                        # loose: shared 2-core machine
    rtf2 = measure(2.0, 3.0)
    assert 1.2 < rtf2 < 2.3, rtf2
    rtf0 = measure(0.0, 4.0)
    assert rtf0 > 1.5 * rtf1, (rtf0, rtf1)


def test_devices_plug_in_and_missing_ones_are_reported(tmp_path, monkeypatch):
    (tmp_path / "fake_devices.py").write_text(textwrap.dedent("""
        class Recorder:
            instances = []
            def __init__(self, node, world, robot, rng):
                self.ts = []
                self.world = world
                self.gain = node.declare_parameter("recorder.gain", 2.5).value   # devices declare their own
                self.draw = float(rng.uniform())
                Recorder.instances.append(self)
            def step(self, t, body):
                self.ts.append(t)
        class Broken:
            def __init__(self, node, world, robot, rng):
                self.n = 0
            def step(self, t, body):
                self.n += 1
                if self.n == 3:
                    raise RuntimeError("sensor on fire")
        class Refuses:
            def __init__(self, node, world, robot, rng):
                raise ValueError("no such hardware")
            def step(self, t, body):
                pass
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    devs = ["fake_devices:Recorder", "fake_devices:Broken", "fake_devices:Refuses", "no_such_module:X",
            "fake_devices:Nothing", "teleporter"]
    with running_sim(rate=FAST, devices=devs, seed=5) as sim, Probe("p5") as probe:
        errs = "\n".join(sim.device_errors)
        assert "'fake_devices:Refuses': constructor failed: ValueError: no such hardware" in errs
        assert "module 'no_such_module' not found" in errs
        assert "has no 'Nothing'" in errs
        assert "'teleporter': unknown" in errs
        import fake_devices
        rec = fake_devices.Recorder.instances[-1]
        probe.wait_for(lambda: len(rec.ts) >= 50, 10, "50 device steps")
        ts = list(rec.ts)
        assert len(ts) >= 50 and rec.world is sim.world and rec.gain == 2.5
        np.testing.assert_allclose(np.diff(ts), 0.005, atol=1e-12)          # every physics step, sim time
        assert ts[0] == pytest.approx(0.005, abs=1e-12)
        assert [n for n, _ in sim.devices] == ["fake_devices:Recorder"]      # Broken was disabled
        assert any("'fake_devices:Broken': step failed: sensor on fire" in e for e in sim.device_errors)
        draw = rec.draw
    with running_sim(rate=0.0, devices=["fake_devices:Recorder"], seed=5):
        assert fake_devices.Recorder.instances[-1].draw == draw              # per-device seeded stream


def test_start_pose_and_bad_parameters(tmp_path):
    with running_sim(rate=0.0, start_pose=[3.0, 0.2, 0.5]) as sim:
        np.testing.assert_allclose(sim.body.pose, [3.0, 0.2, 0.5])
    with running_sim(rate=0.0) as sim:
        np.testing.assert_allclose(sim.body.pose, sim.world.robot_start)
    for params, msg in [({"physics_rate": -5.0}, "physics_rate"), ({"start_pose": [1.0, 2.0]}, "start_pose"),
                        ({"steps_per_spin": 0}, "steps_per_spin"), ({"slip_sigma": -1.0}, "slip_sigma")]:
        with pytest.raises(ValueError, match=msg):
            with running_sim(**params):
                pass
    missing = tmp_path / "nowhere.yaml"
    with pytest.raises(WorldError, match=f"{missing}: cannot read"):
        with running_sim(world=str(missing)):
            pass
    with pytest.raises(ValueError, match="overlaps 'corridor_north'"):
        with running_sim(start_pose=[5.0, 0.95, 0.0]):
            pass


def test_parameters_are_read_once():
    with running_sim(rate=0.0) as sim:
        res = sim.set_parameters([Parameter("rate", value=3.0)])[0]
        assert not res.successful and "read at start only: rate" in res.reason
        assert sim.get_parameter("rate").value == 0.0 and sim.settings.rate == 0.0


def test_registered_devices_build_in_the_node():
    import importlib.util

    from mobi_sim.devices import REGISTRY

    present = [n for n, target in REGISTRY.items() if importlib.util.find_spec(target.split(":")[0])]
    with running_sim(rate=1.0, devices=list(REGISTRY)) as sim:
        assert [n for n, _ in sim.devices] == present
        assert len(sim.device_errors) == len(REGISTRY) - len(present)


def test_batching_devices_are_flushed_after_every_burst(tmp_path, monkeypatch):
    """A device with flush() gets batch = True and a flush after every burst of steps (each
    flush sees the steps since the last one, in order); one whose flush raises is disabled."""
    (tmp_path / "fake_batch_devices.py").write_text(textwrap.dedent("""
        class Batcher:
            instances = []
            def __init__(self, node, world, robot, rng):
                self.batch = False
                self.queued, self.bursts = [], []
                Batcher.instances.append(self)
            def step(self, t, body):
                self.queued.append(t)
            def flush(self):
                self.bursts.append(self.queued)
                self.queued = []
        class BadFlush(Batcher):
            def flush(self):
                raise RuntimeError("flush on fire")
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    import fake_batch_devices as fb

    with running_sim(rate=0.0, steps_per_spin=7,
                     devices=["fake_batch_devices:Batcher", "fake_batch_devices:BadFlush"]) as sim, \
            Probe("p_batch") as probe:
        dev = [d for d in fb.Batcher.instances if type(d) is fb.Batcher][-1]
        assert dev.batch is True
        probe.wait_for(lambda: len(dev.bursts) >= 5, 10, "5 flushed bursts")
        bursts = [list(b) for b in dev.bursts[:5]]
        assert all(len(b) == 7 for b in bursts)                              # steps_per_spin each
        flat = [t for b in bursts for t in b]
        np.testing.assert_allclose(np.diff(flat), 0.005, atol=1e-12)         # every step once, in order
        assert [n for n, _ in sim.devices] == ["fake_batch_devices:Batcher"]
        assert any("'fake_batch_devices:BadFlush': flush failed: flush on fire" in e for e in sim.device_errors)


def test_sonar_through_the_node_every_sensor_at_its_rate_on_the_slot_grid():
    """The sim node's sonar (batched per burst): every sensor fires at 10 Hz, stamped on the slot
    grid, no stamp later than the sim's last step."""
    from sensor_msgs.msg import Range
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000, reliability=ReliabilityPolicy.RELIABLE)
    with Probe("p_sonar") as probe:
        probe.subscribe("sonar/range", Range, qos=deep)
        with running_sim(rate=FAST, devices=["sonar"]) as sim:
            probe.wait_for(lambda: len(probe.messages["sonar/range"]) >= 12 * 10 * 2, 20, "2 s of sonar")
        clock_t = sim.clock.t                  # the sim has stopped: nothing later can arrive stamped
        msgs = list(probe.messages["sonar/range"])
    by_sensor = {}
    for m in msgs:
        by_sensor.setdefault(int(m.header.frame_id.removeprefix("sonar_")), []).append(t_of(m))
        assert t_of(m) <= clock_t + 1e-9
    assert sorted(by_sensor) == list(range(12))
    stamps = [t_of(m) for m in msgs]
    assert stamps == sorted(stamps)
    slots = (np.array(stamps) - stamps[0]) * 30.0        # 3 slots of 4 every 0.1 s from the first step
    np.testing.assert_allclose(slots, np.round(slots), atol=1e-6)
    for k, st in by_sensor.items():
        np.testing.assert_allclose(np.diff(st), 0.1, atol=1e-6)
