"""Live recording and playback over DDS: a real recorder process, a probe publisher/subscriber.

Every wait is bounded and event driven (Probe.wait_for, proc.wait with timeouts).
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import pytest
import rclpy
import yaml
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image
from std_msgs.msg import String
from std_srvs.srv import Trigger

pytestmark = pytest.mark.wall_clock   # rates at rate 1.0 and prompt stops in wall time

from mobi_bag.mcap_io import scan_mcap
from mobi_bag.storage import BagWriter, open_bag
from mobi_bag.testing import PlayerHarness, same_cdr, start_recorder, stop_recorder
from mobi_common.node_util import LATCHED_QOS, SENSOR_PUB_QOS, SENSOR_QOS
from mobi_common.testing import Probe

T0 = 1_700_000_000_000_000_000
DT = 10_000_000
RELIABLE_10 = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
DEEP = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


def raw_collector(probe: Probe, cls, topic: str, qos=DEEP) -> list:
    got: list = []
    probe.node.create_subscription(cls, topic, lambda data, info: got.append((time.monotonic(), data)),
                                   qos, raw=True)
    return got


@pytest.fixture
def small_bag(tmp_path, msgs) -> Path:
    d = tmp_path / "small"
    with BagWriter(d, chunk_size=8_000) as w:
        from mobi_bag.ros_qos import to_bag_qos
        from mobi_common.node_util import LATCHED_QOS, SENSOR_QOS
        hs = {}
        for topic, typ, t, _m, data in msgs:
            if topic not in hs:
                qos = SENSOR_QOS if "image" in topic else (LATCHED_QOS if topic == "/odom" else RELIABLE_10)
                hs[topic] = w.add_topic(topic, typ, [to_bag_qos(qos)])
            w.write(hs[topic], t, data)
    return d


# ---------------------------------------------------------------------------------------------


def test_live_recording_keeps_every_message(tmp_path, probe, ns):
    """Camera frames (640x480 mono8, 30 Hz: the sim sends 1 Hz) and a small message at 400 Hz:
    the bag holds every one (counted by the publisher and in the bag), with its content, in order."""
    n_img, n_small = 90, 600
    bag_dir = tmp_path / "live"
    rec = start_recorder(bag_dir, "-e", f"^{ns}/live/", "--chunk-interval", "0.2")
    try:
        node = probe.node
        img_pub = node.create_publisher(Image, f"{ns}/live/camera/image_raw", SENSOR_PUB_QOS)
        # keep-last 10 (the sim's SENSOR_PUB_QOS) for the frames; the small stream bursts 4 per tick,
        # so it gets a deeper writer history: a loaded machine must not make the *publisher* drop
        small_pub = node.create_publisher(String, f"{ns}/live/small", DEEP)
        probe.wait_for(lambda: img_pub.get_subscription_count() >= 1 and small_pub.get_subscription_count() >= 1,
                       30.0, "recorder to subscribe to the late topics")
        base = bytes(range(256)) * (640 * 480 // 256)
        sent = {"img": [], "small": []}
        lock = threading.Lock()

        def publish_image():
            with lock:
                i = len(sent["img"])
                if i >= n_img:
                    return
                m = Image(height=480, width=640, encoding="mono8", step=640)
                m.header.frame_id = f"frame_{i}"
                m.data = i.to_bytes(4, "little") + base[4:]
                img_pub.publish(m)
                sent["img"].append((m.header.frame_id, zlib.crc32(m.data.tobytes())))

        def publish_small():
            with lock:
                for _ in range(4):
                    i = len(sent["small"])
                    if i >= n_small:
                        return
                    m = String(data=f"small {i}")
                    small_pub.publish(m)
                    sent["small"].append(m.data)

        t1 = node.create_timer(1 / 30, publish_image)
        t2 = node.create_timer(1 / 100, publish_small)
        probe.wait_for(lambda: len(sent["img"]) >= n_img and len(sent["small"]) >= n_small, 60.0,
                       "all messages published")
        t1.cancel()
        t2.cancel()
        assert img_pub.wait_for_all_acked(rclpy.duration.Duration(seconds=20))
        assert small_pub.wait_for_all_acked(rclpy.duration.Duration(seconds=20))
    finally:
        out, err = stop_recorder(rec)
    assert rec.returncode == 0, err[-3000:]
    assert "Traceback" not in err
    bag = open_bag(bag_dir)
    assert not bag.problems
    assert bag.topics[f"{ns}/live/camera/image_raw"].count == n_img, out
    assert bag.topics[f"{ns}/live/small"].count == n_small, out
    # (re-serializing is not byte-stable: CDR alignment padding is not zeroed, so compare content)
    imgs = [d for t, _, d in bag.messages([f"{ns}/live/camera/image_raw"])]
    decoded = [deserialize_message(d, Image) for d in imgs]
    assert [(m.header.frame_id, zlib.crc32(m.data.tobytes())) for m in decoded] == sent["img"]
    assert [deserialize_message(d, String).data for t, _, d in bag.messages([f"{ns}/live/small"])] == sent["small"]
    meta = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    summary = json.loads(meta["custom_data"]["mobi_bag.record_summary"])
    cam = summary[f"{ns}/live/camera/image_raw"]
    assert {k: cam[k] for k in ("messages", "bytes", "lost", "lost_events", "sequence_gaps")} == \
        {"messages": n_img, "bytes": sum(len(d) for d in imgs), "lost": 0, "lost_events": 0, "sequence_gaps": 0}
    assert (cam["first_seq"], cam["last_seq"]) == (1, n_img)
    assert summary[f"{ns}/live/small"]["messages"] == n_small and summary[f"{ns}/live/small"]["lost"] == 0
    assert f"{ns}/live/camera/image_raw" in out and "0 lost" in out
    # the recorded QoS is the publisher's, and the type hash is the graph's
    tm = {t["topic_metadata"]["name"]: t["topic_metadata"] for t in meta["topics_with_message_count"]}
    assert tm[f"{ns}/live/camera/image_raw"]["offered_qos_profiles"][0]["reliability"] == "reliable"
    info = probe.node.get_publishers_info_by_topic(f"{ns}/live/small")
    assert tm[f"{ns}/live/small"]["type_description_hash"] == str(info[0].topic_type_hash)


def test_recorder_matches_publisher_qos_and_counts_losses(tmp_path, probe, ns):
    """A latched (transient local) topic published before the recorder starts is still recorded;
    a best-effort burst into a depth-1 subscription loses messages and the summary counts exactly
    how many (publication sequence gaps): received + lost = published."""
    n = 3000
    latched = probe.node.create_publisher(String, f"{ns}/qos/latched", LATCHED_QOS)
    latched.publish(String(data="state"))
    burst = probe.node.create_publisher(String, f"{ns}/qos/burst", SENSOR_QOS)
    bag_dir = tmp_path / "qos"
    rec = start_recorder(bag_dir, "-e", f"^{ns}/qos/", "--queue-depth", "1")
    try:
        probe.wait_for(lambda: burst.get_subscription_count() >= 1 and latched.get_subscription_count() >= 1,
                       30.0, "recorder subscribed")
        for i in range(n):
            burst.publish(String(data=str(i)))
        # the newest sample survives a keep-last history, unless the middleware drops it (best
        # effort on a loaded machine): end with markers, one at a time, until one is recorded
        done = bag_dir / "qos_0.mcap"
        for k in range(20):
            burst.publish(String(data=f"end-{k}."))
            n += 1
            try:
                probe.wait_for(lambda: _has_payload(done, f"end-{k}.".encode()), 5.0, "the end marker recorded")
                break
            except TimeoutError:
                continue
        else:
            raise AssertionError("no end marker reached the bag")
    finally:
        out, err = stop_recorder(rec)
    assert rec.returncode == 0, err[-2000:]
    bag = open_bag(bag_dir)
    meta = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    summary = json.loads(meta["custom_data"]["mobi_bag.record_summary"])
    tm = {t["topic_metadata"]["name"]: t["topic_metadata"] for t in meta["topics_with_message_count"]}
    assert tm[f"{ns}/qos/latched"]["offered_qos_profiles"][0]["durability"] == "transient_local"
    assert summary[f"{ns}/qos/latched"]["messages"] == 1 and bag.topics[f"{ns}/qos/latched"].count == 1
    assert tm[f"{ns}/qos/burst"]["offered_qos_profiles"][0]["reliability"] == "best_effort"
    b = summary[f"{ns}/qos/burst"]
    assert b["reliability"] == "best_effort"
    assert b["messages"] == bag.topics[f"{ns}/qos/burst"].count
    assert b["last_seq"] == n
    assert b["messages"] + b["sequence_gaps"] + (b["first_seq"] - 1) == n
    assert b["lost"] >= b["sequence_gaps"] > 0


@pytest.mark.parametrize("sim_time", [False, True], ids=["wall", "sim time standing still"])
def test_the_recorder_is_matched_both_ways_before_the_first_message(tmp_path, probe, ns, sim_time):
    """watch_recording: before the recorder runs it names the topic as not subscribed; once it is
    empty the recorder's reader and the probe's writer have matched (each reported on /diagnostics
    by its own process, the writer's count equal to the publisher's own), and the first message
    published then is in the bag.

    On sim time with no /clock (a lockstep run held at t = 0 until the bag records: `mobi loop`)
    the recorder reports all the same: its /diagnostics go out on wall time. On sim time they
    never went out, and `mobi loop` waited out its 60 s for the recorder in every run."""
    from mobi_bag.matching import WRITER_KEY, watch_recording
    from mobi_common.node_util import Diagnostics

    topic = f"{ns}/match/first"
    pub = probe.in_spin(lambda: probe.node.create_publisher(String, topic, RELIABLE_10))
    probe.in_spin(lambda: Diagnostics(probe.node, "matching test", period=0.2))
    missing = watch_recording(probe, "bag_recorder", [topic])
    assert missing() == [f"{topic}: the recorder does not subscribe"]
    bag_dir = tmp_path / "match"
    rec = start_recorder(bag_dir, "-e", f"^{ns}/match/", "--chunk-interval", "0.2",
                         *(["--use-sim-time"] if sim_time else []))
    try:
        probe.wait_for(lambda: not missing(), 30.0, "the recorder matched both ways")
        fq = probe.node.get_fully_qualified_name()
        got = missing.watch.reports[fq][WRITER_KEY + topic]
        assert got >= 1 and got <= pub.get_subscription_count()
        pub.publish(String(data="the first one"))
        if sim_time:        # it waits for a stamp (/clock), and is written at the latest when the bag closes
            assert pub.wait_for_all_acked(rclpy.duration.Duration(seconds=10))
        else:
            probe.wait_for(lambda: _has_payload(bag_dir / "match_0.mcap", b"the first one"), 30.0,
                           "the message recorded")
    finally:
        out, err = stop_recorder(rec)
    assert rec.returncode == 0, err[-2000:]
    assert open_bag(bag_dir).topics[topic].count == 1


def _has_payload(mcap: Path, needle: bytes) -> bool:
    if not mcap.exists():
        return False
    from mobi_bag.mcap_io import read_chunk_messages
    return any(needle in d for c in scan_mcap(mcap).chunks for _, _, _, d in read_chunk_messages(c))


def test_sigkilled_recorder_leaves_a_readable_bag(tmp_path, probe, ns):
    n = 300
    bag_dir = tmp_path / "killed"
    rec = start_recorder(bag_dir, f"{ns}/kill/small", "--chunk-interval", "0.2")
    try:
        pub = probe.node.create_publisher(String, f"{ns}/kill/small", RELIABLE_10)
        probe.wait_for(lambda: pub.get_subscription_count() >= 1, 30.0, "recorder subscribed")
        sent = [f"m{i}" for i in range(n)]
        for i in range(n):
            pub.publish(String(data=f"m{i}"))
        assert pub.wait_for_all_acked(rclpy.duration.Duration(seconds=10))
        mcap = bag_dir / "killed_0.mcap"

        def flushed():
            if not mcap.exists():
                return False
            s = scan_mcap(mcap)
            return sum(sum(c.counts.values()) for c in s.chunks) >= n

        probe.wait_for(flushed, 15.0, "recorder to write its chunks")
    finally:
        rec.kill()                       # SIGKILL: no chance to close the bag
        rec.communicate(timeout=10)
    assert rec.returncode == -signal.SIGKILL
    assert not (bag_dir / "metadata.yaml").exists()
    bag = open_bag(bag_dir)
    assert bag.message_count == n
    recorded = [d for _, _, d in bag.messages()]
    assert [deserialize_message(d, String).data for d in recorded] == sent
    assert [p.kind for p in bag.problems] == ["truncated"]
    assert "without the MCAP footer" in str(bag.problems[0]) and str(mcap) in str(bag.problems[0])
    r = subprocess.run([sys.executable, "-m", "mobi_bag.info", str(bag_dir)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 1 and "Traceback" not in r.stdout + r.stderr
    assert "readable part ends at offset" in r.stdout and f"{ns}/kill/small" in r.stdout
    # play reads it too
    got = raw_collector(probe, String, f"{ns}/replayed")
    pl = PlayerHarness(bag=str(bag_dir), rate=10.0, remap=[f"{ns}/kill/small:={ns}/replayed"])
    try:
        assert pl.start(probe, [f"{ns}/kill/small"]).join(30.0) == n
        probe.wait_for(lambda: len(got) >= n, 10.0, "replayed messages")
    finally:
        pl.close()
    assert same_cdr([d for _, d in got], recorded)       # replayed bytes are the recorded bytes
    # repair: a complete copy that tools needing metadata.yaml and the MCAP index read
    r = subprocess.run([sys.executable, "-m", "mobi_bag.cli", "repair", str(bag_dir)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"wrote {n} messages" in r.stdout
    from rosbags.highlevel import AnyReader
    with AnyReader([tmp_path / "killed_repaired"]) as reader:
        back = [(c.topic, bytes(raw)) for c, _t, raw in reader.messages()]
        assert reader.connections[0].ext.offered_qos_profiles[0].reliability.name == "RELIABLE"
    assert back == [(f"{ns}/kill/small", d) for d in recorded]


def test_play_republishes_bytes_with_recorded_qos(small_bag, msgs, probe, ns):
    topics = ["/stereo/left/image_raw", "/chatter", "/sonar/scan"]
    from mobi_interfaces.msg import SonarScan
    got = {t: raw_collector(probe, c, ns + t, QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT
                                                          if "image" in t else ReliabilityPolicy.RELIABLE))
           for t, c in zip(topics, (Image, String, SonarScan))}
    pl = PlayerHarness(bag=str(small_bag), rate=2.0, topics=topics + ["/odom"],
                       remap=[f"{t}:={ns}{t}" for t in topics + ["/odom"]])
    try:
        qos = {t: p.qos_profile for t, p in pl.node.pubs.items()}
        assert qos["/stereo/left/image_raw"].reliability == ReliabilityPolicy.BEST_EFFORT
        assert qos["/chatter"].reliability == ReliabilityPolicy.RELIABLE
        assert qos["/odom"].durability == DurabilityPolicy.TRANSIENT_LOCAL
        assert pl.node.pubs["/chatter"].topic_name == f"{ns}/chatter"
        sent = []                                  # the player's own publish times (monotonic)
        chatter_pub = pl.node.pubs["/chatter"]

        class Timed:                               # the same publisher, with each call timed
            def __getattr__(self, name):
                return getattr(chatter_pub, name)

            def publish(self, data):
                sent.append(time.monotonic())
                chatter_pub.publish(data)
        pl.node.pubs["/chatter"] = Timed()
        assert pl.start(probe, topics).join(30.0) == len(msgs)
        probe.wait_for(lambda: all(len(got[t]) >= 15 for t in topics if "image" not in t), 10.0, "playback")
        for t in topics[1:]:
            assert same_cdr([d for _, d in got[t]], [m[4] for m in msgs if m[0] == t])
        # best effort: a frame may be dropped under load; those that arrive are exact and in order
        imgs = [m[4] for m in msgs if m[0] == topics[0]]
        rx = [d for _, d in got[topics[0]]]
        it = iter(imgs)
        assert rx and all(any(same_cdr([d], [x]) for x in it) for d in rx)
        # timing: 0.56 s of bag (first to last chatter) at 2x -> about 0.28 s. The player never
        # publishes a message before it is due on its own playback clock (its send times); a
        # loaded machine can publish the first one late, which shortens the first-to-last span
        # (0.2744 s once under two busy loops), so the span is not the test. Arrival times only
        # bound it from above, since the first message can also be delivered late.
        chat = [m[2] for m in msgs if m[0] == "/chatter"]
        bag_span = (chat[-1] - chat[0]) / 1e9
        assert len(sent) == len(chat)
        due = [pl.node.pb.due(t) for t in chat]                       # monotonic ns
        assert all(w * 1e9 >= d - 1e3 for w, d in zip(sent, due))    # never early (1 us of float slack)
        assert (due[-1] - due[0]) / 1e9 == pytest.approx(bag_span / 2, abs=1e-6)
        assert got["/chatter"][-1][0] - got["/chatter"][0][0] <= bag_span / 2 + 0.5
        # transient local: a subscriber that comes after the end still gets the last odometry
        late = raw_collector(probe, Odometry, f"{ns}/odom",
                             QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                        durability=DurabilityPolicy.TRANSIENT_LOCAL))
        probe.wait_for(lambda: late, 10.0, "latched odometry")
        assert same_cdr([late[-1][1]], [[m[4] for m in msgs if m[0] == "/odom"][-1]])
    finally:
        pl.close()


def test_play_window_remap_and_clock(small_bag, msgs, probe, ns):
    got = raw_collector(probe, String, f"{ns}/echo")
    clock = []
    probe.node.create_subscription(Clock, f"{ns}/clock",
                                   lambda m: clock.append(m.clock.sec * 10**9 + m.clock.nanosec), DEEP)
    pl = PlayerHarness(bag=str(small_bag), rate=1.0, start_offset=0.1, duration=0.2, topics=["chatter"],
                       remap=[f"chatter:={ns}/echo"], clock=200.0,
                       ros_args=["--ros-args", "-r", f"/clock:={ns}/clock"])
    try:
        expected = [m[4] for m in msgs if m[0] == "/chatter" and T0 + 10 * DT <= m[2] < T0 + 30 * DT]
        assert len(expected) == 5
        probe.wait_for(lambda: pl.node.clock_pub.get_subscription_count() >= 1, 20.0, "clock matched")
        assert pl.start(probe, ["/chatter"]).join(30.0) == 5
        probe.wait_for(lambda: len(got) >= 5 and clock and clock[-1] == T0 + 29 * DT, 10.0, "window + clock")
    finally:
        pl.close()
    assert same_cdr([d for _, d in got], expected)
    assert all(T0 + 10 * DT <= c <= T0 + 29 * DT for c in clock)
    assert clock == sorted(clock) and len(clock) >= 10


def test_start_paused_and_step(small_bag, msgs, probe, ns):
    got = raw_collector(probe, String, f"{ns}/chatter")
    pl = PlayerHarness(bag=str(small_bag), start_paused=True, topics=["/chatter"], rate=1.0,
                       remap=[f"/chatter:={ns}/chatter"], ros_args=["--ros-args", "-r", f"__ns:={ns}"])
    try:
        pl.start(probe, ["/chatter"])
        client = probe.node.create_client(Trigger, f"{ns}/bag/step")
        probe.wait_for(client.service_is_ready, 20.0, "bag/step service")
        chat = [m for m in msgs if m[0] == "/chatter"]
        for k in range(3):
            res = probe.wait_for_future(client.call_async(Trigger.Request()), 10.0, "step")
            assert res.success and res.message.startswith("/chatter at ")
            assert abs(float(res.message.split(" at ")[1]) - chat[k][2] / 1e9) < 1e-6
            probe.wait_for(lambda: len(got) >= k + 1, 10.0, "stepped message")
        assert len(got) == 3                       # paused: nothing but the steps
        resume = probe.node.create_client(Trigger, f"{ns}/bag/resume")
        probe.wait_for(resume.service_is_ready, 20.0, "bag/resume service")
        assert probe.wait_for_future(resume.call_async(Trigger.Request()), 10.0, "resume").success
        assert pl.join(30.0) == 15
        probe.wait_for(lambda: len(got) >= 15, 10.0, "the rest")
    finally:
        pl.close()
    assert same_cdr([d for _, d in got], [m[4] for m in chat])


def test_play_cli_subprocess(small_bag, msgs, probe, ns):
    got = raw_collector(probe, String, f"{ns}/cli_echo")
    r = subprocess.run([sys.executable, "-m", "mobi_bag.play", str(small_bag), "--rate", "4",
                        "--topics", "/chatter", "--remap", f"/chatter:={ns}/cli_echo", "--no-keyboard",
                        "--delay", "1.5"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "played 15 messages" in r.stdout
    probe.wait_for(lambda: len(got) >= 15, 10.0, "cli playback")
    assert same_cdr([d for _, d in got], [m[4] for m in msgs if m[0] == "/chatter"])


def test_loop_starts_over(small_bag, msgs, probe, ns):
    got = raw_collector(probe, String, f"{ns}/loop")
    pl = PlayerHarness(bag=str(small_bag), rate=4.0, loop=True, duration=0.1, topics=["/chatter"],
                       remap=[f"/chatter:={ns}/loop"])
    try:
        pl.start(probe, ["/chatter"])
        probe.wait_for(lambda: len(got) >= 9, 20.0, "three rounds")
    finally:
        pl.close()
    first_round = [m[4] for m in msgs if m[0] == "/chatter" and m[2] < T0 + 10 * DT]
    assert len(first_round) == 3
    assert same_cdr([d for _, d in got[:9]], first_round * 3)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_record_stops_promptly_while_publishers_keep_publishing(tmp_path, probe, ns, sig):
    """As `ros2 bag record` users do with a running robot: Ctrl-C (or SIGTERM) ends the recording
    within a couple of seconds, with the bag finished, though live publishers never fall quiet."""
    bag_dir = tmp_path / f"live_{sig.name}"
    rec = start_recorder(bag_dir, f"{ns}/live/a", f"{ns}/live/b")
    try:
        pubs = [probe.node.create_publisher(String, f"{ns}/live/{x}", RELIABLE_10) for x in "ab"]
        count = {"n": 0}

        def burst():                              # ~2000 messages/s on two topics, until the end
            for p in pubs:
                p.publish(String(data=f"m{count['n']}"))
            count["n"] += 1
        probe.node.create_timer(0.001, burst)
        probe.wait_for(lambda: all(p.get_subscription_count() >= 1 for p in pubs), 30.0, "recorder subscribed")
        n0 = count["n"]
        probe.wait_for(lambda: count["n"] > n0 + 300, 30.0, "publishing")
        t = time.monotonic()
        out, err = stop_recorder(rec, sig, timeout=15.0)
        took = time.monotonic() - t
    finally:
        if rec.poll() is None:
            rec.kill()
            rec.communicate(timeout=10)
    print(f"{sig.name}: recorder stopped in {took:.2f} s with the publishers running")
    assert rec.returncode == 0, err[-2000:]
    # "promptly": a recorder that drains forever would hit stop_recorder's 15 s; on a loaded
    # 2-core machine beside two busy loops a clean stop has taken 3.1 s; the figure is printed above
    assert took < 8.0
    assert (bag_dir / "metadata.yaml").exists()           # finished, not truncated
    bag = open_bag(bag_dir)
    assert not bag.problems and bag.message_count > 300
