"""mobi's ros2cli verbs and the teleop against the running stack (real launcher, real processes).

Two stacks, each started once for the module (their start is most of the cost):

* ``sim`` profile (every node; the stereo node streaming) at ``--rate 0`` in lockstep: ``topic
  list`` against the graph, ``echo --once`` YAML round trips, ``hz`` at rate 0;
* ``robot`` profile (sim, base) at ``--rate 1``: ``param`` set/get and rejections, ``hz`` at rate 1,
  ``action send_goal``, and the teleop in tmux (send-keys, capture-pane) against the simulator's
  truth.

The tools run as the user runs them (``python -m mobi_launch.cli topic ...``, i.e. ``scripts/mobi``),
on the session's domain through ``--domain``. Waits are bounded: on the probe's messages
(Probe.wait_for), on the tools' output lines (a reader thread per tool), on tmux's screen.
"""
from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest
import yaml

from mobi_launch.harness import LaunchedRun
from mobi_launch.profile import module_exists

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(not (module_exists("mobi_sim.sim_node") and module_exists("mobi_base.base_node")),
                       reason="needs mobi_sim and mobi_base"),
]

START_TIMEOUT = 60.0
WAIT = 30.0          # [s] wall bound on any single wait
LIST_BOUND = 90.0    # [s] wall bound on running `topic list` until it agrees with the graph
ECHO_WAIT = 120.0    # [s] wall bound on the probe's copy of an echoed message (the probe lags under load)
TOOL_TIMEOUT = 120.0  # [s] wall bound on one tool run: a Python start, rclpy, discovery (one `param
                      # get` took over 30 s at load average 22, two busy loops and two demos beside it)
SONAR_HZ = 12 * 10.0  # 12 sensors at robot.yaml's sonar.rate_per_sensor (10 Hz), sim time
BUMPERS_HZ = 50.0     # the sim's bumpers.rate (no contact in the open hallway: no extra messages)


# ------------------------------------------------------------------------------------ the stacks

class Stack:
    def __init__(self, run: LaunchedRun, probe, domain: int):
        self.run, self.probe, self.domain = run, probe, domain


def _start(profile: str, rate: float, run_dir: Path, domain: int, extra=()) -> Stack:
    from mobi_common.testing import Probe
    run = LaunchedRun(profile, run_dir, ["--domain", str(domain), "--rate", repr(rate), *extra]).start()
    try:
        summary = run.wait_started(START_TIMEOUT)
        names = [n for n, rec in summary["nodes"].items() if "--ros-args" in rec["command"]]
        probe = Probe(f"probe_cli_{os.getpid()}_{profile}", use_sim_time=True, domain_id=domain)
        probe.wait_for(lambda: set(names) <= set(probe.node.get_node_names()), START_TIMEOUT,
                       f"nodes {names} in the graph")
        probe.wait_for(lambda: probe.node.get_clock().now().nanoseconds > 0, START_TIMEOUT, "/clock")
    except BaseException:
        tail = run.console_tail(40)
        run.stop(40.0)
        run.close()
        raise RuntimeError(f"{profile} did not come up; launcher console:\n{tail}")
    stack = Stack(run, probe, domain)
    _live.append(stack)
    return stack


def _stop(stack: Stack) -> None:
    if stack in _live:
        _live.remove(stack)
    stack.probe.close()
    stack.run.stop(40.0)
    left = stack.run.leftovers()
    stack.run.close()
    assert not left, f"processes left behind: {left}"


_live: list[Stack] = []


@pytest.fixture(autouse=True)
def _node_logs_on_failure(request):
    """A failed test prints the tail of every node's log of the running stacks (pytest shows a
    failed test's captured teardown output)."""
    failed = request.session.testsfailed
    yield
    if request.session.testsfailed != failed:
        for stack in _live:
            for title, text in stack.run.log_tails(30):
                print(f"===== {stack.run.run_dir.name}: {title}\n{text}")


@pytest.fixture(scope="class")
def sim0(tmp_path_factory, ros_domain_id):
    # the stereo node streams verticals of every pair here (the profile has it answer captures only)
    stack = _start("sim", 0.0, tmp_path_factory.mktemp("cli") / "sim_rate0", ros_domain_id,
                   ["--set", "stereo.continuous=true"])
    yield stack
    _stop(stack)


