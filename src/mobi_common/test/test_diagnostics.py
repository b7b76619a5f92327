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
