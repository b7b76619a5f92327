"""Headless test helpers: isolated DDS domains, a probe node on a private context, bounded waits.

Used by unit tests of single nodes (with the collaborator faked in the test) and by the
integration tests under ``test/`` (with the real launcher). No sleeps: every wait is
``wait_for(predicate, timeout)`` on a condition variable that the probe's callbacks notify.
"""
from __future__ import annotations

import os
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable

import rclpy
from rclpy.context import Context
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node

FAST_DISCOVERY_XML = Path(__file__).resolve().parent.parent / "config" / "fastdds_fast_discovery.xml"


def isolated_ros_env(domain_id: int, base: dict | None = None) -> dict:
    """Environment for a process on its own ROS domain with localhost-only discovery."""
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_STATIC_PEERS", None)
    env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(FAST_DISCOVERY_XML)
    env["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
    if not env.get("AMENT_PREFIX_PATH"):        # a venv's python run directly (bench/*.py): its prefix
        env["AMENT_PREFIX_PATH"] = os.environ.get("VIRTUAL_ENV") or sys.prefix
    env["PYTHONUNBUFFERED"] = "1"
    return env


def pick_domain_id(worker: str = "") -> int:
    """A domain id for this test session: distinct per pytest-xdist worker and per process.

    Valid ROS domain ids for localhost are 0..101 (and 215..232); use 1..100 spread by pid.
    """
    w = 0
    if worker.startswith("gw"):
        w = int(worker[2:]) + 1
    return 1 + (os.getpid() * 7 + w * 13) % 100


#: private contexts closed so far (Probe, NodeRunner): a test session collects garbage when this
#: changed, so that a closed context's DDS participant leaves the ROS graph (see the root conftest)
closed_contexts = 0


def note_closed() -> None:
    global closed_contexts
    closed_contexts += 1


class NodeRunner:
    """A node under test built on its own private context and spun in a background thread.

    ``factory(context) -> Node``; ``threads`` > 1 spins it in a MultiThreadedExecutor (a node whose
    action or service callbacks block). ``close()`` destroys the node, shuts the context down and
    joins.
    """

    def __init__(self, factory: Callable[[Context], Node], threads: int = 1):
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = factory(self.context)
        self.executor = (SingleThreadedExecutor(context=self.context) if threads <= 1 else
                         MultiThreadedExecutor(num_threads=threads, context=self.context))
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except Exception:  # noqa: BLE001 - the context was shut down under the executor
            if self.context.ok():
                raise

    def close(self) -> None:
        try:
            self.node.destroy_node()
        finally:
            rclpy.try_shutdown(context=self.context)
            self.thread.join(timeout=5.0)
            note_closed()


class Probe:
    """A node on a private context spun in a background thread.

    ``probe.node`` is an ordinary rclpy Node; ``subscribe(topic, type)`` records every message
    into ``probe.messages[topic]`` and wakes waiters. Always ``close()`` (or use as a context
    manager): try_shutdown, then join the thread.
    """

    def __init__(self, name: str = "probe", use_sim_time: bool = False, domain_id: int | None = None):
        self.context = Context()
        kwargs = {}
        if domain_id is not None:
            kwargs["domain_id"] = domain_id
        rclpy.init(context=self.context, **kwargs)
        self.node = Node(name, context=self.context,
                         parameter_overrides=[rclpy.parameter.Parameter(
                             "use_sim_time", rclpy.parameter.Parameter.Type.BOOL, use_sim_time)])
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.messages: dict[str, list[Any]] = {}
        self.errors: list[BaseException] = []   # exceptions raised in callbacks
        self._cond = threading.Condition()
        self._calls: list = []
        self._gc = None
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception as e:  # noqa: BLE001 - surfaced by wait_for, not swallowed
                if not self.context.ok():
                    break  # shut down under us: normal at close()
                with self._cond:
                    self.errors.append(e)
                    self._cond.notify_all()
                continue
            with self._cond:
                self._cond.notify_all()

    def subscribe(self, topic: str, msg_type: Any, qos: Any = 10, keep: int = 100000):
        self.messages.setdefault(topic, [])

        def cb(msg, _topic=topic):
            with self._cond:
                buf = self.messages[_topic]
                buf.append(msg)
                if len(buf) > keep:
                    del buf[: len(buf) - keep]
                self._cond.notify_all()

        return self.node.create_subscription(msg_type, topic, cb, qos)

    def last(self, topic: str):
        buf = self.messages.get(topic) or []
        return buf[-1] if buf else None

    def wait_for(self, predicate: Callable[[], Any], timeout: float, what: str = "condition") -> Any:
        """Wait until ``predicate()`` is truthy (re-checked on every callback); raise on timeout."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                if self.errors:
                    raise RuntimeError(f"a probe callback raised while waiting for {what}") from self.errors[0]
                value = predicate()
                if value:
                    return value
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(f"timed out after {timeout:.1f} s waiting for {what}")
                self._cond.wait(min(remaining, 0.1))

    def wait_for_messages(self, topic: str, count: int = 1, timeout: float = 10.0) -> list:
        self.wait_for(lambda: len(self.messages.get(topic, [])) >= count, timeout,
                      f"{count} message(s) on {topic}")
        return self.messages[topic]

    def wait_for_future(self, future, timeout: float, what: str = "future"):
        self.wait_for(future.done, timeout, what)
        return future.result()

    def in_spin(self, fn: Callable[[], Any], timeout: float = 30.0, what: str = "call") -> Any:
        """Run ``fn()`` on the probe's executor thread and return its value.

        rclpy's ActionClient is not thread-safe: ``send_goal_async`` sends the request and only then
        registers its future, so a response handled by the executor thread in between is dropped
        ("Ignoring unexpected goal response"). Calls like that go through here."""
        if self._gc is None:
            self._gc = self.node.create_guard_condition(self._run_calls)
        box: dict = {}
        with self._cond:
            self._calls.append((fn, box))
        self._gc.trigger()
        self.wait_for(lambda: "value" in box or "error" in box, timeout, what)
        if "error" in box:
            raise box["error"]
        return box["value"]

    def _run_calls(self) -> None:
        with self._cond:
            calls, self._calls = self._calls, []
        for fn, box in calls:
            try:
                box["value"] = fn()
            except Exception as e:  # noqa: BLE001 - handed to the caller
                box["error"] = e

    def close(self) -> None:
        try:
            self.node.destroy_node()
        finally:
            rclpy.try_shutdown(context=self.context)
            self._thread.join(timeout=5.0)
            note_closed()

    def __enter__(self) -> "Probe":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