@pytest.fixture(scope="class")
def robot1(tmp_path_factory, ros_domain_id):
    # a domain of its own, so nothing of the first stack can linger in this one's graph; from the
    # upper range (215..232), which pick_domain_id never gives another test session
    # At rate 1 the robot runs free against the wall clock, and the action tool's 10 Hz link
    # heartbeats are timed by the tool's own process. On a loaded machine (CI at load ~25) that
    # process was once starved past the base's 1 s link watchdog, which rightly stopped the goal
    # (a CI failure of send_goal). These tests are about the tools, and the watchdog has its own
    # tests (test_base_autonomy, test_two_hosts), so the silence allowed here is 5 s.
    stack = _start("robot", 1.0, tmp_path_factory.mktemp("cli") / "robot_rate1", 215 + ros_domain_id % 18,
                   ["--set", "base.safety.link_timeout=5.0"])
    yield stack
    _stop(stack)


# ------------------------------------------------------------------------------------ the tools

def mobi_argv(domain: int, *args: str) -> list[str]:
    verb, rest = args[0], list(args[1:])
    return [sys.executable, "-m", "mobi_launch.cli", verb, *rest, "--domain", str(domain)]


def mobi(domain: int, *args: str, timeout: float = TOOL_TIMEOUT) -> subprocess.CompletedProcess:
    """Run one tool to its end; its output as text."""
    return subprocess.run(mobi_argv(domain, *args), capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL)


def mobi_many(domain: int, *calls: tuple, timeout: float = TOOL_TIMEOUT) -> list[subprocess.CompletedProcess]:
    """Run independent tools at the same time, each to its end; their outputs, in order."""
    procs = [subprocess.Popen(mobi_argv(domain, *c), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              stdin=subprocess.DEVNULL) for c in calls]
    deadline = time.monotonic() + timeout
    out = []
    try:
        for p in procs:
            o, e = p.communicate(timeout=max(1.0, deadline - time.monotonic()))
            out.append(subprocess.CompletedProcess(p.args, p.returncode, o, e))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(5.0)
    return out


