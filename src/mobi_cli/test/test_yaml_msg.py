"""Message <-> YAML round trips on the stack's types (the project's own included), as ros2cli prints."""
import math

import pytest
import yaml

from mobi_cli.yaml_msg import (FieldError, get_interface, get_message, message_from_yaml,
                               message_to_dict, message_to_yaml, messages_equal, set_message_fields)


def _odom():
    from nav_msgs.msg import Odometry
    m = Odometry()
    m.header.stamp.sec, m.header.stamp.nanosec = 12, 340000000
    m.header.frame_id, m.child_frame_id = "odom", "base_link"
    m.pose.pose.position.x = 0.1 + 0.2             # not a short decimal
    m.pose.pose.orientation.w = 1.0
    m.pose.covariance[0] = 1.5e-7
    m.pose.covariance[35] = float("nan")
    m.twist.twist.angular.z = -1e-300
    return m


def _range():
    from sensor_msgs.msg import Range
    m = Range()
    m.header.frame_id = "sonar_3"
    m.range = float("inf")
    m.min_range, m.max_range, m.field_of_view = 0.15, 10.7, math.radians(30)
    return m


def _verticals():
    from mobi_interfaces.msg import VerticalEdge, VerticalEdgeArray
    m = VerticalEdgeArray()
    m.pan = 0.25
    e = VerticalEdge()
    e.x, e.y, e.covariance, e.polarity = 2.0, -0.5, [1e-4, 2e-6, 2e-6, 3e-4], -1
    m.edges = [e, VerticalEdge()]
    return m


def _bumpers():
    from mobi_interfaces.msg import BumperState
    m = BumperState()
    m.pressed[2] = True
    return m


@pytest.mark.parametrize("make", [_odom, _range, _verticals, _bumpers])
def test_yaml_round_trip(make):
    msg = make()
    text = message_to_yaml(msg)
    back = message_from_yaml(type(msg), text)
    assert messages_equal(msg, back), text
    assert message_to_yaml(back) == text


def test_output_format_like_ros2cli():
    from geometry_msgs.msg import Vector3
    assert message_to_yaml(Vector3(x=1.0)) == "x: 1.0\ny: 0.0\nz: 0.0\n"
    assert "range: .inf" in message_to_yaml(_range()).splitlines()
    d = message_to_dict(_odom(), no_arr=True)
    assert d["pose"]["covariance"] == "<array type: double[36]>"
    from sensor_msgs.msg import Image
    img = Image(data=bytes(300))
    assert message_to_dict(img, truncate_length=128)["data"][-1] == "..."
    assert message_to_dict(img, no_arr=True)["data"] == "<sequence type: uint8, length: 300>"
    assert message_to_dict(img)["data"] == [0] * 300


def test_set_fields_casts_and_keywords():
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import TwistStamped
    m = set_message_fields(TwistStamped(), {"header": "auto", "twist": {"linear": {"x": 1}}},
                           now=lambda: Time(sec=5, nanosec=7))
    assert (m.header.stamp.sec, m.header.stamp.nanosec, m.twist.linear.x) == (5, 7, 1.0)
    goal = message_from_yaml(get_interface("mobi_interfaces/action/FollowPath", "action").Goal,
                             "{frame_id: odom, mode: 1, points: [{x: 0.5}, {x: 1.0, y: 1e-3}]}")
    assert [p.x for p in goal.points] == [0.5, 1.0] and goal.points[1].y == 0.001


@pytest.mark.parametrize("data,where", [({"nope": 1}, "nope"), ({"pressed": [True]}, "pressed"),
                                        ({"header": {"stamp": {"sec": "x"}}}, "header.stamp.sec"),
                                        ({"header": 3}, "header")])
def test_bad_fields_name_the_path(data, where):
    from mobi_interfaces.msg import BumperState
    with pytest.raises(FieldError, match=where.replace(".", r"\.")):
        set_message_fields(BumperState(), data)


def test_type_lookup():
    assert get_message("nav_msgs/msg/Odometry").__name__ == "Odometry"
    assert get_message("std_msgs/String").__name__ == "String"
    with pytest.raises(ValueError):
        get_message("nav_msgs/msg/Nope")
    with pytest.raises(ValueError):
        get_message("not a type")
    assert yaml.safe_load(message_to_yaml(_odom()))["pose"]["covariance"][0] == 1.5e-7


def test_interface_show_expands_nested_types():
    from mobi_cli.interface import interfaces, show
    text = show("nav_msgs/msg/Odometry")
    assert "std_msgs/Header header\n\tbuiltin_interfaces/Time stamp\n\t\tint32 sec\n\t\tuint32 nanosec\n\tstring frame_id" in text
    assert text.startswith("# This represents an estimate")
    action = show("mobi_interfaces/action/FollowPath", comments="none").split("\n---\n")
    assert len(action) == 3
    assert "geometry_msgs/Pose2D[] points\n\tfloat64 x\n\tfloat64 y\n\tfloat64 theta" in action[0]
    assert action[2].startswith("float64 progress")
    assert "srv/Trigger" in interfaces()["std_srvs"]
    with pytest.raises(ValueError):
        show("nav_msgs/msg/Nope")
