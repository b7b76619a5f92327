"""mobi_bag.matching: what keeps a recorder from getting what is published now, from the graph and
the matched counts the nodes report (a fake graph; the live test is in test_live.py)."""
from __future__ import annotations

from types import SimpleNamespace as NS

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.qos import QoSProfile, ReliabilityPolicy

from mobi_bag.matching import MatchWatch

REL = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
BE = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
T = "/pan_tilt/command"


class Graph:
    def __init__(self, pubs, subs):
        self.pubs, self.subs = pubs, subs

    def get_publishers_info_by_topic(self, t):
        return self.pubs.get(t, [])

    def get_subscriptions_info_by_topic(self, t):
        return self.subs.get(t, [])


def ep(node, qos, ns="/"):
    return NS(node_name=node, node_namespace=ns, qos_profile=qos)


def report(watch, who, **values):
    st = DiagnosticStatus(name=f"{who}: inputs", hardware_id=who,
                          values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
    watch.add(DiagnosticArray(status=[st]))


def graph():
    return Graph({T: [ep("worldmodel", REL)]},
                 {T: [ep("bag_recorder_subscriptions", REL), ep("sim", REL), ep("viewer", BE)]})


def test_nothing_missing_once_both_sides_report_their_matches():
    w = MatchWatch()
    g = graph()
    assert w.missing(g, "bag_recorder", [T]) == [f"{T}: the recorder's reader is matched with None of 1 publishers"]
    report(w, "/bag_recorder", **{f"{T}.matched_publishers": 1})
    # the worldmodel's writer is reported matched with 2 of the 3 readers the graph shows: not yet
    report(w, "/worldmodel", **{f"matched.{T}": 2})
    assert w.missing(g, "bag_recorder", [T]) == [f"{T}: /worldmodel's publisher is matched with 2 of 3 subscribers"]
    report(w, "/worldmodel", **{f"matched.{T}": 3})
    assert w.missing(g, "bag_recorder", [T]) == []


def test_an_incompatible_reader_is_not_waited_for():
    """A reliable reader never matches a best-effort writer: the writer is only asked to match the
    readers DDS would give it."""
    g = Graph({T: [ep("worldmodel", BE)]},
              {T: [ep("bag_recorder_subscriptions", BE), ep("picky", REL)]})
    w = MatchWatch()
    report(w, "/bag_recorder", **{f"{T}.matched_publishers": 1})
    report(w, "/worldmodel", **{f"matched.{T}": 1})
    assert w.missing(g, "bag_recorder", [T]) == []


def test_no_recorder_subscription_and_an_unreported_writer_are_named():
    w = MatchWatch()
    g = Graph({T: [ep("worldmodel", REL, ns="/robot")]}, {T: [ep("bag_recorder_subscriptions", REL)]})
    assert w.missing(g, "bag_recorder", ["/odom"]) == ["/odom: the recorder does not subscribe"]
    report(w, "/bag_recorder", **{f"{T}.matched_publishers": 1})
    assert w.missing(g, "bag_recorder", [T]) == [f"{T}: /robot/worldmodel's publisher is matched with None of 1 subscribers"]


def test_a_report_that_is_not_a_count_is_ignored_and_later_reports_win():
    w = MatchWatch()
    report(w, "/worldmodel", **{f"matched.{T}": "many", "rate": 3})
    assert w.reports == {}
    report(w, "/worldmodel", **{f"matched.{T}": 1})
    report(w, "/worldmodel", **{f"matched.{T}": 0})
    assert w.reports == {"/worldmodel": {f"matched.{T}": 0}}