class Tool:
    """A long-running tool (hz, echo) whose stdout lines wake ``wait_line``."""

    def __init__(self, domain: int, *args: str):
        self.proc = subprocess.Popen(mobi_argv(domain, *args), stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True)
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()
        with self._cond:
            self.lines.append("<eof>")
            self._cond.notify_all()

    def wait_for(self, predicate, timeout: float, what: str):
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                v = predicate(self.lines)
                if v:
                    return v
                left = deadline - time.monotonic()
                if left <= 0 or (self.lines and self.lines[-1] == "<eof>"):
                    raise TimeoutError(f"{what}: output so far:\n" + "\n".join(self.lines[-20:]))
                self._cond.wait(left)

    def stop(self) -> str:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(10.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        self._t.join(5.0)
        return "\n".join(self.lines)


def hz_reports(lines: list[str]) -> list[tuple[float, int]]:
    """(average rate, window) of every complete hz report."""
    out = []
    for a, b in zip(lines, lines[1:]):
        if a.startswith("average rate: ") and b.startswith("\tmin: "):
            out.append((float(a.split(": ")[1]), int(b.rsplit("window: ", 1)[1])))
    return out


def measure_hz(domain: int, topics_windows: dict[str, int]) -> dict[str, tuple[float, list[str]]]:
    """Run ``topic hz`` on each topic at once (a key ``"TOPIC --flag"`` adds the flag); the first
    report whose window holds its count."""
    tools = {t: Tool(domain, "topic", "hz", *t.split(), "--window", str(n)) for t, n in topics_windows.items()}
    out = {}
    try:
        for t, n in topics_windows.items():
            reps = tools[t].wait_for(lambda ls, n=n: [r for r in hz_reports(ls) if r[1] >= n], 90.0,
                                     f"hz {t} with a window of {n}")
            out[t] = (reps[0][0], list(tools[t].lines))
    finally:
        for tool in tools.values():
            tool.stop()
    return out


def graph_topics(probe) -> dict[str, tuple[str, ...]]:
    """The probe's view of the graph's non-hidden topics: name -> types."""
    return {t: tuple(ts) for t, ts in probe.node.get_topic_names_and_types()
            if not any(p.startswith("_") for p in t.split("/") if p)}


def listing_agrees(probe, domain: int, flags: list[str], parse, expect, bound: float = LIST_BOUND):
    """Run ``topic list FLAGS`` until its parsed output equals ``expect(graph)``, the probe's view
    of the graph the same before and after the run; bounded by ``bound`` [s, wall]. Returns the
    last run's (parsed output, graph): the caller's asserts then fail on the last disagreement.

    A tool run that disagrees is run again: the tool's new participant has to discover every
    endpoint of every node, and beside two busy loops its settle (docs/cli.md) sometimes ends
    before a node's later endpoints arrive (the world model's /tf, /tf_static, /worldmodel/markers
    were missed). The graph the probe has held all along does not have that problem. Each run
    ends on its own (no sleep between runs); a tool that keeps printing a wrong list fails."""
    deadline = time.monotonic() + bound
    attempt = 0
    while True:
        attempt += 1
        before = graph_topics(probe)
        res = mobi(domain, "topic", "list", *flags)
        after = graph_topics(probe)
        assert res.returncode == 0, res.stderr
        listed = parse(res.stdout)
        if before == after and listed == expect(before):
            if attempt > 1:
                print(f"topic list {' '.join(flags)}: agreed with the graph on attempt {attempt}")
            return listed, before
        shown = set(listed)
        print(f"topic list {' '.join(flags)} attempt {attempt}: graph still {before == after}, "
              f"missing {sorted(set(before) - shown)}, extra {sorted(shown - set(before))}")
        if time.monotonic() >= deadline:
            assert before == after, f"the graph kept changing for {bound:g} s"
            return listed, before


def stamp_s(st) -> float:
    return st.sec + 1e-9 * st.nanosec


def yaw_of(msg) -> float:
    q = msg.pose.pose.orientation
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


# ============================================================================== sim at rate 0

class TestSimAtRate0:
    """The sim profile at --rate 0 (lockstep)."""

    def test_topic_list_equals_the_graph(self, sim0):
        """``topic list -t`` prints exactly the graph's (non-hidden) topics with their types, and
        ``topic list`` their names, sorted."""
        def typed(out: str) -> dict:
            listed = {}
            for line in out.splitlines():
                name, _, types = line.partition(" [")
                listed[name] = tuple(types.rstrip("]").split(", "))
            return listed

        listed, graph = listing_agrees(sim0.probe, sim0.domain, ["-t"], typed, lambda g: g)
        # the probe's own endpoints (its /clock subscription) are in both views: the graph is shared
        assert listed == graph
        assert {"/odom", "/bumpers", "/sonar/range", "/clock", "/cmd_vel", "/base/estop"} <= set(listed)
        assert listed["/odom"] == ("nav_msgs/msg/Odometry",)
        assert listed["/bumpers"] == ("mobi_interfaces/msg/BumperState",)
        names, graph = listing_agrees(sim0.probe, sim0.domain, [], str.split, sorted)
        assert names == sorted(graph)

    @pytest.mark.timeout(600)       # echoes again when the loaded probe missed a message
    def test_echo_once_round_trips(self, sim0):
        """``echo --once`` of odom, bumpers, stereo/verticals and sonar/range parses back into the very
        message the probe received (matched by stamp and frame); the YAML of the project's own types
        included."""
        from mobi_cli.yaml_msg import get_message, messages_equal, set_message_fields
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        probe = sim0.probe
        topics = {"odom": "nav_msgs/msg/Odometry", "bumpers": "mobi_interfaces/msg/BumperState",
                  "sonar/range": "sensor_msgs/msg/Range"}
        if "stereo" in probe.node.get_node_names():
            topics["stereo/verticals"] = "mobi_interfaces/msg/VerticalEdgeArray"
        assert "stereo/verticals" in topics, "the sim profile runs the stereo node"
        reliable = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)
        for t, ty in topics.items():
            if t not in probe.messages:
                probe.subscribe(t, get_message(ty), reliable, keep=5000)
        for t in topics:
            probe.wait_for_messages(t, 1, WAIT)
        import queue
        ended: queue.Queue = queue.Queue()

        def echo(t: str) -> subprocess.Popen:
            """``echo T --once`` started; (t, process, stdout, stderr) into ``ended`` when it ends."""
            p = subprocess.Popen(mobi_argv(sim0.domain, "topic", "echo", t, "--once"), stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)

            def wait_end():
                try:
                    ended.put((t, p, *p.communicate(timeout=TOOL_TIMEOUT)))
                except Exception as e:  # noqa: BLE001 - reported by the test thread
                    ended.put((t, p, None, repr(e)))
            threading.Thread(target=wait_end, daemon=True).start()
            return p

        def compare(t: str, out: str) -> bool:
            """The echoed message against the probe's copy of it (same stamp and frame): True when
            equal (a copy that differs fails here), False when the probe missed that message.

            Beside two busy loops and more, the probe in this loaded test process takes its messages
            late (its reader queues hold 5000 each) and sometimes misses one: a reliable writer's
            history overwrote it before the probe took it. A message the probe missed cannot be
            compared; the probe has missed it once it holds a later message of that frame (one
            writer's messages arrive in order) or its buffer has moved past that stamp."""
            assert out.endswith("---\n") and out.count("\n---\n") == 1, out
            msg = set_message_fields(get_message(topics[t])(), yaml.safe_load(out[: -len("---\n")]))
            key, frame = stamp_s(msg.header.stamp), msg.header.frame_id

            def heard():
                copies, later = [], False
                for m in reversed(probe.messages[t]):
                    if m.header.frame_id != frame:
                        continue
                    s = stamp_s(m.header.stamp)
                    if s > key:
                        later = True
                    elif s == key:
                        copies.append(m)
                    else:
                        break
                return ("copies", copies) if copies else (("missed", None) if later else None)
            try:
                kind, copies = probe.wait_for(heard, ECHO_WAIT, f"the probe's copy of the echoed {t} message")
            except TimeoutError:
                last = probe.messages[t][-1] if probe.messages[t] else None
                raise AssertionError(f"echo {t}: {frame} at {key:.3f} s; the probe's last {t} after "
                                     f"{ECHO_WAIT:g} s: {last and (last.header.frame_id, stamp_s(last.header.stamp))}") from None
            if kind == "missed":
                return False
            assert any(messages_equal(m, msg) for m in copies), \
                f"echo {t} printed\n{out}\nthe probe's message of that stamp and frame: {copies[-1]}"
            return True

        procs = {t: echo(t) for t in topics}
        attempts = dict.fromkeys(topics, 1)
        try:
            while any(attempts[t] for t in topics):
                t, p, out, err = ended.get(timeout=TOOL_TIMEOUT + 10.0)
                assert out is not None and p.returncode == 0, f"echo {t}: {err}"
                if compare(t, out):          # the checks one at a time, in the order the echoes end
                    attempts[t] = 0
                    continue
                print(f"echo {t} attempt {attempts[t]}: the probe missed the echoed message: echo again")
                assert attempts[t] < 5, f"echo {t}: the probe missed all five echoed messages"
                attempts[t] += 1
                procs[t] = echo(t)
        finally:
            for p in procs.values():
                if p.poll() is None:
                    p.kill()
                    p.wait(5.0)


    def test_hz_at_rate_0_within_2_percent_of_sim_time_rate(self, sim0):
        res = measure_hz(sim0.domain, {"sonar/range": 1200, "bumpers": 500})
        for topic, want in (("sonar/range", SONAR_HZ), ("bumpers", BUMPERS_HZ)):
            rate, lines = res[topic]
            assert lines[0] == f"measuring /{topic} in sim time (header stamps)"
            err = (rate - want) / want
            print(f"hz {topic} at rate 0: {rate:.3f} Hz vs {want:g} ({100 * err:+.2f} %)")
            assert abs(err) < 0.02, lines[-6:]


