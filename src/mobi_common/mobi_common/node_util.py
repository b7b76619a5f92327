"""Helpers every Mobi node shares: parameters from a frozen settings dataclass, QoS profiles,
counted rejections on /diagnostics, and the Jazzy ``main`` shape.

Settings convention (STYLE.md 3-4): each component has one frozen dataclass whose fields carry
``metadata={"description": ...}``; :func:`declare_settings` declares one ROS parameter per field
(name = field name, default = field default, with the description) and builds the instance.
"""
from __future__ import annotations

import dataclasses
import os
import sys
import threading
import time
from typing import Any, Callable, Type, TypeVar

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

from mobi_common.signals import note_sigint, received

T = TypeVar("T")

#: Sensor streams as consumed (REP-2003): best effort, keep last 10.
SENSOR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                        reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
#: Sensor streams as published: reliable so a reliable recorder gets everything; a best-effort
#: subscriber still matches a reliable publisher. The history is deep because a simulator running
#: many times faster than real time bursts: a reliable writer drops samples a slow reader has not
#: yet acknowledged once its history is full (measured: depth 10 lost samples at --rate 0).
SENSOR_PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=200,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.VOLATILE)
#: Every-sample state streams at the rate of a fast sim (sonar ranges, heartbeats, poses, /tf,
#: lockstep answers): reliable, and deep enough that a recorder falling a second of wall time behind
#: on a loaded machine does not lose samples at ~1000 messages/s (measured with depth 10-200: a
#: two-host run's recorders lost up to 259 sonar ranges, 105 heartbeats, 181 /tf messages).
STREAM_PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.VOLATILE)
#: Commands and ordinary state.
RELIABLE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
#: Maps and latched state (REP-2003): reliable + transient local, last one kept.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


def take_queued(sub, limit: int = 1000):
    """Yield the messages already queued on subscription ``sub`` without a turn of the executor
    (rclpy's own take call, as its executor makes it), at most ``limit``; stops at the first empty
    take. Raises ``NotImplementedError`` when this rclpy has no such call (the caller then leaves
    the messages to the executor)."""
    try:
        handle, raw = sub.handle, sub.raw
        take = handle.take_message
    except AttributeError as e:
        raise NotImplementedError(f"subscription take unavailable: {e}") from None
    for _ in range(int(limit)):
        with handle:
            taken = take(sub.msg_type, raw)
        if taken is None:
            return
        yield taken[0]


class SubscriptionWaiter:
    """Block until one of ``subs`` has a message, for at most a timeout, without an executor turn.

    The simulator in lockstep waits for its participants' answers inside its stepping callback:
    an rcl wait set on just those subscriptions (what rclpy's executor builds for every entity of
    the node) wakes when an answer arrives, so waiting costs no CPU and no executor overhead.
    The messages stay queued: take them with :func:`take_queued`."""

    def __init__(self, node: Node, subs: list):
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        self._subs = list(subs)
        self._context = node.context
        self._handles = [sub.handle for sub in self._subs]
        self._by_pointer = None              # handle pointer -> subscription, filled at the first wait
        self._ws = None                      # the rcl wait set, built once (building one costs ~0.1 ms)
        self._wait_set_type = _rclpy.WaitSet

    def wait(self, timeout_s: float) -> bool:
        """True when a subscription has data (or the context is going down); False on timeout."""
        ready = self.wait_ready(timeout_s)
        return ready is None or bool(ready)

    def wait_ready(self, timeout_s: float):
        """The subscriptions that have data, in the order given (empty on timeout); None when the
        context is going down. A subscription stays ready while it holds a message (level, not
        edge), so taking one message per wake-up misses nothing. Costs one rcl wait and no
        Python-level object per call (it runs once or twice per lockstep tick)."""
        ctx = self._context
        if not ctx.ok():
            return None
        handles = self._handles
        entered = []
        try:
            ctx.handle.__enter__()
            entered.append(ctx.handle)
            for h in handles:
                h.__enter__()
                entered.append(h)
            ws = self._ws
            if ws is None:
                ws = self._ws = self._wait_set_type(len(handles), 0, 0, 0, 0, 0, ctx.handle)
                self._by_pointer = {h.pointer: sub for h, sub in zip(handles, self._subs)}
            ws.clear_entities()
            for h in handles:
                ws.add_subscription(h)
            ws.wait(max(0, int(timeout_s * 1e9)))
            ready = ws.get_ready_entities("subscription")
        finally:
            for h in reversed(entered):
                h.__exit__(None, None, None)
        if not ready:
            return []
        by = self._by_pointer
        if len(ready) == 1:
            sub = by.get(ready[0])
            return [] if sub is None else [sub]
        got = set(ready)
        return [sub for h, sub in zip(handles, self._subs) if h.pointer in got]


