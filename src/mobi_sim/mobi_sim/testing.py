"""Test support for the sim node (not imported by the node): the node on a private context, spun
in a thread."""
from __future__ import annotations

import threading
from contextlib import contextmanager

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from mobi_common.testing import note_closed
from mobi_sim.sim_node import SimNode

__all__ = ["running_sim"]


@contextmanager
def running_sim(**params):
    """SimNode on a private context, spun in a thread; always torn down."""
    params.setdefault("devices", ["none"])
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        node = SimNode(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    except BaseException:
        rclpy.try_shutdown(context=ctx)
        raise
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    stop = threading.Event()

    def spin():
        while not stop.is_set() and ctx.ok():
            try:
                ex.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - context going down under us
                if ctx.ok() and not stop.is_set():
                    raise
                break

    th = threading.Thread(target=spin, daemon=True)
    th.start()
    try:
        yield node
    finally:
        stop.set()
        th.join(5.0)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        note_closed()
