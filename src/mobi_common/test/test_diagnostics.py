"""Diagnostics: counted rejections, values, and the matched counts of the node's publishers."""
from __future__ import annotations

import os

from std_msgs.msg import String

from mobi_common.node_util import RELIABLE_QOS, Diagnostics
from mobi_common.testing import Probe


def _values(st) -> dict:
    return {kv.key: kv.value for kv in st.values}


def test_rejections_are_counted_and_the_status_warns():
    with Probe("diag_reject") as p:
        d = p.in_spin(lambda: Diagnostics(p.node, "inputs"))
        d.reject("bad_range", "range -1 m")
        d.reject("bad_range", "range nan", count=2)
        st = d.status()
        v = _values(st)
        assert v["rejected.bad_range"] == "3" and v["last_rejected.bad_range"] == "range nan"
        assert st.level == bytes([1]) and st.message == "3 inputs rejected"


def test_the_first_diagnostics_of_a_node_reports_its_publishers_matched_readers():
    topic = f"/diagtest{os.getpid()}/out"
    with Probe("diag_writer") as w, Probe("diag_reader") as r:
        first = w.in_spin(lambda: Diagnostics(w.node, "inputs"))
        second = w.in_spin(lambda: Diagnostics(w.node, "health"))
        pub = w.in_spin(lambda: w.node.create_publisher(String, topic, RELIABLE_QOS))
        v = _values(first.status())
        assert v[f"matched.{topic}"] == "0"
        assert not any(k.startswith("matched./diagnostics") or k.startswith("matched./rosout") for k in v)
        assert not any(k.startswith("matched.") for k in _values(second.status()))
        r.in_spin(lambda: r.node.create_subscription(String, topic, lambda m: None, RELIABLE_QOS))
        w.wait_for(lambda: pub.get_subscription_count() == 1, 30.0, "the reader matched")
        assert _values(first.status())[f"matched.{topic}"] == "1"


def test_reports_go_out_while_sim_time_stands_still():
    """A node on sim time with no /clock (a lockstep run held at t = 0) still reports, on the
    steady fallback, about once per period of wall time; a node whose clock runs reports on it
    alone, not twice per period."""
    from diagnostic_msgs.msg import DiagnosticArray
    import time

    with Probe("diag_simtime", use_sim_time=True) as s, Probe("diag_wall") as w, Probe("diag_listener") as r:
        s.in_spin(lambda: Diagnostics(s.node, "standing", period=0.2))
        w.in_spin(lambda: Diagnostics(w.node, "running", period=0.2))
        got = []
        r.in_spin(lambda: r.node.create_subscription(DiagnosticArray, "/diagnostics", got.append, RELIABLE_QOS))

        def names():
            return [st.name for m in got for st in m.status]
        r.wait_for(lambda: names().count("diag_simtime: standing") >= 3, 30.0, "reports on sim time standing still")
        assert all(m.header.stamp.sec == 0 and m.header.stamp.nanosec == 0
                   for m in got if m.status[0].name == "diag_simtime: standing")
        n0, t0 = names().count("diag_wall: running"), time.monotonic()
        r.wait_for(lambda: time.monotonic() - t0 >= 2.0, 10.0, "2 s of reports")
        n = names().count("diag_wall: running") - n0
        assert 4 <= n <= 14, n             # 10 expected at 5 Hz; twice per period would be 20
