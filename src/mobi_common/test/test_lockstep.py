"""The simulator's lockstep bookkeeping (mobi_common.lockstep), without ROS."""
import pytest

from mobi_common.lockstep import Barrier, LockstepSettings


def barrier(**kw):
    kw.setdefault("participants", ("base", "demo"))
    kw.setdefault("timeout", 1.0)
    return Barrier(LockstepSettings(**kw))


def test_core_does_not_import_rclpy():
    import subprocess
    import sys
    code = "import sys, mobi_common.lockstep; sys.exit(1 if 'rclpy' in sys.modules else 0)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_settings_refuse_bad_values():
    assert not LockstepSettings().enabled
    assert LockstepSettings(participants=("base",)).names == ("base",)
    for bad in ({"participants": ()}, {"participants": ("none", "base")}, {"participants": ("base", "base")},
                {"participants": ("a b",)}, {"participants": ("base",), "timeout": 0.0},
                {"participants": ("base",), "timeout": float("nan")},
                {"participants": ("base",), "on_timeout": "wait"}):
        with pytest.raises(ValueError, match="lockstep"):
            LockstepSettings(**bad)


def test_tick_completes_when_everyone_answered_it():
    b = barrier()
    b.expect(20_000_000, wall=10.0)
    assert b.open_names() == ["base", "demo"]
    assert not b.answer("base", 0)                 # an answer to an earlier tick is stale
    assert b.stale["base"] == 1
    assert b.answer("base", 20_000_000, wall=10.003)
    assert b.open_names() == ["demo"]
    assert b.answer("demo", 20_000_000, wall=10.001)
    assert b.complete()
    b.close(10.004)
    assert b.waited["base"] == pytest.approx(0.003) and b.waited["demo"] == pytest.approx(0.001)
    b.expect(40_000_000, wall=10.01)
    assert b.open_names() == ["base", "demo"]


def test_base_answers_exactly_one_tick_others_may_answer_ahead():
    b = barrier()
    b.expect(20_000_000, wall=0.0)
    assert not b.answer("base", 40_000_000)         # a command for another period is not the answer
    assert b.answer("demo", 120_000_000)            # the demo: nothing from me matters before t = 0.12 s
    assert b.open_names() == ["base"]
    for t in (40, 60, 80, 100, 120):
        b.answer("base", b.stamp_ns)
        b.close(0.0)
        b.expect(t * 1_000_000, wall=0.0)
        assert "demo" not in b.open_names()
    b.expect(140_000_000, wall=0.0)
    assert b.open_names() == ["base", "demo"]


def test_silent_participant_reported_once_and_dropped_until_it_answers():
    b = barrier(timeout=0.5)
    b.joined = True
    b.expect(20_000_000, wall=100.0)
    b.answer("demo", 20_000_000)
    assert b.check(100.4) == []
    late = b.check(100.6)
    assert [(x.name, x.dropped) for x in late] == [("base", True)]
    assert late[0].late_s == pytest.approx(0.6) and "base" in late[0].text()
    assert b.complete()                              # the run goes on without it
    assert b.check(101.5) == []                      # reported once
    b.close(100.6)
    b.expect(40_000_000, wall=100.61)
    assert b.open_names() == ["demo"]
    b.answer("base", 20_000_000)                     # it wakes up: its old answers are stale
    assert "base" in b.dropped
    b.answer("base", 40_000_000)
    assert "base" not in b.dropped and b.timeouts["base"] == 1


def test_hold_policy_keeps_waiting_and_reports_every_timeout():
    b = barrier(timeout=0.5, on_timeout="hold", participants=("base",))
    b.joined = True
    b.expect(20_000_000, wall=0.0)
    assert len(b.check(0.51)) == 1 and not b.complete()
    assert b.check(0.9) == []
    assert len(b.check(1.02)) == 1 and b.timeouts["base"] == 2
    assert b.next_deadline(1.02) == pytest.approx(0.5)


def test_joining_uses_the_join_timeout():
    b = barrier(timeout=0.5, join_timeout=10.0)
    b.expect(0, wall=0.0)
    assert b.check(5.0) == []                        # nodes take seconds to start
    assert {x.name for x in b.check(10.5)} == {"base", "demo"}