def take_one(sub):
    """One message queued on subscription ``sub`` (rclpy's own take call, as :func:`take_queued`),
    or None when its queue is empty."""
    handle = sub.handle
    with handle:
        taken = handle.take_message(sub.msg_type, sub.raw)
    return None if taken is None else taken[0]


def helper_node(node: Node, suffix: str) -> Node:
    """A node ``<name>_<suffix>`` beside ``node`` (its namespace and context) that no executor
    spins: subscriptions on it hold their messages until taken (:class:`TickInputs`). The process's
    --ros-args (node name, remaps) are ``node``'s: the helper takes none, so subscribe it to names
    as ``node`` resolves them (``node.resolve_topic_name``)."""
    return Node(f"{node.get_name()}_{suffix}", namespace=node.get_namespace(), context=node.context,
                use_global_arguments=False, start_parameter_services=False, enable_rosout=False)


class TickInputs:
    """Lockstep: inputs taken at a tick, then handled in a fixed order (one topic after the
    other, in registration order; each topic's messages in arrival order), every message once.

    Their subscriptions live on a :func:`helper_node` that no executor spins, so a message never
    wakes the node between ticks: it waits in its queue (keep-last ``depth``) until the tick takes
    it (``take_one``)."""

    #: at most this many messages per topic and tick (as ``take_queued``)
    LIMIT = 1000

    def __init__(self):
        self.entries: list = []

    def add(self, sub, callback: Callable) -> None:
        self.entries.append((sub, callback))

    def handle(self) -> int:
        n = 0
        for sub, callback in self.entries:
            for _ in range(self.LIMIT):        # (an empty take costs less than asking which queues hold one)
                m = take_one(sub)
                if m is None:
                    break
                callback(m)
                n += 1
        return n


def create_draining_subscription(node: Node, msg_type, topic: str, callback: Callable[[Any], None],
                                 qos, limit: int = 100, callback_group=None):
    """A subscription whose callback, after the message the executor hands it, also handles (in
    arrival order, up to ``limit``) the messages queued behind it.

    rclpy's executors take one message per subscription per wait, and each wait costs about as
    much Python as handling several messages, so a node fed bursts (a simulator at ``--rate 0``:
    12 sonar readings per 0.1 s of sim time) falls behind and, on a keep-last queue, loses
    messages. Draining takes a burst in one turn. ``callback`` gets each message exactly once."""
    holder = {}
    state = {"drain": True}

    def on_message(msg):
        callback(msg)
        if not state["drain"]:
            return
        queued = take_queued(holder["sub"], limit)
        while True:
            try:
                m = next(queued)
            except StopIteration:
                return
            except NotImplementedError as e:
                state["drain"] = False
                node.get_logger().warning(f"{topic}: {e}; one message per executor turn")
                return
            except Exception:  # noqa: BLE001 - a take during shutdown fails in odd ways (pybind11)
                if not node.context.ok():
                    return                      # shutting down: the executor ends the spin
                raise
            callback(m)

    holder["sub"] = sub = node.create_subscription(msg_type, topic, on_message, qos, callback_group=callback_group)
    return sub


def declare_settings(node: Node, cls: Type[T], prefix: str = "", **overrides: Any) -> T:
    """Declare one parameter per field of the frozen dataclass ``cls`` and return an instance.

    Tuples/lists are declared as arrays. ``overrides`` replace dataclass defaults (not user values).
    Raises ValueError (naming the parameter) when the dataclass's ``__post_init__`` rejects a value.
    """
    values = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            default = f.default_factory()  # type: ignore[misc]
        else:
            raise TypeError(f"{cls.__name__}.{f.name} needs a default to be a parameter")
        default = overrides.get(f.name, default)
        if isinstance(default, tuple):
            default = list(default)
        desc = ParameterDescriptor(description=f.metadata.get("description", ""))
        name = prefix + f.name
        value = node.declare_parameter(name, default, desc).value
        if isinstance(f.default, tuple) or isinstance(overrides.get(f.name), tuple):
            value = tuple(value)
        values[f.name] = value
    try:
        return cls(**values)
    except (TypeError, ValueError) as e:
        raise ValueError(f"node {node.get_name()}: bad parameters: {e}") from None