# ---------------------------------------------------------------------------------- teleop in tmux

class Tmux:
    """One teleop in a private tmux server: ``keys(k)``, ``screen()``, ``pid``."""

    def __init__(self, domain: int):
        self.sock = f"mobi-cli-{uuid.uuid4().hex[:8]}"
        cmd = "exec " + " ".join(mobi_argv(domain, "teleop"))
        subprocess.run(["tmux", "-L", self.sock, "new-session", "-d", "-s", "t", "-x", "220", "-y", "20", cmd],
                       check=True, env=dict(os.environ))
        self.pid = int(self._tmux("display-message", "-p", "-t", "t", "#{pane_pid}").strip())

    def _tmux(self, *args: str) -> str:
        return subprocess.run(["tmux", "-L", self.sock, *args], capture_output=True, text=True,
                              timeout=10.0).stdout

    def keys(self, *keys: str) -> None:
        self._tmux("send-keys", "-t", "t", "-l", *keys)

    def screen(self) -> str:
        return self._tmux("capture-pane", "-p", "-t", "t")

    def wait_screen(self, needle, timeout: float) -> str:
        """Bounded wait for ``needle`` (or any of a tuple of them) on the screen (tmux has no event
        for a redraw: re-read at 20 Hz)."""
        needles = (needle,) if isinstance(needle, str) else tuple(needle)
        deadline = time.monotonic() + timeout
        while True:
            s = self.screen()
            if any(n in s for n in needles):
                return s
            if time.monotonic() > deadline:
                raise TimeoutError(f"{needle!r} not on the teleop's screen:\n{s}")
            threading.Event().wait(0.05)

    def close(self) -> None:
        subprocess.run(["tmux", "-L", self.sock, "kill-server"], capture_output=True, timeout=10.0)


