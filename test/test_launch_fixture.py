"""The ``launched`` fixture itself, on a throwaway profile of two tiny rclpy nodes (independent
of the real stack): nodes come up in the graph under their profile names, remapping and
parameters reach them, a killed node is reported, the failure report gets every node's log tail."""
from __future__ import annotations

import signal
import textwrap

import pytest
import yaml

from mobi_launch.harness import log_sections

pytestmark = pytest.mark.integration

TALKER = '''
import sys
from rclpy.node import Node
from std_msgs.msg import String
from mobi_common.node_util import run_node


class Talker(Node):
    def __init__(self):
        super().__init__("talker")
        self.declare_parameter("word", "none")
        self.declare_parameter("period", 0.05)
        self.pub = self.create_publisher(String, "chatter", 10)
        word = self.get_parameter("word").value
        self.create_timer(self.get_parameter("period").value,
                          lambda: self.pub.publish(String(data=f"{self.get_name()}:{word}")))
        self.get_logger().info(f"talking as {self.get_name()}, word {word}")


sys.exit(run_node(Talker))
'''


@pytest.fixture
def talkers(tmp_path, monkeypatch):
    mods = tmp_path / "mods"
    mods.mkdir()
    (mods / "tiny_talker.py").write_text(textwrap.dedent(TALKER))
    (tmp_path / "one.yaml").write_text("one:\n  ros__parameters:\n    word: from_file\n    period: 0.05\n")
    monkeypatch.setenv("PYTHONPATH", str(mods))
    prof = {"format": "mobi_profile/1", "description": "fixture self-test",
            "stop": {"sigint_timeout": 5.0, "sigterm_timeout": 2.0, "sigkill_timeout": 2.0},
            "nodes": [
                {"name": "one", "module": "tiny_talker", "use_sim_time": False, "params": ["one.yaml"]},
                {"name": "two", "module": "tiny_talker", "use_sim_time": False,
                 "remap": {"chatter": "chatter_two"}, "parameters": {"word": "inline"}}]}
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(prof, sort_keys=False))
    return path


def test_fixture_starts_nodes_and_they_talk(launched, talkers):
    from std_msgs.msg import String
    stack = launched(talkers, sets=["one.period=0.02"])
    assert {"one", "two"} <= set(stack.probe.node.get_node_names())
    stack.probe.subscribe("chatter", String)
    stack.probe.subscribe("chatter_two", String)
    assert stack.probe.wait_for_messages("chatter", 3, 30.0)[-1].data == "one:from_file"
    assert stack.probe.wait_for_messages("chatter_two", 3, 30.0)[-1].data == "two:inline"
    assert "talking as one, word from_file" in (stack.run_dir / "one.log").read_text()
    sections = dict(log_sections([stack.run]))
    assert set(sections) == {f"mobi run {stack.run_dir.name}: {n}.log (last 40 lines)"
                             for n in ("one", "two", "launcher")}
    assert any("talking as two, word inline" in t for t in sections.values())
    assert stack.stop() == 0
    rec = stack.run_yaml()["nodes"]
    assert [rec[n]["exits"][-1]["stopped_by"] for n in ("one", "two")] == ["SIGINT", "SIGINT"]
    assert [rec[n]["exits"][-1]["exit_code"] for n in ("one", "two")] == [0, 0]


def test_fixture_sees_a_killed_node(launched, talkers):
    stack = launched(talkers)
    pid = stack.kill_node("two", signal.SIGKILL)
    stack.wait_for(lambda: stack.node("two").get("state") == "failed", 30.0, "two reported failed")
    assert stack.node("two")["exits"][0] == {**stack.node("two")["exits"][0], "pid": pid,
                                             "exit_code": -9, "signal": "SIGKILL", "failed": True}
    assert stack.stop() == 1
    assert stack.run_yaml()["failed"] == ["two"]


def test_fixture_records_a_run(launched, talkers):
    from std_msgs.msg import String
    stack = launched(talkers, record=True)
    probe = stack.probe
    probe.subscribe("chatter", String)
    for topic in ("/chatter", "/chatter_two"):
        probe.wait_for(lambda t=topic: any(i.node_name.startswith("bag_recorder")
                                           for i in probe.node.get_subscriptions_info_by_topic(t)),
                       30.0, f"the recorder subscribed to {topic}")
    n = len(probe.messages["chatter"])
    probe.wait_for_messages("chatter", n + 20, 30.0)   # 1 s at 20 Hz
    assert stack.stop() == 0
    rec = stack.run_yaml()["nodes"]
    assert stack.run_yaml()["node_order"][0] == "recorder"
    assert rec["recorder"]["exits"][-1] == {**rec["recorder"]["exits"][-1], "exit_code": 0, "stopped_by": "SIGINT"}
    meta = yaml.safe_load((stack.run_dir / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    assert counts.get("/chatter", 0) >= 10 and counts.get("/chatter_two", 0) >= 1, counts
