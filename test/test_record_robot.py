"""Recording the robot profile at full sensor rates (camera frames included, simulator as fast as
it goes) keeps every message the simulator published while the recorder listened: for each
topic the recorder's count equals the span of the publisher's own sequence numbers (the DDS
writer counts what it published; the recorder counts what it received) and no loss was seen."""
import json

import pytest
import yaml
from rosgraph_msgs.msg import Clock

from mobi_bag.testing import recorder_message_counts
from mobi_common.node_util import SENSOR_QOS

pytestmark = pytest.mark.integration

SIM_TOPICS = {"/wheels/state", "/sim/ground_truth", "/bumpers", "/sonar/range",
              "/stereo/left/image_raw", "/stereo/right/image_raw",
              "/stereo/left/camera_info", "/stereo/right/camera_info", "/pan_tilt/state"}


def test_recording_robot_profile_keeps_every_message(launched):
    stack = launched("robot", record=True, rate=0.0, sets=["sim.cameras.rate=5.0"])
    probe = stack.probe
    for topic in sorted(SIM_TOPICS):     # the recorder listens to every sim topic before the window
        probe.wait_for(lambda t=topic: any(i.node_name.startswith("bag_recorder")
                                           for i in probe.node.get_subscriptions_info_by_topic(t)),
                       60.0, f"the recorder subscribed to {topic}")
    # DDS matching is per writer-reader pair and can lag the graph under load (a fresh-clone run
    # once recorded no camera_info at all in the window): start the window only when the
    # recorder's own /diagnostics count messages on every sim topic
    heard = recorder_message_counts(probe.node)
    probe.wait_for(lambda: all(heard.get(t, 0) > 0 for t in SIM_TOPICS), 60.0,
                   "the recorder counting messages on every sim topic")
    probe.subscribe("/clock", Clock, qos=SENSOR_QOS, keep=1)
    t0 = probe.wait_for_messages("/clock", 1, 30.0)[-1].clock.sec
    probe.wait_for(lambda: probe.last("/clock").clock.sec >= t0 + 4, 120.0, "4 s of sim time")
    assert stack.stop() == 0
    meta = yaml.safe_load((stack.run_dir / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    stats = json.loads(meta["custom_data"]["mobi_bag.record_summary"])
    assert SIM_TOPICS <= set(stats), sorted(stats)
    for topic in sorted(SIM_TOPICS):
        s = stats[topic]
        assert s["reliability"] == "reliable", topic
        assert s["messages"] > 0 and s["first_seq"] is not None, (topic, s)
        published = s["last_seq"] - s["first_seq"] + 1      # the sim's writer sequence numbers
        assert s["messages"] == published == counts[topic], (topic, s)
        assert s["sequence_gaps"] == 0 and s["lost"] == 0, (topic, s)
    # full rates: 4 s of sim time at >= 5 Hz image pairs, ~120 sonar firings/s, 50 Hz wheels
    assert counts["/stereo/left/image_raw"] >= 15 and counts["/stereo/right/image_raw"] >= 15
    assert counts["/sonar/range"] >= 300 and counts["/wheels/state"] >= 150
