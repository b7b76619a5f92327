"""Shared pieces of the fuzz tests (docs/fuzz.md): hypothesis settings, per-entry-point case
counts with a pytest summary, strategies for hostile inputs, and in-process nodes.

Every fuzz test is deterministic (``derandomize=True``, no example database) and runs a fixed
number of cases per entry point: the test's default, or ``MOBI_FUZZ_EXAMPLES`` when set (to run
more, e.g. ``MOBI_FUZZ_EXAMPLES=2000 scripts/test -k fuzz``). Each case calls :func:`case` with the
entry point's name (``node:kind:name``); the counts are printed at the end of the pytest run
("fuzz cases per entry point") and written to ``fuzz_counts.json`` in pytest's base temp dir.
"""
from __future__ import annotations

import json
import math
import os
from contextlib import contextmanager
from typing import Any, Callable

import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

#: entry point -> cases run in this process
COUNTS: dict[str, int] = {}
#: entry point -> crashes seen (an exception out of the node's callback)
CRASHES: dict[str, int] = {}

NAN, INF = math.nan, math.inf
SPECIAL_FLOATS = (NAN, INF, -INF, 0.0, -0.0, 1e308, -1e308, 5e-324, 1e-300, 1e12, -1e12)


def examples(default: int) -> int:
    """Cases per entry point: ``MOBI_FUZZ_EXAMPLES`` when set, else ``default``."""
    env = os.environ.get("MOBI_FUZZ_EXAMPLES", "").strip()
    return int(env) if env else int(default)


def fuzz_settings(default: int = 100) -> settings:
    """Deterministic hypothesis settings with a fixed number of cases."""
    return settings(max_examples=examples(default), derandomize=True, database=None, deadline=None,
                    suppress_health_check=list(HealthCheck), print_blob=False)


def case(entry: str) -> None:
    """Count one case run against ``entry``."""
    COUNTS[entry] = COUNTS.get(entry, 0) + 1


@contextmanager
def no_crash(entry: str):
    """Count a case of ``entry`` and record a crash (then re-raise) when the body raises."""
    case(entry)
    try:
        yield
    except Exception:
        CRASHES[entry] = CRASHES.get(entry, 0) + 1
        raise


# ---------------------------------------------------------------------------------- summary
class _Summary:
    """pytest plugin: the per-entry-point counts at the end of the run."""

    def __init__(self, path):
        self.path = path

    def pytest_terminal_summary(self, terminalreporter):
        if not COUNTS:
            return
        tr = terminalreporter
        tr.write_sep("=", "fuzz cases per entry point")
        width = max(len(k) for k in COUNTS)
        for k in sorted(COUNTS):
            tr.write_line(f"{k:<{width}}  {COUNTS[k]:>6} cases  {CRASHES.get(k, 0)} crashes")
        tr.write_line(f"{len(COUNTS)} entry points, {sum(COUNTS.values())} cases, "
                      f"{sum(CRASHES.values())} crashes; counts in {self.path}")
        try:
            self.path.write_text(json.dumps({"cases": COUNTS, "crashes": CRASHES}, indent=1, sort_keys=True))
        except OSError:
            pass


@pytest.fixture(scope="session", autouse=True)
def fuzz_summary(request, tmp_path_factory):
    """Autouse (import it into a fuzz test module): registers the summary once per session."""
    pm = request.config.pluginmanager
    if not pm.has_plugin("mobi-fuzz-summary"):
        pm.register(_Summary(tmp_path_factory.getbasetemp() / "fuzz_counts.json"), "mobi-fuzz-summary")
    yield


# ---------------------------------------------------------------------------------- strategies
def any_float() -> st.SearchStrategy:
    """Any double, with NaN, +-inf, huge, tiny and zero drawn often."""
    return st.one_of(st.sampled_from(SPECIAL_FLOATS), st.floats(allow_nan=True, allow_infinity=True))


def mostly(valid: st.SearchStrategy, bad: st.SearchStrategy, odds: int = 4) -> st.SearchStrategy:
    """``valid`` about ``odds`` times as often as ``bad``: a message whose fields are each mostly
    good, so that one bad field at a time gets past the checks before it."""
    @st.composite
    def pick(draw):
        return draw(bad) if draw(st.integers(0, 99)) < 100 // (odds + 1) else draw(valid)
    return pick()


def finite_float(lo: float = -1e3, hi: float = 1e3) -> st.SearchStrategy:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def stamps() -> st.SearchStrategy:
    """(sec, nanosec) of a builtin_interfaces/Time: zero, negative (the past before the epoch),
    far future, ordinary, and nanosec beyond a second."""
    sec = st.one_of(st.sampled_from([0, 1, -1, -(2 ** 31), 2 ** 31 - 1]), st.integers(-(2 ** 31), 2 ** 31 - 1))
    nsec = st.one_of(st.sampled_from([0, 999_999_999, 1_000_000_000, 2 ** 32 - 1]), st.integers(0, 2 ** 32 - 1))
    return st.tuples(sec, nsec)


def set_stamp(msg, stamp) -> None:
    """Set a Header's (or a builtin_interfaces/Time's) stamp to (sec, nanosec)."""
    t = getattr(msg, "stamp", msg)
    t.sec, t.nanosec = int(stamp[0]), int(stamp[1])


def frame_ids(*plausible: str) -> st.SearchStrategy:
    """Frame ids: the plausible ones, near misses, empty, odd characters, very long."""
    near = [p.upper() for p in plausible if p] + [p + " " for p in plausible if p] + ["/" + p for p in plausible if p]
    return st.one_of(st.sampled_from(list(plausible) + near + ["", "map", "odom", "world", "\u00e9\u0000x"]),
                     st.text(max_size=40), st.just("f" * 5000))


def names(*plausible: str) -> st.SearchStrategy:
    return st.one_of(st.sampled_from(list(plausible)), st.text(max_size=12))


def float_lists(max_size: int = 8) -> st.SearchStrategy:
    return st.lists(any_float(), max_size=max_size)


# ---------------------------------------------------------------------------------- nodes
@contextmanager
def in_process(factory: Callable[..., Any], params: dict | None = None):
    """A node built on a private context and never spun: the test calls its callbacks directly
    (the executor's own calls, in the executor's thread, are what the test thread makes here)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from mobi_common import testing

    ctx = Context()
    rclpy.init(context=ctx)
    overrides = [Parameter(k, value=v) for k, v in (params or {}).items()]
    node = None
    try:
        node = factory(context=ctx, parameter_overrides=overrides)
        yield node
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        testing.note_closed()


def rejected(node) -> int:
    """Total counted rejections of ``node`` (its ``diag`` :class:`~mobi_common.node_util.Diagnostics`)."""
    return sum(node.diag.counts.values())


def diag_rejections(array_msgs, node_name: str) -> dict[str, int]:
    """``rejected.<reason>`` counts of ``node_name`` in the newest /diagnostics status that has any."""
    out: dict[str, int] = {}
    for m in array_msgs:
        for s in m.status:
            if s.name.split(":")[0] != node_name:
                continue
            vals = {kv.key[len("rejected."):]: int(kv.value) for kv in s.values if kv.key.startswith("rejected.")}
            if vals:
                for k, v in vals.items():
                    out[k] = max(out.get(k, 0), v)
    return out
