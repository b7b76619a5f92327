"""Shared by the bench scripts (run as scripts: their directory is on sys.path)."""
from __future__ import annotations

import time


def poll_until(pred, timeout: float, what: str, poll: float = 0.2):
    """Call ``pred`` every ``poll`` s until it returns something truthy (returned); raise
    ``TimeoutError`` naming ``what`` after ``timeout`` s. For what no message announces (a process's
    file, a TCP port, the DDS graph) in a benchmark's harness; tests wait on events instead."""
    deadline = time.monotonic() + timeout
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > deadline:
            raise TimeoutError(f"no {what} within {timeout:g} s")
        time.sleep(poll)
