"""Recorder and player logic without ROS: selection, QoS adaptation, losses, timing, settings."""
from __future__ import annotations

import pytest

from mobi_bag.player import NS, PlaybackClock, PlayerSettings, parse_remaps, play_window
from mobi_bag.recorder import (BEST_EFFORT, RELIABLE, TRANSIENT_LOCAL, VOLATILE, RecorderSettings,
                               SimTimeline, TopicFilter, TopicStats, adapt_qos, format_summary)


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


def _package_config(name: str) -> dict:
    from pathlib import Path

    import yaml
    path = Path(__file__).resolve().parent.parent / "config" / f"{name}.yaml"
    return yaml.safe_load(path.read_text())[name]["ros__parameters"]


@pytest.mark.parametrize("name, cls", [("bag_recorder", RecorderSettings), ("bag_player", PlayerSettings)])
def test_config_yaml_equals_settings_defaults(name, cls):
    import dataclasses
    cfg = _package_config(name)
    fields = {f.name: f.default for f in dataclasses.fields(cls)}
    assert set(cfg) == set(fields)
    for k, v in cfg.items():
        d = fields[k]
        if isinstance(d, tuple):
            assert [x for x in v if x] == list(d), k
        else:
            assert v == d, k


def test_cli_defaults_equal_settings_defaults():
    """Options not given on the command line are not passed as parameters (a params file rules)."""
    from mobi_bag import cli
    parser = cli._parser()
    rec = parser.parse_args(["record", "-o", "out"])
    values = {"output": rec.output, "chunk_size": rec.chunk_size, "chunk_interval": rec.chunk_interval,
              "discovery_period": rec.discovery_period, "queue_depth": rec.queue_depth,
              "compression": rec.compression, "max_bag_size": rec.max_bag_size,
              "max_bag_duration": rec.max_bag_duration, "topics": rec.topics, "regex": rec.regex}
    assert cli._changed(values, RecorderSettings) == {"output": "out"}
    pl = parser.parse_args(["play", "b"])
    values = {"bag": pl.bag, "rate": pl.rate, "queue_depth": pl.queue_depth, "clock": pl.clock,
              "wait_for_matched": pl.wait_for_matched, "delay": pl.delay, "topics": pl.topics,
              "remap": pl.remap, "start_offset": pl.start_offset, "duration": pl.duration}
    assert cli._changed(values, PlayerSettings) == {"bag": "b"}
    assert parser.parse_args(["play", "b", "--clock"]).clock == 100.0


def test_sim_timeline_gives_last_clock_before_reception():
    tl = SimTimeline(keep=3)
    assert tl.at(100) is None
    tl.add(100, 5_000)
    tl.add(200, 5_010)
    tl.add(150, 5_005)          # taken late from another thread: inserted in receive order
    assert tl.at(99) is None
    assert tl.at(100) == 5_000 and tl.at(149) == 5_000 and tl.at(150) == 5_005 and tl.at(10**9) == 5_010
    for k in range(10):
        tl.add(300 + k, 6_000 + k)
    assert len(tl) <= 6 and tl.at(309) == 6_009 and tl.first() > 5_010   # old entries dropped
