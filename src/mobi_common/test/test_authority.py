"""Command authority's core (mobi_common.authority): tags, counters, keys, message helpers."""
import os
import stat

import pytest

from mobi_common import authority as A

KEY = bytes(range(32))


def test_a_tag_verifies_once_and_only_for_its_bytes():
    s, v = A.Signer(KEY, "planner"), A.Verifier(KEY)
    n, tag = s.sign("goal", lambda n: b"payload")
    assert v.check("goal", "planner", n, b"payload", tag) == ""
    assert "replayed" in v.check("goal", "planner", n, b"payload", tag)          # replay
    n2, tag2 = s.sign("goal", lambda n: b"payload")
    assert n2 > n
    assert "does not verify" in v.check("goal", "planner", n2, b"payloaD", tag2)   # payload changed
    assert "does not verify" in v.check("twist", "planner", n2, b"payload", tag2)  # kind changed
    assert "does not verify" in v.check("goal", "teleop", n2, b"payload", tag2)    # commander changed
    assert "does not verify" in v.check("goal", "planner", n2 + 1, b"payload", tag2)
    assert v.check("goal", "planner", n2, b"payload", tag2) == ""
    assert "no valid tag" in v.check("goal", "planner", n2 + 5, b"payload", b"")
    assert "no commander" in v.check("goal", "", n2 + 5, b"payload", tag2)


def test_a_stranger_key_and_counters_per_commander():
    s, v = A.Signer(bytes(32), "planner"), A.Verifier(KEY)
    n, tag = s.sign("twist", lambda n: b"x")
    assert "does not verify" in v.check("twist", "planner", n, b"x", tag)
    a, b = A.Signer(KEY, "planner"), A.Signer(KEY, "teleop")
    na, ta = a.sign("twist", lambda n: b"x")
    nb, tb = b.sign("twist", lambda n: b"x")
    # each commander's counter is its own: the teleop's later command does not stale the planner's
    assert v.check("twist", "teleop", nb, b"x", tb) == "" and v.check("twist", "planner", na, b"x", ta) == ""


def test_a_restarted_commander_keeps_counting_upwards():
    v = A.Verifier(KEY)
    n1, t1 = A.Signer(KEY, "planner").sign("goal", lambda n: b"g")
    n2, t2 = A.Signer(KEY, "planner").sign("goal", lambda n: b"g")       # a fresh process
    assert n2 > n1 and v.check("goal", "planner", n1, b"g", t1) == "" and v.check("goal", "planner", n2, b"g", t2) == ""


def test_key_files(tmp_path):
    p = A.write_key(tmp_path / "run" / "command.key")
    assert stat.S_IMODE(os.stat(p).st_mode) == 0o600
    assert len(A.load_key(p)) == 32 and A.load_key(p) != A.load_key(A.write_key(tmp_path / "other.key"))
    with pytest.raises(A.CommandKeyError, match="missing.key: cannot read"):
        A.load_key(tmp_path / "missing.key")
    (tmp_path / "bad.key").write_text("not hex at all\n")
    with pytest.raises(A.CommandKeyError, match="bad.key: the command key is not hex"):
        A.load_key(tmp_path / "bad.key")
    (tmp_path / "short.key").write_text("abcd\n")
    with pytest.raises(A.CommandKeyError, match="at least 16"):
        A.load_key(tmp_path / "short.key")


def test_signed_goals_and_twists_round_trip():
    from geometry_msgs.msg import Pose2D, TwistStamped

    from mobi_interfaces.action import FollowPath
    s, v = A.Signer(KEY, "planner"), A.Verifier(KEY)
    g = FollowPath.Goal(frame_id="odom", max_speed=0.4, points=[Pose2D(x=0.0), Pose2D(x=1.0)])
    A.sign_goal(s, g)
    assert g.commander == "planner" and len(g.mac) == 32
    assert A.check_goal(v, g) == ""
    A.sign_goal(s, g)
    g.points[1].x = 5.0                                    # a man in the middle lengthens the leg
    assert "does not verify" in A.check_goal(v, g)
    tw = TwistStamped()
    tw.twist.linear.x = 0.3
    m = A.authorized_twist(A.Signer(KEY, "teleop"), tw)
    assert A.check_twist(v, m) == ""
    m2 = A.authorized_twist(A.Signer(KEY, "teleop"), tw)
    m2.twist.twist.linear.x = 1.0
    assert "does not verify" in A.check_twist(v, m2)


def test_the_tag_covers_field_values_not_cdr_padding():
    """Fast CDR leaves alignment padding undefined: a goal's CDR differs between two processes, its
    canonical encoding does not (seen: a signed goal refused by the base before this encoding)."""
    from geometry_msgs.msg import Pose2D
    from rclpy.serialization import deserialize_message, serialize_message

    from mobi_interfaces.action import FollowPath
    g = FollowPath.Goal(frame_id="odom", mode=1, max_speed=0.3, allow_contact=True,
                        points=[Pose2D(x=1.2345), Pose2D(x=2.0, theta=-0.5)])
    A.sign_goal(A.Signer(KEY, "planner"), g)
    copy = deserialize_message(serialize_message(g), FollowPath.Goal)
    assert A.goal_payload(copy) == A.goal_payload(g) and A.check_goal(A.Verifier(KEY), copy) == ""
    # every field counts: flip one at a time
    for name, value in [("frame_id", "map"), ("mode", 2), ("allow_contact", False), ("max_speed", 0.31),
                        ("commander", "teleop"), ("counter", g.counter + 1)]:
        c = deserialize_message(serialize_message(g), FollowPath.Goal)
        setattr(c, name, value)
        assert A.goal_payload(c) != A.goal_payload(g), name
