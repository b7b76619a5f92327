"""Recorder and player logic without ROS: selection, QoS adaptation, losses, timing, settings."""
from __future__ import annotations

import pytest

from mobi_bag.player import NS, PlaybackClock, PlayerSettings, parse_remaps, play_window
from mobi_bag.recorder import (BEST_EFFORT, RELIABLE, TRANSIENT_LOCAL, VOLATILE, RecorderSettings,
                               TopicFilter, TopicStats, adapt_qos, format_summary)


def test_topic_filter_rules():
    every = TopicFilter()
    assert every.matches("/odom") and not every.matches("/_hidden/x") and not every.matches("/a/_b")
    assert TopicFilter(include_hidden=True).matches("/_hidden/x")
    listed = TopicFilter(["/odom", "/_secret"])
    assert listed.matches("/odom") and listed.matches("/_secret") and not listed.matches("/cmd_vel")
    rx = TopicFilter(regex=r"^/stereo/.*image", exclude=r"right")
    assert rx.matches("/stereo/left/image_raw") and not rx.matches("/stereo/right/image_raw")
    assert not rx.matches("/odom")
    both = TopicFilter(["/odom"], regex="^/sonar")
    assert both.matches("/odom") and both.matches("/sonar/range") and not both.matches("/bumpers")
    ex = TopicFilter(all_topics=True, exclude="image")
    assert ex.matches("/odom") and not ex.matches("/stereo/left/image_raw")
    assert not TopicFilter(["/odom"], exclude="od").matches("/odom")


@pytest.mark.parametrize("offered, expected", [
    ([], (RELIABLE, VOLATILE)),
    ([(RELIABLE, VOLATILE)], (RELIABLE, VOLATILE)),
    ([(RELIABLE, TRANSIENT_LOCAL)], (RELIABLE, TRANSIENT_LOCAL)),
    ([(RELIABLE, TRANSIENT_LOCAL), (RELIABLE, VOLATILE)], (RELIABLE, VOLATILE)),
    ([(RELIABLE, VOLATILE), (BEST_EFFORT, VOLATILE)], (BEST_EFFORT, VOLATILE)),
    ([(BEST_EFFORT, TRANSIENT_LOCAL)], (BEST_EFFORT, TRANSIENT_LOCAL)),
])
def test_adapt_qos_matches_every_publisher(offered, expected):
    assert adapt_qos(offered) == expected


def test_sequence_gaps_count_missing_messages():
    st = TopicStats("/x", "t")
    for seq in (1, 2, 3, 7, 8, 10):
        st.received(100, seq)
    assert st.messages == 6 and st.bytes == 600
    assert st.seq_gaps == 3 + 1
    st.lost_events = 2
    assert st.lost == 4            # the larger of the two views of the same losses
    multi = TopicStats("/y", "t")
    multi.set_publishers(2)
    for seq in (1, 1, 2, 5, 2):
        multi.received(1, seq)
    assert multi.seq_gaps == 0     # interleaved sequences are not separable


def test_summary_lists_every_topic():
    a, b = TopicStats("/a", "std_msgs/msg/String"), TopicStats("/b", "sensor_msgs/msg/Image", BEST_EFFORT)
    a.received(10, 1)
    b.received(2048, 1)
    b.received(2048, 3)
    text = format_summary([b, a], 2.0, "bagdir")
    lines = text.splitlines()
    assert "bagdir" in lines[0]
    row_b = next(line for line in lines if line.startswith("/b "))
    assert "best_effort" in row_b and " 2 " in row_b and "4.0 KiB" in row_b and row_b.rstrip().endswith("1")
    assert lines[-1].startswith("total: 3 messages")


@pytest.mark.parametrize("bad", [dict(compression="lz4"), dict(stamp="header"), dict(chunk_interval=0),
                                 dict(max_bag_size=-1), dict(regex="("), dict(queue_depth=-1),
                                 dict(drain_batch=0)])
def test_recorder_settings_reject_bad_values(bad):
    with pytest.raises(ValueError):
        RecorderSettings(**bad)


def test_recorder_settings_drop_blank_topics():
    assert RecorderSettings(topics=("", "/odom")).topics == ("/odom",)


@pytest.mark.parametrize("bad", [dict(bag=""), dict(bag="b", rate=0), dict(bag="b", rate=-1),
                                 dict(bag="b", start_offset=-1), dict(bag="b", remap=("a=b",)),
                                 dict(bag="b", remap=(":=b",)), dict(bag="b", clock=-5)])
def test_player_settings_reject_bad_values(bad):
    with pytest.raises(ValueError):
        PlayerSettings(**bad)


def test_remaps_are_fully_qualified():
    assert parse_remaps(["odom:=/replay/odom", "/a:=b"]) == {"/odom": "/replay/odom", "/a": "/b"}


def test_play_window():
    assert play_window(10 * NS, 20 * NS, 0.0, 0.0) == (10 * NS, 20 * NS + 1)
    assert play_window(10 * NS, 20 * NS, 2.5, 3.0) == (12_500_000_000, 15_500_000_000)
    assert play_window(10 * NS, 20 * NS, 2.0, 100.0) == (12 * NS, 20 * NS + 1)


def test_playback_clock_rate_pause_step():
    c = PlaybackClock(rate=2.0)
    c.start(bag_t=100 * NS, wall_t=5 * NS)
    assert c.due(101 * NS) == 5 * NS + NS / 2            # 1 s of bag time = 0.5 s of wall time at 2x
    assert c.bag_time(6 * NS) == 102 * NS
    c.pause(6 * NS)
    assert c.bag_time(60 * NS) == 102 * NS and c.due(103 * NS) == float("inf")
    c.resume(10 * NS)                                      # 4 s paused: timing continues from 102 s
    assert c.due(103 * NS) == 10 * NS + NS / 2
    c.pause(10 * NS)
    c.jump(110 * NS, 11 * NS)                              # a step to a message at 110 s
    assert c.paused and c.bag_time(12 * NS) == 110 * NS
    c.resume(12 * NS)
    assert c.bag_time(13 * NS) == 112 * NS
    with pytest.raises(ValueError):
        PlaybackClock(0.0)