_UNREPORTED = ("/diagnostics", "/rosout", "/parameter_events")


def matched_readers(node: Node) -> dict[str, int]:
    """Per topic the node publishes (but /diagnostics, /rosout, /parameter_events), the number of
    readers the middleware has matched its publisher with (the least, if it has several)."""
    out: dict[str, int] = {}
    for pub in list(node.publishers):
        try:
            t, n = pub.topic_name, pub.get_subscription_count()
        except Exception:  # noqa: BLE001 - a publisher destroyed meanwhile (InvalidHandle)
            continue
        if t not in _UNREPORTED:
            out[t] = min(n, out.get(t, n))
    return out


class Diagnostics:
    """Counted rejections and health, published on /diagnostics at ``period`` seconds.

    ``reject(reason, detail)`` logs (throttled) and counts; the counts are published as
    key/values of one DiagnosticStatus named ``<node>: <title>`` (level WARN once anything was
    rejected). ``set_value(key, value)`` adds health figures (rates, link state).

    The first Diagnostics of a node also reports ``matched.<topic>``: for each of the node's
    publishers, the number of readers the middleware has matched it with (the writer's side of
    discovery, which no other process can see; :mod:`mobi_bag.matching` reads it to know that a
    recorder gets what is published).

    ``clock``: the clock of the report timer (default the node's: sim time for a node on sim
    time). On the node's clock a steady timer reports too whenever the node's own has not for 1.5
    ``period`` wall seconds: while sim time stands still (a lockstep run held at t = 0 until a
    recorder has matched every writer, as `mobi loop` holds it) the matched counts still go out.
    """

    def __init__(self, node: Node, title: str = "inputs", period: float = 1.0, clock=None):
        self._node = node
        self._title = title
        self.counts: dict[str, int] = {}
        self.values: dict[str, str] = {}
        self._matched = not getattr(node, "_mobi_matched_reported", False)
        if self._matched:
            node._mobi_matched_reported = True
        self._level = DiagnosticStatus.OK
        self._message = "ok"
        self._pub = node.create_publisher(DiagnosticArray, "/diagnostics", RELIABLE_QOS)
        self._timer = node.create_timer(period, self.publish, clock=clock)
        self._period = float(period)
        self._last_wall = time.monotonic()
        if clock is None:
            self._standstill = node.create_timer(period, self._publish_if_quiet,
                                                 clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _publish_if_quiet(self) -> None:
        if time.monotonic() - self._last_wall >= 1.5 * self._period:
            self.publish()

    def reject(self, reason: str, detail: str = "", count: int = 1) -> None:
        """Count ``count`` rejected inputs under ``reason`` and log it (throttled)."""
        self.counts[reason] = self.counts.get(reason, 0) + int(count)
        if detail:      # the latest reason in full on /diagnostics (the log is throttled)
            self.values[f"last_rejected.{reason}"] = detail[:300]
        self._node.get_logger().warning(
            f"rejected input ({reason}): {detail} [count {self.counts[reason]}]",
            throttle_duration_sec=1.0)

    def set_value(self, key: str, value: Any) -> None:
        self.values[key] = str(value)

    def set_status(self, level: int, message: str) -> None:
        self._level, self._message = level, message

    def status(self) -> DiagnosticStatus:
        level = self._level
        if self.counts and level == DiagnosticStatus.OK:
            level = DiagnosticStatus.WARN
        st = DiagnosticStatus(level=bytes([level]) if isinstance(level, int) else level,
                              name=f"{self._node.get_name()}: {self._title}",
                              hardware_id=self._node.get_fully_qualified_name(),
                              message=self._message if not self.counts else
                              f"{sum(self.counts.values())} inputs rejected")
        st.values = [KeyValue(key=f"rejected.{k}", value=str(v)) for k, v in sorted(self.counts.items())]
        st.values += [KeyValue(key=k, value=v) for k, v in sorted(self.values.items())]
        if self._matched:
            st.values += [KeyValue(key=f"matched.{t}", value=str(n)) for t, n in sorted(matched_readers(self._node).items())]
        return st

    def publish(self) -> None:
        self._last_wall = time.monotonic()
        msg = DiagnosticArray()
        msg.header.stamp = self._node.get_clock().now().to_msg()
        msg.status = [self.status()]
        self._pub.publish(msg)


#: the executor of single-threaded nodes: "events" (rclpy's experimental EventsExecutor, the
#: default: about half the CPU per message on a 50 Hz topic; the default demo 22 % less CPU in all)
#: or "single" (rclpy's SingleThreadedExecutor). The sim keeps "single" whatever this says: under
#: the EventsExecutor its device subscriptions (the head's pan command) waited behind its stepping
#: timer, and the demo's sense views took 3-4 s of sim time instead of 1 s (docs/lockstep.md)
EXECUTOR_ENV = "MOBI_EXECUTOR"
EXECUTORS = ("single", "events")
DEFAULT_EXECUTOR = "events"


def make_executor(multithreaded: bool = False, kind: str | None = None):
    """The executor a node spins in: a MultiThreadedExecutor when ``multithreaded``, else the kind
    named by ``kind`` or the environment's MOBI_EXECUTOR (default ``DEFAULT_EXECUTOR``). An unknown name is a
    ValueError that names the variable and the choices."""
    if multithreaded:
        return MultiThreadedExecutor()
    kind = (kind if kind is not None else os.environ.get(EXECUTOR_ENV, "")).strip().lower() or DEFAULT_EXECUTOR
    if kind == "single":
        return SingleThreadedExecutor()
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    raise ValueError(f"{EXECUTOR_ENV}={kind!r}: not an executor (choose one of {', '.join(EXECUTORS)})")


class ExecutorCall:
    """``fn()`` run soon on the thread that spins ``node``, once ``trigger()`` is called from any
    thread: a guard condition's job, for every executor (rclpy's EventsExecutor has no guard
    conditions: "Guard conditions not supported"). Triggers while a call is still pending make one
    call, as a guard condition's do. A trigger before the node spins does nothing (no node here
    triggers before it spins: their triggers come from callbacks or from worker threads the
    callbacks start)."""

    def __init__(self, node: Node, fn: Callable[[], None] | None = None):
        self._node = node
        self._fn = fn if fn is not None else (lambda: None)
        self._lock = threading.Lock()
        self._pending = False

    def trigger(self) -> None:
        ex = self._node.executor
        if ex is None:
            return
        with self._lock:
            if self._pending:
                return
            self._pending = True
        ex.create_task(self._run)

    def _run(self) -> None:
        with self._lock:
            self._pending = False
        self._fn()


class WorkerGoal:
    """What a worker thread sees of an action goal (:class:`ThreadedGoals`): ``request``,
    ``goal_id``, ``is_cancel_requested`` and ``publish_feedback`` are the goal handle's;
    ``succeed()``, ``abort()`` and ``canceled()`` are noted, and applied when the goal ends."""

    def __init__(self, handle):
        self._handle = handle
        self.outcome: str | None = None

    @property
    def request(self):
        return self._handle.request

    @property
    def goal_id(self):
        return self._handle.goal_id

    @property
    def is_cancel_requested(self) -> bool:
        return self._handle.is_cancel_requested

    def publish_feedback(self, feedback) -> None:
        self._handle.publish_feedback(feedback)

    def succeed(self) -> None:
        self.outcome = "succeed"

    def abort(self) -> None:
        self.outcome = "abort"

    def canceled(self) -> None:
        self.outcome = "canceled"


class ThreadedGoals:
    """An action server's goals, each run by ``work(goal) -> result`` in a worker thread of its own
    (its waits block), while the node spins in one thread. Pass ``accepted`` as the server's
    ``handle_accepted_callback`` and ``deliver`` as its ``execute_callback``.

    The goal stays ACCEPTED while the worker runs (as base/follow_path's goals do). When the worker
    returns, the executor's thread calls ``goal_handle.execute()``: ``deliver`` sets the terminal
    state the worker chose on its :class:`WorkerGoal` (none chosen: aborted) and returns its result.
    A worker that raised has its exception raised there: rclpy logs it and aborts the goal.

    Not an ``async`` execute callback awaiting the worker: rclpy's single-threaded executor runs
    such a coroutine again at every wake-up, for as long as the goal runs (the default demo, the
    planner's mission and the world model's senses: 273 CPU s with it, 190 without, docs/demo.md),
    and the EventsExecutor runs it in a busy loop (a core: 140 CPU s in the planner alone)."""

    def __init__(self, node: Node, work: Callable[[WorkerGoal], Any], name: str = "goal"):
        self._node = node
        self._work = work
        self._name = name
        self._lock = threading.Lock()
        self._done: dict[bytes, tuple] = {}

    def accepted(self, handle) -> None:
        goal = WorkerGoal(handle)

        def run():
            try:
                out = (goal, self._work(goal), None)
            except BaseException as e:  # noqa: BLE001 - raised again on the executor's thread
                out = (goal, None, e)
            with self._lock:
                self._done[bytes(handle.goal_id.uuid)] = out
            ex = self._node.executor
            if ex is not None:
                ex.create_task(handle.execute)
        threading.Thread(target=run, name=self._name, daemon=True).start()

    def deliver(self, handle):
        with self._lock:
            goal, result, error = self._done.pop(bytes(handle.goal_id.uuid))
        if error is not None:
            raise error
        if goal.outcome == "succeed":
            handle.succeed()
        elif goal.outcome == "canceled" and handle.is_cancel_requested:
            handle.canceled()
        else:
            handle.abort()
        return result


#: the longest an EventsExecutor waits in one spin_once before looking at the context again [s]
EVENTS_WAKE_S = 0.25


def spin(executor, context) -> None:
    """Spin ``executor`` until ``context`` shuts down (ExternalShutdownException once rclpy's
    signal handler has shut it down). rclpy's own executors spin; the EventsExecutor turns in
    bounded spin_once calls, because its ``spin()`` in this rclpy (7.1) neither ran timers nor
    returned on SIGINT in a node that notes SIGINT (mobi_common.signals): seen as a node that never
    started and never stopped."""
    if isinstance(executor, (SingleThreadedExecutor, MultiThreadedExecutor)):
        executor.spin()
        return
    while context.ok():
        executor.spin_once(timeout_sec=EVENTS_WAKE_S)


def run_node(factory: Callable[[], Node], args: list[str] | None = None, multithreaded: bool = False,
             executor: str | None = None) -> int:
    """The Jazzy main shape: init, build, spin, and always destroy + try_shutdown.

    ``executor``: the kind of :func:`make_executor` (default: MOBI_EXECUTOR, else ``DEFAULT_EXECUTOR``).

    Returns a process exit code: 0 on a clean stop (SIGINT/SIGTERM), 1 when the node raised,
    2 when its parameters were rejected at construction.

    SIGINT stops the node the way SIGTERM does: rclpy's own handler shuts the context down and the
    executor ends with ExternalShutdownException. Python's default SIGINT handler is replaced by one
    that only notes the signal, because its KeyboardInterrupt can fire inside the Python code that
    rclpy's C++ take/publish calls run (message conversion) and come out as an unrelated pybind11
    RuntimeError ("Unable to convert call argument '0' ..."): seen as nodes exiting 1 on SIGINT.
    """
    note_sigint()
    rclpy.init(args=args if args is not None else sys.argv)
    node = None
    code = 0
    try:
        if received():          # stopped while still importing: rclpy's handler was not there yet
            return 0
        node = factory()
        ex = make_executor(multithreaded, executor)
        ex.add_node(node)
        spin(ex, node.context)
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0
    except ValueError as e:  # bad parameters / description: a clear message, no traceback
        if received() or not rclpy.ok():
            code = 0            # a signal during start-up: construction failed because we stop
        else:
            print(f"[fatal] {e}", file=sys.stderr)
            code = 2
    except Exception:  # noqa: BLE001 - re-raised unless it is the stop itself
        if not (received() or not rclpy.ok()):
            raise
        code = 0                # the context went down under a call in flight: that is the stop
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


class GoalRejected(RuntimeError):
    """The action server refused the goal."""


def call_in_executor(node, fn, timeout: float = 30.0):
    """Run ``fn()`` on the thread that spins ``node`` and return its value; call it from a worker
    thread only. rclpy's ActionClient sends a goal (or result) request and only then registers its
    sequence number, without a lock: a response taken by the executor in between is dropped
    ("Ignoring unexpected goal response") and the goal's future never completes (seen: a sense
    waiting 300 s on its sonar scan). Sending from the executor's own thread closes that gap."""
    import threading

    ex = node.executor
    if ex is None:
        return fn()
    done = threading.Event()
    box: dict = {}

    def run():
        try:
            box["value"] = fn()
        except BaseException as e:  # noqa: BLE001 - handed back to the caller
            box["error"] = e
        done.set()
    ex.create_task(run)
    if not done.wait(timeout):
        raise TimeoutError(f"the executor did not run the call within {timeout:g} s")
    if "error" in box:
        raise box["error"]
    return box["value"]


def run_action(client, goal, timeout: float, attempts: int = 1):
    """Send ``goal`` on action ``client`` from a worker thread (the node spins in an executor
    elsewhere) and block until its result, at most ``timeout`` wall seconds per attempt. A goal
    not answered in its attempt is sent again (a request sent before the server's reader matched is
    lost); a later answer to an earlier copy counts too. Returns the result message (``.result`` of
    the GetResult response); raises :class:`GoalRejected` or ``TimeoutError``."""
    import threading

    done = threading.Event()
    box: dict = {}

    def on_result(fut):
        box["result"] = fut.result()
        done.set()

    def on_goal(fut):
        h = fut.result()
        if not h.accepted:
            box["rejected"] = True
            done.set()
            return
        h.get_result_async().add_done_callback(on_result)

    for _ in range(max(1, int(attempts))):
        call_in_executor(client._node, lambda: client.send_goal_async(goal)).add_done_callback(on_goal)
        if done.wait(timeout):
            break
    else:
        raise TimeoutError(f"no result within {attempts} x {timeout:g} s")
    if box.get("rejected"):
        raise GoalRejected("the goal was rejected")
    return box["result"].result


def call_service(client, request, timeout: float, resend: float = 0.0):
    """Call service ``client`` from a worker thread (the node spins in an executor elsewhere) and
    block until the first answer, at most ``timeout`` wall seconds in all. With ``resend > 0`` the
    request is sent again every ``resend`` s while unanswered (a request, or its answer, lost on a
    lossy link or sent before the server's answer writer matched our reader is never repeated by
    the middleware); an answer to any copy counts, the pending rest are dropped. Only for requests
    the server treats as idempotent (e.g. one carrying an id it answers again). Returns the
    response; raises ``TimeoutError`` or the call's own exception."""
    import threading
    import time

    done = threading.Event()
    sent: list = []
    deadline = time.monotonic() + timeout
    try:
        while True:
            fut = client.call_async(request)
            fut.add_done_callback(lambda _f: done.set())
            sent.append(fut)
            left = deadline - time.monotonic()
            if done.wait(min(left, resend) if resend > 0 else left):
                break
            if time.monotonic() >= deadline:
                n = len(sent)
                raise TimeoutError(f"no answer within {timeout:g} s"
                                   + (f" ({n} request{'s' if n != 1 else ''} sent)" if resend > 0 else ""))
        first = next(f for f in sent if f.done())
        if first.exception() is not None:
            raise first.exception()
        return first.result()
    finally:
        for f in sent:
            if not f.done():
                client.remove_pending_request(f)


def wait_until(cond, pred, timeout: float, what: str, error=TimeoutError, poll: float = 0.1):
    """Block on threading.Condition ``cond`` until ``pred()`` is truthy (checked under the lock
    and on every notify, at least every ``poll`` s), at most ``timeout`` wall seconds; returns
    its value, or raises ``error("timed out after ... waiting for <what>")``."""
    import time

    deadline = time.monotonic() + timeout
    with cond:
        while True:
            v = pred()
            if v:
                return v
            left = deadline - time.monotonic()
            if left <= 0:
                raise error(f"timed out after {timeout:g} s waiting for {what}")
            cond.wait(min(left, poll))


def odom_refused(diag: "Diagnostics", msg, odom_frame: str) -> bool:
    """True (and counted on ``diag``) for a nav_msgs/Odometry not in ``odom_frame`` ('' accepted) or
    with a non-finite orientation (an inf in the quaternion still gives a finite yaw)."""
    import math
    if msg.header.frame_id not in ("", odom_frame):
        diag.reject("wrong_frame", f"odom in {msg.header.frame_id[:80]!r}, not {odom_frame!r}")
        return True
    q = msg.pose.pose.orientation
    if not all(math.isfinite(v) for v in (q.x, q.y, q.z, q.w)):
        diag.reject("bad_odom", "odom with a non-finite orientation")
        return True
    return False
