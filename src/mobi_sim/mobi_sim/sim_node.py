"""The ``sim`` node: Mobi's simulated building and hardware, and the source of ``/clock``.

Topics (names in ``mobi_sim.topics``; relative, remap freely):

* publishes ``/clock`` (rosgraph_msgs/Clock) every ``clock_every`` physics steps;
* publishes ``wheels/state`` (sensor_msgs/JointState) at ``wheel_state_rate`` [Hz, sim time]:
  names ``wheels.names`` of the robot description, ``position`` = encoder angle [rad] quantized to
  ticks (``encoders.py``), ``velocity`` = difference quotient of the quantized positions over the
  interval since the previous message [rad/s] (what a tick counter measures);
* subscribes ``wheels/command`` (sensor_msgs/JointState): wheel velocity set-points [rad/s] by name,
  every wheel exactly once, finite; anything else is a counted rejection on /diagnostics. Silence
  longer than ``command_timeout`` in sim time *and* in wall time stops the motors (a watchdog for a
  commander that is gone, not one that is merely slower than a sim at rate 0; 0 = never);
* publishes ``sim/ground_truth`` (nav_msgs/Odometry) at ``ground_truth_rate``: the exact pose of
  ``base_frame`` in ``map_frame`` and the twist actually made, in ``base_frame``; tests only;
* the devices listed in ``devices`` (``devices.py``) publish their own topics after each step.

Stepping. The node is the clock, so it never runs on sim time itself: a timer on the steady
(wall) clock drives the physics. At ``rate`` R > 0 the sim time follows R x the wall time since the
start (catching up in bounded bursts; if it cannot keep up it re-anchors and counts an overrun).
At ``rate`` 0 every timer turn runs ``steps_per_spin`` physics steps and returns to the executor.
Wheel commands are taken from the subscription between every two steps (so a command is applied
at the next step after it arrives, whatever the burst), other callbacks (devices' subscriptions,
parameters) between bursts; every step's time is published on /clock for the nodes on sim time.
Every stamp is sim time.

Lockstep (``lockstep.participants`` names them; ``mobi_common.lockstep``). The simulation advances
one control period (one ``wheels/state`` period) at a time: it steps the physics through the
period, publishes what fell due (the ``wheels/state`` tick last), and then waits until every
participant has answered the tick: the ``base`` with its ``wheels/command`` stamped with the tick,
the others on ``lockstep/ack`` (std_msgs/Header, stamp = tick, frame_id = name). The base's answer
is applied for exactly the next period, so the same world, seed and answers give the same run, bit
for bit, however busy the machine is. At ``rate`` 0 the run goes as fast as the slowest
participant; at ``rate`` R > 0 it is capped at R x wall time. A participant that has not answered
within ``lockstep.timeout`` wall seconds is reported (log, /diagnostics) and, with
``lockstep.on_timeout`` ``continue``, dropped until it answers again; a dropped base means stopped
motors (its last command is never applied again).
"""
from __future__ import annotations

if __name__ == "__main__":               # started as a node process: a SIGINT while importing stops it
    from mobi_common.signals import note_sigint
    note_sigint()

import math
import sys
import time
import traceback
from dataclasses import dataclass, field

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from mobi_common.description import load_robot
from mobi_common.lockstep import Barrier, LockstepSettings
from mobi_common.node_util import Diagnostics, SubscriptionWaiter, declare_settings, run_node, take_one, take_queued

from . import topics
from .clock import SimClock
from .devices import build_devices
from .encoders import EncoderSettings, Encoders
from .omni_body import BodySettings, OmniBody
from .world import default_world_path, load_world

__all__ = ["SimSettings", "SimNode", "main"]

_NAN3 = (math.nan, math.nan, math.nan)


def _d(text: str) -> dict:
    return {"description": text}


