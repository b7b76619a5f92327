"""Fuzz: the ``bumpers`` node's BumperState input in-process: any pressed pattern (and wrong
lengths a Python caller could hand it), frame ids, zero / negative / far stamps. Each case: no
exception; a wrong frame, a zero stamp, a stamp before the last accepted one or a wrong length is
a counted rejection and publishes nothing."""
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mobi_common import fuzz
from mobi_common.fuzz import fuzz_summary  # noqa: F401 - the per-entry-point summary
from mobi_bumpers.bumpers_node import BumpersNode, _ns
from mobi_interfaces.msg import BumperState


@pytest.fixture(scope="module")
def node():
    with fuzz.in_process(BumpersNode) as n:
        yield n


@fuzz.fuzz_settings(200)
@given(pressed=fuzz.mostly(st.lists(st.booleans(), min_size=12, max_size=12),
                           st.one_of(st.lists(st.booleans(), max_size=20), st.just([True] * 5000))),
       frame=fuzz.mostly(st.just("base_link"), fuzz.frame_ids("base_link")), stamp=fuzz.stamps())
def test_fuzz_bumper_state(node, pressed, frame, stamp):
    m = BumperState()
    m.header.frame_id = frame
    fuzz.set_stamp(m.header, stamp)
    m.pressed = pressed          # bool[12] on the wire; in-process the message takes any length
    last, before, published = node._last_ns, fuzz.rejected(node), node.published
    with fuzz.no_crash("bumpers:sub:bumpers"):
        node._on_state(m)
    valid = (frame == "base_link" and len(pressed) == 12 and _ns(m.header.stamp) != 0
             and _ns(m.header.stamp) >= last)
    if valid:
        assert fuzz.rejected(node) == before
    else:
        assert fuzz.rejected(node) == before + 1, "garbage BumperState without a counted rejection"
        assert node.published == published and node._last_ns == last, "a rejected state was applied"
