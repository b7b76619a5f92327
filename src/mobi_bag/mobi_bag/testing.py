"""Test helpers for bags (used by mobi_bag's tests and by integration tests elsewhere).

``start_recorder``/``stop_recorder`` run ``python -m mobi_bag.record`` as a real process;
``PlayerHarness`` runs a :class:`~mobi_bag.player_node.PlayerNode` on a private context (executor
in a thread, ``play()`` in another); ``same_cdr`` compares CDR payloads modulo DDS alignment padding.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

from .cli import ros_parameters as params
from .player_node import PlayerNode


def same_cdr(a: list[bytes], b: list[bytes]) -> bool:
    """Equal CDR payload lists, allowing the 0-3 zero bytes of alignment padding DDS may append."""
    def eq(x: bytes, y: bytes) -> bool:
        if len(x) < len(y):
            x, y = y, x
        return x[:len(y)] == y and len(x) - len(y) < 4 and not any(x[len(y):])
    return len(a) == len(b) and all(eq(x, y) for x, y in zip(a, b))


def start_recorder(out: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mobi_bag.record", "-o", str(out), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))


def stop_recorder(proc: subprocess.Popen, sig=signal.SIGINT, timeout=30.0) -> tuple[str, str]:
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise AssertionError(f"recorder did not stop: {err[-2000:]}")
    return out, err


class PlayerHarness:
    """A PlayerNode on a private context, its executor spun in a thread; play() in another."""

    def __init__(self, ros_args: list[str] | None = None, **kw):
        """``kw``: PlayerSettings fields; ``ros_args``: e.g. ["--ros-args", "-r", "/clock:=/x/clock"]."""
        kw.setdefault("keyboard", False)
        kw.setdefault("wait_for_matched", 5.0)
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = PlayerNode(context=self.context, parameter_overrides=params(kw),
                               cli_args=ros_args)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._spin = threading.Thread(target=self._run, daemon=True)
        self._spin.start()
        self.result = None
        self._play = threading.Thread(target=self._do_play, daemon=True)

    def _run(self):
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - context shut down
                return

    def _do_play(self):
        self.result = self.node.play()

    def start(self, probe=None, matched: tuple = ()) -> "PlayerHarness":
        """Play; first wait until the publishers of ``matched`` (bag topic names) see a subscriber
        (a fresh participant may not have discovered the probe yet)."""
        for topic in matched:
            pub = self.node.pubs[topic]
            probe.wait_for(lambda: pub.get_subscription_count() >= 1, 20.0, f"player {topic} matched")
        self._play.start()
        return self

    def join(self, timeout: float) -> int:
        self._play.join(timeout)
        if self._play.is_alive():
            raise TimeoutError(f"player did not finish within {timeout} s")
        return self.result

    def close(self):
        self.node.stop()
        if self._play.is_alive():
            self._play.join(10)
        rclpy.try_shutdown(context=self.context)
        self._spin.join(5)
        self.node.destroy_node()
        from mobi_common.testing import note_closed
        note_closed()


def recorder_message_counts(node) -> dict:
    """A dict that the recorder's ``/diagnostics`` keep filled on ``node``: topic -> messages
    recorded so far (its ``<topic>.messages`` values). Wait on it to know a topic is in the bag."""
    from diagnostic_msgs.msg import DiagnosticArray

    heard: dict = {}

    def on_diag(msg):
        for st in msg.status:
            if st.name.startswith("bag_recorder"):
                for kv in st.values:
                    if kv.key.endswith(".messages"):
                        heard[kv.key[:-len(".messages")]] = int(kv.value)

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
    return heard