@dataclass(frozen=True)
class SimSettings:
    """Parameters of the ``sim`` node (config/sim.yaml holds the shipped defaults)."""

    world: str = field(default="", metadata=_d("world file (mobi_world/1); empty = the shipped default_hallway"))
    robot: str = field(default="", metadata=_d("robot description file; empty = mobi_common's robot.yaml"))
    seed: int = field(default=0, metadata=_d("seed of every random draw of the run (body, encoders, devices)"))
    start_pose: tuple = field(default=_NAN3, metadata=_d(
        "[x, y, yaw] of base_link in map at t = 0 [m, m, rad]; any NaN = the world's robot_start"))
    rate: float = field(default=1.0, metadata=_d("real-time factor: sim seconds per wall second; 0 = as fast as possible"))
    physics_rate: float = field(default=200.0, metadata=_d("physics steps per sim second [Hz]"))
    steps_per_spin: int = field(default=40, metadata=_d(
        "at rate 0: physics steps per executor turn (incoming messages are processed between turns)"))
    clock_every: int = field(default=1, metadata=_d("publish /clock every this many physics steps"))
    wheel_state_rate: float = field(default=50.0, metadata=_d("wheels/state rate [Hz, sim time]"))
    ground_truth_rate: float = field(default=50.0, metadata=_d("sim/ground_truth rate [Hz, sim time]; 0 = every step"))
    command_timeout: float = field(default=1.0, metadata=_d(
        "stop the motors after this long without a valid wheels/command [s, sim and wall time]; 0 = never"))
    radius_sigma: float = field(default=5e-4, metadata=_d("relative sigma of each wheel's true radius (per run)"))
    slip_sigma: float = field(default=0.045, metadata=_d("wheel slip sigma per sqrt(rad) of wheel rotation [rad^0.5]"))
    motor_tau: float = field(default=0.05, metadata=_d("motor time constant [s]"))
    collide: bool = field(default=True, metadata=_d("stop the body at walls and posts"))
    encoder_ticks: int = field(default=0, metadata=_d("encoder ticks per revolution; 0 = robot description's"))
    encoder_random_phase: bool = field(default=True, metadata=_d("random tick phase per encoder and run"))
    devices: tuple = field(default=("sonar", "bumpers", "cameras"), metadata=_d(
        "device plug-ins: registered names (devices.REGISTRY) or 'module:Class'; 'none' = no device"))
    map_frame: str = field(default="map", metadata=_d("frame of the world and of the ground truth pose"))
    base_frame: str = field(default="base_link", metadata=_d("child frame of the ground truth"))

    def __post_init__(self):
        for name in ("rate", "command_timeout", "ground_truth_rate"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: must be a finite number >= 0, got {v!r}")
        for name in ("physics_rate", "wheel_state_rate"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be positive, got {v!r}")
        if self.physics_rate > 100000:
            raise ValueError(f"physics_rate: {self.physics_rate} Hz is beyond what the node can step")
        for name in ("steps_per_spin", "clock_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name}: must be >= 1, got {getattr(self, name)!r}")
        if len(self.start_pose) != 3:
            raise ValueError(f"start_pose: must be [x, y, yaw], got {list(self.start_pose)!r}")
        if not self.map_frame or not self.base_frame:
            raise ValueError("map_frame and base_frame must not be empty")
        BodySettings(radius_sigma=self.radius_sigma, slip_sigma=self.slip_sigma, motor_tau=self.motor_tau)
        EncoderSettings(ticks_per_rev=self.encoder_ticks, random_phase=self.encoder_random_phase)


class SimNode(Node):
    """Node ``sim``: steps OmniBody + Encoders (+ devices) and publishes /clock, wheels/state and
    sim/ground_truth. Construction loads the world and robot files (errors name file and key) and
    never blocks; stepping starts with the executor."""

    def __init__(self, **kwargs):
        super().__init__("sim", **kwargs)
        s = self.settings = declare_settings(self, SimSettings)
        ls = self.lockstep = declare_settings(self, LockstepSettings, prefix="lockstep.")
        self.robot = load_robot(s.robot or None)
        self.world = load_world(s.world or default_world_path())
        start = np.array(s.start_pose, dtype=float)
        if not np.all(np.isfinite(start)):
            start = np.array(self.world.robot_start, dtype=float)
        body_ss, enc_ss = np.random.SeedSequence(int(s.seed)).spawn(2)
        self.body = OmniBody(self.robot, self.world, start,
                             BodySettings(radius_sigma=s.radius_sigma, slip_sigma=s.slip_sigma,
                                          motor_tau=s.motor_tau, collide=s.collide),
                             np.random.default_rng(body_ss))
        self.encoders = Encoders(self.robot, EncoderSettings(ticks_per_rev=s.encoder_ticks,
                                                             random_phase=s.encoder_random_phase),
                                 np.random.default_rng(enc_ss))
        self.wheel_names = [str(n) for n in self.robot["wheels"]["names"]]
        self._wheel_index = {n: i for i, n in enumerate(self.wheel_names)}
        self.clock = SimClock(s.physics_rate)
        self._cmd = np.zeros(3)
        self._cmd_t_ns = 0
        self._cmd_wall = 0.0
        self._timed_out = True

        self.diag = Diagnostics(self, "simulator")
        self._clock_pub = self.create_publisher(ClockMsg, topics.CLOCK, topics.CLOCK_QOS)
        self._state_pub = self.create_publisher(JointState, topics.WHEELS_STATE, topics.WHEELS_STATE_QOS)
        self._truth_pub = self.create_publisher(Odometry, topics.GROUND_TRUTH, topics.GROUND_TRUTH_QOS)
        self._cmd_sub = self.create_subscription(JointState, topics.WHEELS_COMMAND, self._on_command,
                                                 topics.WHEELS_COMMAND_QOS)
        self._clock_msg = ClockMsg()
        self._state_msg = JointState()
        self._state_msg.name = self.wheel_names
        self._truth_msg = Odometry()
        self._truth_msg.header.frame_id = s.map_frame
        self._truth_msg.child_frame_id = s.base_frame
        self._poll_ok = True

        self._ws_period_ns = int(round(1e9 / s.wheel_state_rate))
        # lockstep: one tick per wheels/state period, a whole number of physics steps
        self._barrier = Barrier(ls) if ls.enabled else None
        if self._barrier is not None:
            if self._ws_period_ns % self.clock.dt_ns:
                raise ValueError(f"lockstep: the wheels/state period ({self._ws_period_ns} ns) must be a whole "
                                 f"number of physics steps ({self.clock.dt_ns} ns): check wheel_state_rate "
                                 f"and physics_rate")
            self._ack_sub = self.create_subscription(Header, topics.LOCKSTEP_ACK, self._on_ack,
                                                     topics.LOCKSTEP_ACK_QOS)
            self._waiter = SubscriptionWaiter(self, [self._cmd_sub, self._ack_sub])
        # the motors' command timeout; a lockstep base answers every period or is dropped (motors stop)
        self._motor_watchdog = s.command_timeout > 0 and not (self._barrier is not None
                                                               and "base" in self._barrier.names)
        self._tick_open = False
        self._flushed_block = 0
        self._tick_sent_wall = 0.0
        self._answer_cmd = None                  # the base's command answering the open tick
        self._truth_at_tick = None               # lockstep: t [ns] of the period's last step, whose truth
        self._truth_pending = None               # goes out after the tick (off the critical path)
        self._wall_start = None
        self.late_reports = []                   # Late records, newest last
        self._gt_period_ns = int(round(1e9 / s.ground_truth_rate)) if s.ground_truth_rate > 0 else 0
        self._next_ws_ns = self._ws_period_ns
        self._next_gt_ns = self._gt_period_ns
        self._last_ws = None  # (t_ns, positions)

        self.devices, errors = build_devices(s.devices, self, self.world, self.robot, int(s.seed))
        for e in errors:
            self.get_logger().error(f"{e}; running without it")
        self.device_errors = list(errors)
        # devices that batch the work falling due within a burst of steps (sonar): flushed after it
        self._batching = [(n, d) for n, d in self.devices if callable(getattr(d, "flush", None))]
        for _, d in self._batching:
            d.batch = True
        # lockstep: devices with work no answer depends on (cameras, the bumpers' periodic state) do it
        # after the tick is out
        self._after_tick = [(n, d) for n, d in self.devices if callable(getattr(d, "after_tick", None))]
        if self._barrier is not None:
            for _, d in self._after_tick:
                d.defer = True
        self.diag.set_value("devices", ",".join(n for n, _ in self.devices) or "(none)")
        if errors:
            self.diag.set_status(DiagnosticStatus.WARN, "; ".join(errors))

        # stepping: a steady-clock timer (the sim never waits on its own clock)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._anchor_wall_ns = None
        self._anchor_steps = 0
        self.overruns = 0
        self._rtf_mark = None
        # rate > 0: wake every physics step's worth of wall time, but not more often than 100 Hz
        # (each wake of the executor costs more CPU than a physics step)
        period = 0.0 if s.rate == 0 else max(self.clock.dt / s.rate, 0.01)
        self._cap = max(1, int(math.ceil(0.02 * s.rate * s.physics_rate))) if s.rate > 0 else int(s.steps_per_spin)
        self._timer = self.create_timer(period, self._on_timer, clock=self._steady)
        # after every declaration (devices declare theirs): later changes are refused
        self.add_on_set_parameters_callback(self._refuse_changes)
        self._diag_timer = self.create_timer(1.0, self._update_diag, clock=self._steady)
        self.get_logger().info(
            f"world {self.world.source} ({self.world.name}), start {np.round(start, 3).tolist()}, seed {s.seed}, "
            f"rate {'max' if s.rate == 0 else s.rate}, physics {s.physics_rate} Hz, "
            f"devices [{', '.join(n for n, _ in self.devices)}]")

    def _refuse_changes(self, params):
        """Settings are read once at start (a frozen dataclass): refuse changes at run time."""
        from rcl_interfaces.msg import SetParametersResult

        names = [p.name for p in params if p.name != "use_sim_time"]
        if names:
            return SetParametersResult(successful=False,
                                       reason=f"sim parameters are read at start only: {', '.join(names)}")
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ input
    def _on_command(self, msg: JointState) -> None:
        if self._barrier is not None and "base" in self._barrier.names:
            self._on_base_answer(msg)
            return
        cmd = self._parse_command(msg)
        if cmd is None:
            return
        self._cmd = cmd
        self._cmd_t_ns = self.clock.t_ns
        self._cmd_wall = time.monotonic()
        if self._timed_out:
            self._timed_out = False

    def _on_base_answer(self, msg: JointState) -> None:
        """Lockstep: a wheels/command is the base's answer to the tick its stamp names; it applies
        to the period after that tick. Other stamps are counted (out_of_step) and not applied."""
        cmd = self._parse_command(msg)
        if cmd is None:
            return
        st = msg.header.stamp
        t_ns = st.sec * 1_000_000_000 + st.nanosec
        if self._barrier.answer("base", t_ns, time.monotonic()) and self._tick_open:
            self._answer_cmd = cmd

    def _on_ack(self, msg: Header) -> None:
        name = msg.frame_id
        if name not in self._barrier.waited:
            self.diag.reject("lockstep_ack_unknown", f"ack from {name!r}, participants {list(self._barrier.names)}")
            return
        if name == "base":
            self.diag.reject("lockstep_ack_base", "the base answers with wheels/command, not lockstep/ack")
            return
        self._barrier.answer(name, msg.stamp.sec * 1_000_000_000 + msg.stamp.nanosec, time.monotonic())

    def _parse_command(self, msg: JointState):
        """The (3,) wheel velocities [rad/s] of a valid command, else None (a counted rejection)."""
        names = list(msg.name)
        vel = list(msg.velocity)
        if not names:
            self.diag.reject("wheel_command_no_names", f"{len(vel)} velocities without joint names")
            return
        if len(vel) != len(names):
            self.diag.reject("wheel_command_length", f"{len(names)} names but {len(vel)} velocities")
            return
        cmd = np.zeros(3)
        given = [False, False, False]
        for n, v in zip(names, vel):
            i = self._wheel_index.get(n)
            if i is None:
                self.diag.reject("wheel_command_unknown_joint", f"unknown joint {n!r} (wheels: {self.wheel_names})")
                return
            if given[i]:
                self.diag.reject("wheel_command_duplicate", f"joint {n!r} given twice")
                return
            cmd[i], given[i] = v, True
        if not all(given):
            missing = [self.wheel_names[i] for i in range(3) if not given[i]]
            self.diag.reject("wheel_command_missing_wheel", f"no velocity for {missing}")
            return None
        if not np.all(np.isfinite(cmd)):
            self.diag.reject("wheel_command_not_finite", f"velocities {vel}")
            return None
        return cmd

    def _take_all(self) -> None:
        """Lockstep: take every queued command and ack (no executor turn) into the barrier."""
        self._take_ready([self._cmd_sub, self._ack_sub], limit=1000)

    def _take_ready(self, ready, limit: int = 1) -> None:
        """Lockstep: up to ``limit`` queued messages from each subscription the waiter found ready."""
        try:
            for sub in ready:
                handle = self._on_command if sub is self._cmd_sub else self._on_ack
                for _ in range(limit):
                    msg = take_one(sub)
                    if msg is None:
                        break
                    handle(msg)
        except RuntimeError:
            if self.context.ok():
                raise

    def _poll_commands(self) -> None:
        """Take wheel commands that arrived since the last step without a turn of the executor
        (rclpy's own take call, as its executor makes it) and hand them to ``_on_command``."""
        if not self._poll_ok:
            return
        try:
            for msg in take_queued(self._cmd_sub):
                self._on_command(msg)
        except (NotImplementedError, TypeError) as e:   # a different rclpy: fall back to the executor
            self._poll_ok = False
            self.get_logger().warning(f"command polling unavailable ({e}); commands are taken between "
                                      f"executor turns only")
        except RuntimeError:
            if self.context.ok():
                raise
            # shutting down (SIGINT/SIGTERM): a take then fails in odd ways; the burst loop ends

    # ------------------------------------------------------------------ stepping
    def _on_timer(self) -> None:
        if self._barrier is not None:
            try:
                self._lockstep_turn()
            except Exception:  # noqa: BLE001 - as below
                if self.context.ok():
                    raise
            return
        s = self.settings
        if s.rate == 0:
            n = self._cap
        else:
            now = self._steady.now().nanoseconds
            if self._anchor_wall_ns is None:
                self._anchor_wall_ns, self._anchor_steps = now, self.clock.steps
                self._publish_clock()                # t = 0 (or the re-anchor time) for late joiners
            due = self._anchor_steps + int((now - self._anchor_wall_ns) * s.rate // self.clock.dt_ns)
            n = due - self.clock.steps
            if n > 10 * self._cap:                   # cannot keep up: drop the debt, count it
                self.overruns += 1
                self._anchor_wall_ns, self._anchor_steps = now, self.clock.steps
                n = self._cap
            n = min(n, self._cap)
        try:
            for _ in range(n):
                if not self.context.ok():
                    return
                self._poll_commands()
                self.step_once()
            self.flush_devices()
        except Exception:  # noqa: BLE001 - re-raised unless the context went down under the burst
            if self.context.ok():
                raise
            # shutting down (SIGINT/SIGTERM) in the middle of a burst: nothing left to do

    # ------------------------------------------------------------------ lockstep
    #: wall seconds one timer turn may spend stepping and waiting before it returns to the executor,
    #: once it has sent LOCKSTEP_TURN_TICKS ticks; LOCKSTEP_TURN_MAX_S in any case (an executor turn
    #: costs more CPU than a tick: on a loaded machine, where ticks are slow, one per LOCKSTEP_TURN_S
    #: would be one per tick)
    LOCKSTEP_TURN_S = 0.02
    LOCKSTEP_TURN_TICKS = 5
    LOCKSTEP_TURN_MAX_S = 0.05
    #: wall seconds between re-sends of the t = 0 tick while the participants join
    JOIN_RESEND_S = 0.5

    def _lockstep_turn(self) -> None:
        """Step periods and wait for the participants' answers, for LOCKSTEP_TURN_S of wall time
        (LOCKSTEP_TURN_MAX_S while fewer than LOCKSTEP_TURN_TICKS ticks went out); then return to the
        executor (parameter services, device subscriptions, diagnostics)."""
        s = self.settings
        b = self._barrier
        start = time.monotonic()
        if self._wall_start is None:                 # t = 0: the first tick, the run starts when all joined
            self._wall_start = start
            self._anchor_wall_ns = None
            self._send_tick(start)                   # /clock and the tick at t = 0
        steps_per_tick = self._ws_period_ns // self.clock.dt_ns
        ticks = 0
        while self.context.ok():
            now = time.monotonic()
            turn = self.LOCKSTEP_TURN_S if ticks >= self.LOCKSTEP_TURN_TICKS else self.LOCKSTEP_TURN_MAX_S
            if self._tick_open:
                if b.dropped:                        # a dropped participant rejoins by answering the open
                    self._take_all()                 # tick: take its answers, though nothing waits for them
                if not b.complete():
                    # wait for an answer (at once when one is queued), take one message per ready
                    # subscription (one still queued wakes the next wait at once: no empty takes)
                    left = turn - (now - start)
                    if left <= 0:
                        return
                    wait = min(left, b.next_deadline(now) + 1e-3)
                    if not b.joined:
                        wait = min(wait, max(0.0, self._tick_sent_wall + self.JOIN_RESEND_S - now) + 1e-3)
                    ready = self._waiter.wait_ready(wait)
                    if ready:
                        self._take_ready(ready)
                    if b.complete():
                        continue
                    now = time.monotonic()
                    for late in b.check(now):
                        self._report_late(late)
                    if not b.complete() and not b.joined and now - self._tick_sent_wall >= self.JOIN_RESEND_S:
                        self._publish_clock()        # a participant that matched late missed t = 0
                        self._publish_wheel_state(self.clock.t_ns)
                        self._tick_sent_wall = now
                    continue
                self._close_tick(now)
            if s.rate > 0:                           # capped at rate x wall time since the run started
                now_ns = self._steady.now().nanoseconds
                if self._anchor_wall_ns is None:
                    self._anchor_wall_ns, self._anchor_steps = now_ns, self.clock.steps
                due = self._anchor_steps + int((now_ns - self._anchor_wall_ns) * s.rate // self.clock.dt_ns)
                if due - self.clock.steps > 10 * max(steps_per_tick, self._cap):
                    # held up (a slow participant): go on at the rate from here, do not race to catch up
                    self.overruns += 1
                    self._anchor_wall_ns, self._anchor_steps = now_ns, self.clock.steps
                    due = self.clock.steps + steps_per_tick
                if self.clock.steps + steps_per_tick > due:
                    return                           # the timer comes back when the period is due
            if now - start >= turn:
                return
            self._truth_at_tick = self.clock.t_ns + self._ws_period_ns
            for _ in range(steps_per_tick):
                self.step_once(wheel_state=False)
            self._truth_at_tick = None
            block = self.clock.steps // s.steps_per_spin
            flush = block > self._flushed_block      # batching devices every steps_per_spin steps, as free running
            if flush:
                self._flushed_block = block
            self._send_tick(time.monotonic(), flush)
            ticks += 1

    def _send_tick(self, wall: float, flush: bool = False) -> None:
        """End of a period: /clock and the wheels/state tick (the period's last messages); then,
        while the participants work on their answers, what no answer depends on: the period's
        ground truth, the ``after_tick`` devices' held work (the cameras' pairs and head states, the
        bumpers' unchanged periodic states) and (``flush``) the batching devices' readings (the
        sonar). A participant takes these with the next tick, as it takes every input published
        between two ticks. Then wait for answers."""
        t_ns = self.clock.t_ns
        self._publish_clock()
        self._publish_wheel_state(t_ns)
        self._next_ws_ns = t_ns + self._ws_period_ns
        self._barrier.expect(t_ns, wall)
        self._tick_open = True
        self._tick_sent_wall = wall
        self._answer_cmd = None
        # (an answer that came in before the tick opened is taken with the next ones: stale, counted)
        if self._barrier.dropped:
            self._take_all()
        if self._truth_pending is not None:          # the ground truth of the period's last step: no
            self._publish_truth(self._truth_pending)  # participant reads it; the body has not moved since
            self._truth_pending = None
        for entry in list(self._after_tick):
            try:
                entry[1].after_tick()
            except Exception as e:  # noqa: BLE001 - as in step_once
                if not self.context.ok():
                    raise
                self._disable_device(entry, self.clock.t, e, "after_tick")
        if flush:
            self.flush_devices()

    def _close_tick(self, wall: float) -> None:
        """Everyone answered (or was dropped): the base's answer drives the next period."""
        b = self._barrier
        b.close(wall)
        self._tick_open = False
        if "base" not in b.names:
            return
        if self._answer_cmd is not None:
            self._cmd = self._answer_cmd
            self._timed_out = False
        elif "base" in b.dropped:                    # a dead base means a stopped robot
            if not self._timed_out:
                self.get_logger().warning("lockstep: the base is not answering: motors stopped")
            self._cmd = np.zeros(3)
            self._timed_out = True
        self._answer_cmd = None

    def _report_late(self, late) -> None:
        text = late.text()
        self.late_reports.append(late)
        del self.late_reports[:-100]
        if not self._barrier.joined:
            text = (f"lockstep: still waiting at t = 0 for participant '{late.name}' to join "
                    f"({late.late_s:.1f} s)" + (": going on without it" if late.dropped else ""))
        self.get_logger().error(text)
        self.diag.set_status(DiagnosticStatus.ERROR if not late.dropped or late.name == "base"
                             else DiagnosticStatus.WARN, text)
        self.diag.set_value(f"lockstep.late.{late.name}", f"{late.late_s:.2f}")
        self._update_diag()
        self.diag.publish()

    def lockstep_summary(self) -> str:
        b = self._barrier
        if b is None:
            return "free running (no lockstep)"
        wall = time.monotonic() - self._wall_start if self._wall_start is not None else 0.0
        rtf = self.clock.t / wall if wall > 0 else float("nan")
        return (f"lockstep: {self.clock.t:.2f} s of sim time in {wall:.2f} s of wall time (real-time factor "
                f"{rtf:.2f}); waited on {b.summary()}; timeouts "
                + ", ".join(f"{n} {b.timeouts[n]}" for n in b.names))

    def step_once(self, wheel_state: bool = True) -> None:
        """One physics step: motors, body, encoders; publish what is due; run the devices.
        Batching devices (the sonar) publish at ``flush_devices``, which the timer calls after each
        burst: a caller stepping the node by hand calls it too. ``wheel_state`` False: leave the
        wheels/state to the caller (lockstep sends it as a period's last message)."""
        s = self.settings
        clk = self.clock
        if self._motor_watchdog and not self._timed_out and \
                (clk.t_ns - self._cmd_t_ns) * 1e-9 > s.command_timeout and \
                time.monotonic() - self._cmd_wall > s.command_timeout:
            self._timed_out = True
            self._cmd = np.zeros(3)
            self.get_logger().info(f"no wheels/command for {s.command_timeout} s (sim and wall): motors stopped")
        self.body.step(clk.dt, self._cmd)
        t_ns = clk.tick()
        if self._barrier is None and clk.steps % s.clock_every == 0:   # lockstep: /clock with each tick
            self._publish_clock()
        if wheel_state and t_ns >= self._next_ws_ns:  # due at k * period (sim time)
            self._publish_wheel_state(t_ns)
            while self._next_ws_ns <= t_ns:
                self._next_ws_ns += self._ws_period_ns
        if t_ns >= self._next_gt_ns:
            if t_ns == self._truth_at_tick:
                self._truth_pending = t_ns           # lockstep: sent after the tick (_send_tick)
            else:
                self._publish_truth(t_ns)
            while self._next_gt_ns <= t_ns:
                self._next_gt_ns += self._gt_period_ns or clk.dt_ns
        if self.devices:
            t = t_ns * 1e-9
            for entry in list(self.devices):
                try:
                    entry[1].step(t, self.body)
                except Exception as e:  # noqa: BLE001 - one broken device must not stop the sim
                    if not self.context.ok():
                        raise               # shutting down under the device's publish: not its fault
                    self._disable_device(entry, t, e)

    def flush_devices(self) -> None:
        """End of a burst: devices that batch their work (``flush``) publish what fell due in it."""
        for entry in list(self._batching):
            name, dev = entry
            try:
                dev.flush()
            except Exception as e:  # noqa: BLE001 - as in step_once
                if not self.context.ok():
                    raise
                self._disable_device(entry, self.clock.t, e, "flush")

    def _disable_device(self, entry, t: float, e: Exception, what: str = "step") -> None:
        name, _ = entry
        self.get_logger().error(f"device {name!r}: {what} failed at t = {t:.3f} s, device disabled: "
                                f"{type(e).__name__}: {e}\n{traceback.format_exc()}")
        if entry in self.devices:
            self.devices.remove(entry)
        if entry in self._batching:
            self._batching.remove(entry)
        if entry in self._after_tick:
            self._after_tick.remove(entry)
        self.device_errors.append(f"device {name!r}: {what} failed: {e}")
        self.diag.set_status(DiagnosticStatus.ERROR, "; ".join(self.device_errors))
        self.diag.set_value("devices", ",".join(n for n, _ in self.devices) or "(none)")

    def _publish_clock(self) -> None:
        sec, nsec = divmod(self.clock.t_ns, 1_000_000_000)
        self._clock_msg.clock.sec = sec
        self._clock_msg.clock.nanosec = nsec
        self._clock_pub.publish(self._clock_msg)

    def _publish_wheel_state(self, t_ns: int) -> None:
        pos = self.encoders.read(self.body.wheel_angle)
        if self._last_ws is None or t_ns <= self._last_ws[0]:
            vel = np.zeros(3)
        else:
            vel = (pos - self._last_ws[1]) / ((t_ns - self._last_ws[0]) * 1e-9)
        self._last_ws = (t_ns, pos)
        msg = self._state_msg
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
        msg.position = pos.tolist()
        msg.velocity = vel.tolist()
        self._state_pub.publish(msg)

    def _publish_truth(self, t_ns: int) -> None:
        b = self.body
        msg = self._truth_msg
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
        msg.pose.pose.position.x = float(b.pose[0])
        msg.pose.pose.position.y = float(b.pose[1])
        msg.pose.pose.orientation.z = math.sin(b.pose[2] / 2.0)
        msg.pose.pose.orientation.w = math.cos(b.pose[2] / 2.0)
        msg.twist.twist.linear.x = float(b.twist[0])
        msg.twist.twist.linear.y = float(b.twist[1])
        msg.twist.twist.angular.z = float(b.twist[2])
        self._truth_pub.publish(msg)

    # ------------------------------------------------------------------ health
    def _update_diag(self) -> None:
        now = time.monotonic()
        if self._rtf_mark is not None:
            w0, t0 = self._rtf_mark
            if now > w0:
                self.diag.set_value("real_time_factor", f"{(self.clock.t - t0) / (now - w0):.2f}")
        self._rtf_mark = (now, self.clock.t)
        self.diag.set_value("sim_time", f"{self.clock.t:.3f}")
        # the sim's own reading of the (system-wide) monotonic clock with its sim time: a bench
        # takes RTF and waits from these, not from when a probe on a loaded machine got the message
        self.diag.set_value("wall_monotonic", f"{now:.6f}")
        self.diag.set_value("overruns", self.overruns)
        self.diag.set_value("in_contact", self.body.in_contact)
        b = self._barrier
        if b is not None:
            self.diag.set_value("lockstep", ",".join(b.names))
            self.diag.set_value("lockstep.waiting_for", ",".join(b.open_names()) if self._tick_open else "")
            self.diag.set_value("lockstep.joined", b.joined)
            for n in b.names:
                waited = b.waited[n]
                if self._tick_open:                  # and the open tick's wait so far (a long one counts as it goes)
                    waited += max(0.0, b.answer_wall.get(n, now) - b.opened)
                self.diag.set_value(f"lockstep.wait_s.{n}", f"{waited:.3f}")
                self.diag.set_value(f"lockstep.timeouts.{n}", b.timeouts[n])
                self.diag.set_value(f"lockstep.out_of_step.{n}", b.stale[n])
                self.diag.set_value(f"lockstep.dropped.{n}", n in b.dropped)

    def destroy_node(self):
        if getattr(self, "_barrier", None) is not None and self._wall_start is not None:
            self.get_logger().info(self.lockstep_summary())
        for name, dev in getattr(self, "devices", []):
            close = getattr(dev, "close", None)
            if callable(close):
                try:
                    close()
                except Exception as e:  # noqa: BLE001
                    self.get_logger().warning(f"device {name!r}: close failed: {e}")
        return super().destroy_node()


def main(args=None) -> None:
    # rclpy's single-threaded executor whatever MOBI_EXECUTOR says: under the EventsExecutor the
    # sim's device subscriptions (the head's pan command) waited behind its stepping timer, which
    # runs back to back at rate 0 (docs/lockstep.md)
    sys.exit(run_node(SimNode, args, executor="single"))


if __name__ == "__main__":
    main()
