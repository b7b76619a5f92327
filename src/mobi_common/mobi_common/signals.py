"""SIGINT for Mobi's node processes: noted, never a KeyboardInterrupt.

A node's module calls :func:`note_sigint` before its imports when it runs as ``__main__`` (the
launcher starts nodes with ``python -m``; importing them, as tests do, changes nothing), and
:func:`mobi_common.node_util.run_node` calls it too. A SIGINT that arrives while the node is still
importing (scipy, OpenCV: about a second) is then remembered and ends the node cleanly once
``run_node`` starts, instead of a KeyboardInterrupt traceback and death by signal; once rclpy is
initialised its own handler shuts the context down and the executor stops (see ``run_node``).
Only the standard library here: this must be cheap to import first.
"""
from __future__ import annotations

import signal
import threading

__all__ = ["note_sigint", "received"]

_received: list[int] = []


def _note(signum, _frame) -> None:
    _received.append(signum)


def note_sigint() -> None:
    """Replace Python's SIGINT handler with one that only notes the signal (main thread only)."""
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) is not _note:
        signal.signal(signal.SIGINT, _note)


def received() -> list[int]:
    """The signals noted so far in this process."""
    return list(_received)
