"""The demo's choice of a ROS domain (mobi_launch.domains): the logic on a scripted look, then the
real look against a node process on a real domain, and ``mobi demo --domain N`` refusing it."""
from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from mobi_launch import domains
from mobi_launch.domains import DomainError, candidates, check_given, choose, occupants

MOBI = frozenset({"/sim", "/base", "/planner", "/worldmodel", "/bag_recorder", "/demo"})


class ScriptedLook:
    """A look that answers from a table {domain: names}; records each call's domain and what its
    stop predicate said of the names."""

    def __init__(self, table: dict):
        self.table, self.calls = table, []

    def __call__(self, domain: int, stop) -> set:
        names = set(self.table.get(domain, ()))
        self.calls.append((domain, bool(stop(names))))
        return names


# ------------------------------------------------------------------------------- the logic

def test_candidates_go_up_from_the_first_and_wrap_within_1_to_100():
    assert candidates(37, 4) == [37, 38, 39, 40]
    assert candidates(99, 4) == [99, 100, 1, 2]
    assert candidates(0, 2) == [1, 2]            # 0 (everyone's default) is never a candidate
    assert candidates(150, 2) == [1, 2]
    assert len(set(candidates(5, 500))) == 100


def test_choose_takes_the_first_domain_with_no_node_and_names_the_ones_skipped():
    look = ScriptedLook({40: {"/planner", "/sim"}, 41: {"/rviz2"}})
    domain, skipped = choose(look, 40, pid=1000)
    assert domain == 42
    assert skipped == [(40, ["/planner", "/sim"]), (41, ["/rviz2"])]
    # each look stops as soon as it saw a node; the free one was watched to the end
    assert look.calls == [(40, True), (41, True), (42, False)]


def test_choose_gives_up_after_its_tries_with_a_message():
    look = ScriptedLook({d: {"/x"} for d in range(1, 101)})
    with pytest.raises(DomainError, match=r"no free ROS domain among 3 tried .*1: /x; 2: /x; 3: /x.*--domain N"):
        choose(look, 1, pid=5, tries=3)


def test_two_choosers_on_one_domain_the_lower_pid_keeps_it():
    both = {50: {f"/{domains.LOOK_PREFIX}100", f"/{domains.LOOK_PREFIX}200"}}
    assert choose(ScriptedLook(both), 50, pid=100)[0] == 50
    assert choose(ScriptedLook(both), 50, pid=200)[0] == 51
    # a look node is a node like any other only when its pid is lower
    assert occupants({f"/{domains.LOOK_PREFIX}7", "/x"}, pid=7) == {"/x"}
    assert occupants({f"/{domains.LOOK_PREFIX}7"}, pid=8) == {f"/{domains.LOOK_PREFIX}7"}
    assert occupants({f"/{domains.LOOK_PREFIX}abc"}, pid=8) == {f"/{domains.LOOK_PREFIX}abc"}


def test_a_given_domain_is_refused_only_with_a_mobi_node_on_it():
    look = ScriptedLook({31: {"/planner", "/rviz2"}, 32: {"/rviz2"}})
    with pytest.raises(DomainError) as e:
        check_given(look, 31, MOBI)
    msg = str(e.value)
    assert msg.startswith("ROS_DOMAIN_ID 31 already has a Mobi stack on it (/planner)")
    assert "--domain" in msg
    assert check_given(look, 32, MOBI) == ["/rviz2"]
    assert check_given(look, 33, MOBI) == []
    # the look stops early on a Mobi node only, not on any node
    assert look.calls == [(31, True), (32, False), (33, False)]


def test_mobi_node_names_are_the_shipped_profiles_nodes():
    names = domains.mobi_node_names()
    assert {"/sim", "/base", "/planner", "/worldmodel", "/stereo", "/sonar", "/bumpers",
            "/bag_recorder", "/demo"} <= names
    assert all(n.startswith("/") and "/" not in n[1:] for n in names)


def test_for_demo_says_how_the_domain_was_chosen():
    look = ScriptedLook({60: {"/sim"}})
    d, how = domains.for_demo(None, first=60, pid=1, look=look)
    assert d == 61 and how.startswith("free: no node answered; skipped 60 (/sim); looked ")
    d, how = domains.for_demo(62, look=ScriptedLook({62: {"/rviz2"}}))
    assert d == 62 and how.startswith("given; no Mobi node on it, other nodes there: /rviz2")
    with pytest.raises(DomainError):
        domains.for_demo(60, look=look)


# ----------------------------------------------------------------------- over real DDS

NODE_PROCESS = """
import sys, rclpy
from rclpy.node import Node
rclpy.init()
node = Node(sys.argv[1])
print("up", flush=True)
try:
    rclpy.spin(node)
except BaseException:
    pass
"""


@pytest.fixture
def planner_on(ros_domain_id):
    """A process with a node named ``planner`` on the session's domain (localhost-only
    discovery, the fast-discovery profile: as a launched stack's nodes)."""
    from mobi_common.testing import isolated_ros_env
    proc = subprocess.Popen([sys.executable, "-c", NODE_PROCESS, "planner"], env=isolated_ros_env(ros_domain_id),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        line = proc.stdout.readline()             # the node exists (bounded by the process: eof if it died)
        assert line == "up\n", line + proc.stdout.read()
        yield ros_domain_id
    finally:
        proc.terminate()
        try:
            proc.wait(10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)


@pytest.mark.integration
def test_the_chooser_skips_a_domain_with_a_node_and_refuses_it_given(planner_on):
    d = planner_on
    t0 = time.monotonic()
    domain, skipped = choose(domains.look_domain, d)
    took = time.monotonic() - t0
    assert domain != d
    assert skipped[0][0] == d and "/planner" in skipped[0][1], skipped
    print(f"skipped {skipped}, chose {domain} in {took:.2f} s")
    with pytest.raises(DomainError, match=rf"ROS_DOMAIN_ID {d} already has a Mobi stack on it \(/planner\)"):
        check_given(domains.look_domain, d)
    # a domain with nothing on it: watched for LOOK_TIME, then free (another session may be on the
    # one chosen above by now: only the cost is checked here)
    t0 = time.monotonic()
    seen = domains.look_domain(domain)
    took = time.monotonic() - t0
    print(f"looked at {domain}: {sorted(seen)} in {took:.2f} s")
    assert took < domains.LOOK_TIME + 2.0


@pytest.mark.integration
def test_demo_refuses_a_given_domain_with_a_mobi_node_before_starting_anything(planner_on, tmp_path):
    d = planner_on
    run_dir = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "mobi_launch.cli", "demo", "--domain", str(d),
                           "--run-dir", str(run_dir)], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert f"[demo] ROS_DOMAIN_ID {d} already has a Mobi stack on it (/planner)" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not run_dir.exists()                   # refused before the run dir and the launcher