class Repeater:
    """A held key: the key sent every 0.1 s (a terminal's auto-repeat) until ``release()``."""

    def __init__(self, tmux: Tmux, key: str):
        self._stop = threading.Event()
        self.last_sent = None
        self._t = threading.Thread(target=self._run, args=(tmux, key), daemon=True)
        self._t.start()

    def _run(self, tmux: Tmux, key: str) -> None:
        while not self._stop.is_set():
            tmux.keys(key)
            self.last_sent = time.monotonic()
            self._stop.wait(0.1)

    def release(self) -> None:
        self._stop.set()
        self._t.join(5.0)


# ============================================================================== robot at rate 1

class TestRobotAtRate1:
    """The robot profile at --rate 1 (lockstep)."""

    def test_param_set_get_and_rejections(self, robot1):
        # here, not beside the rate-0 stack: a tool run is mostly its Python start, which a stack at
        # rate 0 (as fast as the two cores go) slowed to 2.5-4 s a tool; tools that do not depend on
        # each other run at once
        d = robot1.domain
        get = ("param", "get", "/base", "limits.max_speed")
        first, ro, names = mobi_many(d, get, ("param", "set", "/sim", "rate", "2.0"), ("param", "list", "/base"))
        assert first.stdout == "Double value is: 0.4\n", first.stdout + first.stderr
        # the sim refuses changes after start
        assert ro.returncode == 1 and ro.stdout.startswith("Setting parameter failed: sim parameters are read at start only")
        assert "  limits.max_speed" in names.stdout.splitlines()
        res = mobi(d, "param", "set", "/base", "limits.max_speed", "0.3")
        assert (res.returncode, res.stdout) == (0, "Set parameter successful\n")
        relative, bad, dump = mobi_many(d, ("param", "get", "base", "limits.max_speed"),
                                        ("param", "set", "/base", "limits.max_speed", "fast"), ("param", "dump", "/base"))
        assert relative.stdout == "Double value is: 0.3\n"
        assert bad.returncode == 1
        assert bad.stdout == "Setting parameter failed: Wrong parameter type, expected 'Type.DOUBLE' got 'Type.STRING'\n"
        assert yaml.safe_load(dump.stdout)["/base"]["ros__parameters"]["limits"]["max_speed"] == 0.3
        assert mobi(d, *get).stdout == "Double value is: 0.3\n"       # the rejected set changed nothing
        assert mobi(d, "param", "set", "/base", "limits.max_speed", "0.4").returncode == 0

    def test_hz_at_rate_1_within_2_percent_of_sim_time_rate(self, robot1):
        # header stamps (the default in sim time): within 2 %. ros2cli's arrival times, in sim time
        # as the tool's last /clock gives it, read to a few % over 5 s (+1.5 % seen with three tools
        # at once); only a gross error is checked there (wall time would read the same at rate 1)
        res = measure_hz(robot1.domain, {"sonar/range": 600, "bumpers": 250,
                                         "sonar/range --use-receipt-time": 600})
        for topic, want in (("sonar/range", SONAR_HZ), ("bumpers", BUMPERS_HZ),
                            ("sonar/range --use-receipt-time", SONAR_HZ)):
            rate, lines = res[topic]
            base = "sim time (/clock, arrival times)" if "receipt" in topic else "sim time (header stamps)"
            assert lines[0] == f"measuring /{topic.split()[0]} in {base}"
            err = (rate - want) / want
            print(f"hz {topic} at rate 1: {rate:.3f} Hz vs {want:g} ({100 * err:+.2f} %)")
            assert abs(err) < (0.05 if "receipt" in topic else 0.02), lines[-6:]


    def test_action_send_goal_moves_the_robot_and_prints_feedback(self, robot1):
        from nav_msgs.msg import Odometry

        from mobi_common.node_util import SENSOR_QOS
        probe = robot1.probe
        for t in ("odom", "sim/ground_truth"):
            if t not in probe.messages:
                probe.subscribe(t, Odometry, SENSOR_QOS, keep=2000)
        od = probe.wait_for_messages("odom", 1, WAIT)[-1]
        gt0 = probe.wait_for_messages("sim/ground_truth", 1, WAIT)[-1]
        x, y, th = od.pose.pose.position.x, od.pose.pose.position.y, yaw_of(od)
        ex, ey = x + 0.4 * math.cos(th), y + 0.4 * math.sin(th)
        goal = (f"{{frame_id: odom, mode: 1, points: [{{x: {x!r}, y: {y!r}}}, {{x: {ex!r}, y: {ey!r}}}], "
                f"max_speed: 0.3, max_accel: 0.3, max_lat_accel: 0.3, max_lat_jerk: 1.0, max_yaw_rate: 0.5}}")
        res = mobi(robot1.domain, "action", "send_goal", "base/follow_path", "mobi_interfaces/action/FollowPath",
                   goal, "--feedback")
        assert res.returncode == 0, res.stdout + res.stderr
        assert "Goal accepted with ID: " in res.stdout
        assert res.stdout.count("Feedback:\n    progress: ") >= 3
        assert res.stdout.rstrip().endswith("Goal finished with status: SUCCEEDED")
        result = yaml.safe_load(res.stdout.split("Result:\n    ", 1)[1].split("\n\nGoal finished")[0])
        assert result["outcome"] == 0
        gt1 = probe.messages["sim/ground_truth"][-1]
        moved = math.hypot(gt1.pose.pose.position.x - gt0.pose.pose.position.x,
                           gt1.pose.pose.position.y - gt0.pose.pose.position.y)
        assert moved == pytest.approx(0.4, abs=0.03)

    @pytest.mark.skipif(shutil.which("tmux") is None, reason="needs tmux")
    def test_teleop_drives_stops_on_release_and_when_killed(self, robot1):
        from nav_msgs.msg import Odometry

        from mobi_common.node_util import SENSOR_QOS
        from mobi_launch.harness import process_alive, wait_gone
        probe = robot1.probe
        if "sim/ground_truth" not in probe.messages:
            probe.subscribe("sim/ground_truth", Odometry, SENSOR_QOS, keep=2000)
        gt = lambda: probe.messages["sim/ground_truth"][-1]           # noqa: E731
        speed = lambda m: math.hypot(m.twist.twist.linear.x, m.twist.twist.linear.y)  # noqa: E731
        probe.wait_for_messages("sim/ground_truth", 1, WAIT)

        def stopped():
            m = gt()
            return speed(m) < 0.005 and abs(m.twist.twist.angular.z) < 0.01

        def sim_now():
            return probe.node.get_clock().now().nanoseconds * 1e-9

        tmux = Tmux(robot1.domain)
        try:
            # the status line once base/estop is heard: clear, or the link watchdog's stop (an
            # earlier test's heartbeats ended), which the first motion key clears; never latched
            screen = tmux.wait_screen(("e-stop: clear", "e-stop: link watchdog"), 20.0)
            assert "LATCHED" not in screen and "unknown" not in screen, screen
            assert "speed 0.20 m/s  turn 0.30 rad/s | stopped" in screen
            assert "sim time (/clock)" in screen
            probe.wait_for(lambda: any(e.node_name.startswith("_mobi_teleop_")
                                       for e in probe.node.get_publishers_info_by_topic("/cmd_vel")),
                           WAIT, "the teleop's cmd_vel publisher")

            def drive(key: str, check) -> None:
                probe.wait_for(stopped, WAIT, "the robot at rest")
                m0 = gt()
                x0, y0, th0 = m0.pose.pose.position.x, m0.pose.pose.position.y, yaw_of(m0)
                held = Repeater(tmux, key)
                try:
                    def progressed():
                        m = gt()
                        dx, dy = m.pose.pose.position.x - x0, m.pose.pose.position.y - y0
                        bx = math.cos(th0) * dx + math.sin(th0) * dy         # body frame at the start
                        by = -math.sin(th0) * dx + math.cos(th0) * dy
                        dth = math.remainder(yaw_of(m) - th0, 2 * math.pi)
                        return (bx, by, dth) if check(bx, by, dth) is not None else None
                    moved = probe.wait_for(progressed, WAIT, f"the robot moving on key {key!r}")
                    assert check(*moved), (key, moved)
                    assert NAMES[key] in tmux.screen()
                finally:
                    held.release()
                released = sim_now()
                probe.wait_for(stopped, WAIT, f"the robot stopping after key {key!r} was released")
                # key timeout 0.6 s (wall), then zero commands decelerating at limits.max_accel
                assert sim_now() - released < 2.5
                tmux.wait_screen("| stopped |", 5.0)

            from mobi_cli.teleop_keys import NAMES

            def ahead(bx, by, dth):           # forward 10 cm, sideways and turn small
                return (abs(by) < 0.02 and abs(dth) < 0.05) if bx > 0.1 else None

            def left(bx, by, dth):
                return (abs(bx) < 0.02 and abs(dth) < 0.05) if by > 0.1 else None

            def ccw(bx, by, dth):
                return (math.hypot(bx, by) < 0.02) if dth > 0.25 else None

            drive("i", ahead)
            drive("j", left)
            drive("a", ccw)

            tmux.keys("R")                                   # nothing latched: nothing to confirm
            tmux.wait_screen("no latched e-stop to reset", 5.0)

            # killed while driving: the base's cmd_vel timeout stops the robot
            probe.wait_for(stopped, WAIT, "the robot at rest")
            held = Repeater(tmux, "i")
            try:
                probe.wait_for(lambda: speed(gt()) > 0.15, WAIT, "the robot driving forward")
                os.kill(tmux.pid, signal.SIGKILL)
                killed, v_kill = sim_now(), speed(gt())
                assert wait_gone(tmux.pid, 10.0) and not process_alive(tmux.pid)
            finally:
                held.release()
            # the truth's own stamp when it is at rest, not the probe's clock when that message was
            # taken (a loaded probe takes it late: 0.70 s was read at load average 22)
            rest = probe.wait_for(lambda: stopped() and gt(), WAIT, "the robot stopping after the teleop was killed")
            took = stamp_s(rest.header.stamp) - killed
            print(f"teleop killed at {v_kill:.3f} m/s: stopped {took:.2f} s (sim) later")
            # cmd_timeout 0.1 s + stop_time 0.15 s + the wheels' lag (docs/base.md: < 0.45 s), and
            # well under the 0.6 s key timeout a live teleop would take
            assert took < 0.6
        finally:
            tmux.close()
