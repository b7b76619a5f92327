"""Two hosts over a radio link (docs/two_hosts.md): two network namespaces joined by a veth pair,
real launchers, real DDS across the link (UDPv4 only, unicast peers), faults from nftables and
from taking the veth down.

* the link itself: a reliable stream crosses it under 30 % loss; cut, nothing crosses (no shared
  memory bypass); multicast is dropped and not needed;
* the link-cut test: the onboard profile (sim, base) in the robot namespace, a small offboard side
  (heartbeat in lockstep, goals) in the other; cut while the robot drives: the base stops within
  its watchdog in sim time (from the truth, read in the robot namespace), stays stopped after
  the link returns with only heartbeats, and moves on a fresh goal; the base's /diagnostics and
  the launcher's lockstep note say what happened;
* the mission (planner/go_to office_105, the demo's mission code) across the link under 30 % loss,
  one seed: arrives, every reliable topic delivered (``mobi experiment two_hosts`` runs >= 5 seeds
  through the same code).

Every test makes its own link (names unique per run) and removes it, whatever happens.
"""
from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mobi_launch import netns
from mobi_launch.two_hosts import LineReader, TwoHosts, delivery, run_mission, summary_line, unique_link_name

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(netns.available() is not None, reason=f"two hosts: {netns.available()}")]

LINK_TIMEOUT = 1.0      # base safety.link_timeout [s of sim time]
STOP_DECEL = 0.5        # base safety.stop_decel [m/s^2]
SPEED = 0.4             # the cut test's goal speed [m/s]
WAIT = 120.0            # wall bound on one wait [s]

TALK = r"""
import sys, time, rclpy
from std_msgs.msg import String
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
rclpy.init()
n = rclpy.create_node(sys.argv[1])
q = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
N, end = int(sys.argv[2]), time.monotonic() + float(sys.argv[3])
if sys.argv[1] == "talker":
    p = n.create_publisher(String, "link_check", q)
    while p.get_subscription_count() == 0 and time.monotonic() < end:
        rclpy.spin_once(n, timeout_sec=0.05)
    print("matched" if p.get_subscription_count() else "unmatched", flush=True)
    for i in range(N):
        p.publish(String(data=str(i)))
        rclpy.spin_once(n, timeout_sec=0.002)
    p.wait_for_all_acked(rclpy.duration.Duration(seconds=max(0.1, end - time.monotonic())))
else:
    got = []
    n.create_subscription(String, "link_check", lambda m: got.append(int(m.data)), q)
    while len(got) < N and time.monotonic() < end:
        rclpy.spin_once(n, timeout_sec=0.05)
    print("got", len(got), "ordered", got == list(range(len(got))), flush=True)
"""


@pytest.fixture
def link(tmp_path):
    lk = netns.link(unique_link_name("t"), str(tmp_path / "link"))
    lk.up()
    try:
        yield lk
    finally:
        lk.down()
        assert not lk.exists()


def _talk(link, domain, n, timeout, tmp_path):
    script = tmp_path / "talk.py"
    script.write_text(TALK)
    lis = link.popen("offboard", [sys.executable, str(script), "listener", str(n), str(timeout)], domain,
                     stdout=subprocess.PIPE, text=True)
    tlk = link.popen("robot", [sys.executable, str(script), "talker", str(n), str(timeout)], domain,
                     stdout=subprocess.PIPE, text=True)
    try:
        return tlk.communicate(timeout=timeout + 30)[0], lis.communicate(timeout=timeout + 30)[0]
    finally:
        for p in (tlk, lis):
            if p.poll() is None:
                p.kill()
                p.wait()


@pytest.mark.timeout(120)
def test_link_carries_reliable_data_under_loss_and_nothing_when_cut(link, tmp_path):
    assert link.profile("robot").is_file() and "<useBuiltinTransports>false" in link.profile("robot").read_text()
    link.set_loss(30)
    before = link.veth_stats()
    t_out, l_out = _talk(link, 11, 300, 40.0, tmp_path)
    assert "matched" in t_out
    assert "got 300 ordered True" in l_out, l_out
    c = link.counters()
    assert c.get("loss_out", 0) > 0 and c.get("loss_in", 0) > 0, c      # the link did drop
    assert link.veth_stats()["tx_packets"] > before["tx_packets"] + 300   # and the data crossed it
    link.set_loss(0)
    link.cut()
    _, l_out = _talk(link, 12, 50, 8.0, tmp_path)
    assert "got 0 " in l_out, l_out                  # no shared-memory path around the cut veth
    link.restore()
    _, l_out = _talk(link, 13, 50, 30.0, tmp_path)
    assert "got 50 ordered True" in l_out, l_out


def _events(reader, ev, timeout, what, pred=lambda d: True):
    def ok(line):
        try:
            d = json.loads(line)
        except ValueError:
            return False
        return d.get("ev") == ev and pred(d)
    hit = reader.wait_for(ok, timeout)
    assert hit is not None, f"{what}: no '{ev}' within {timeout:.0f} s; got: {reader.text()[-1500:]}"
    return hit[0], json.loads(hit[1])


def _bag_series(bag_dir: Path, topic: str, msg_type):
    from rclpy.serialization import deserialize_message
    from mobi_bag.storage import open_bag
    return [(t * 1e-9, deserialize_message(d, msg_type)) for _topic, t, d in open_bag(bag_dir).messages([topic])]


@pytest.mark.timeout(240)
def test_link_cut_stops_the_robot_within_the_watchdog_and_only_a_fresh_goal_moves_it(tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from std_msgs.msg import Header

    th = TwoHosts(tmp_path / "cut", seed=3, domain=21, offboard=False,
                  onboard_args=["--set", "sim.lockstep.participants=[base, offboard]"])
    with th:
        py = [sys.executable, "-m", "mobi_launch.two_hosts_drive"]
        watch = th.start("watch", "robot", py + ["watch"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        drive = th.start("drive", "offboard", py + ["drive", "--key-file", str(th.key_file)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         text=True, bufsize=1)
        w, d = LineReader(watch), LineReader(drive)
        _events(w, "ready", WAIT, "the truth watcher")
        _events(d, "ready", WAIT, "the offboard driver")
        drive.stdin.write(f"go 3.0 {SPEED}\n")
        drive.stdin.flush()
        _events(d, "accepted", WAIT, "the goal")
        _, drv = _events(d, "driving", WAIT, "driving 0.8 m")
        th.link.cut()
        t_cut = time.monotonic()
        _, rest = _events(w, "rest", WAIT, "the robot stopping after the cut", lambda e: e["t"] > drv["t"])
        _, es = _events(w, "estop", WAIT, "the watchdog's e-stop", lambda e: e["active"] and e["watchdog"])
        assert "link watchdog" in es["text"]
        assert d.wait_for(lambda ln: '"ev": "result"' in ln, 0) is None   # the result never crossed
        # a goal sent while cut (stamped with the offboard clock, frozen at the cut): held by DDS and
        # delivered after the restore (or lost, when the cut outlasts the lease), never obeyed
        n_resp = len([1 for _, ln in d.lines if '"ev": "accepted"' in ln or '"ev": "refused"' in ln])
        drive.stdin.write(f"go 1.0 {SPEED}\n")
        drive.stdin.flush()
        cut_wall = time.monotonic() - t_cut
        th.link.restore()
        # heartbeats flow again: the driver sees ticks 2 s of sim time past the rest
        _events(d, "tick", WAIT, "ticks after the restore", lambda e: e["t"] > rest["t"] + 2.0)
        # the cut goal ended with the watchdog (the e-stop's text above; its result crosses late, or
        # never when the cut outlasted the 10 s DDS lease on a loaded machine); heartbeats alone do
        # not move the robot
        assert w.wait_for(lambda ln: '"ev": "moving"' in ln and json.loads(ln)["t"] > rest["t"], 0) is None, \
            "the robot moved again without a fresh command"
        n_results = len([1 for _, ln in d.lines if '"ev": "result"' in ln])
        drive.stdin.write(f"go 0.5 {SPEED}\n")
        drive.stdin.flush()
        _events(d, "accepted", WAIT, "the fresh goal", )
        _, moved = _events(w, "moving", WAIT, "moving on the fresh goal", lambda e: e["t"] > rest["t"])
        _events(w, "estop", WAIT, "the e-stop cleared by the fresh goal", lambda e: not e["active"])
        hit = d.wait_for(lambda ln: '"ev": "result"' in ln and
                         len([1 for _, x in d.lines if '"ev": "result"' in x]) > n_results, WAIT)
        assert hit is not None and json.loads(hit[1])["outcome"] == 0, d.text()[-800:]
        # the goal sent during the cut: refused when it arrived (or never arrived); only the fresh one
        # was accepted
        late = [json.loads(ln)["ev"] for _, ln in d.lines if '"ev": "accepted"' in ln or '"ev": "refused"' in ln][n_resp:]
        assert late.count("accepted") == 1 and set(late) <= {"accepted", "refused"}, late
        stale_seen = "refused" in late
    # ---- measured from the robot side's bag (the truth and the heartbeats as the base saw them)
    bag = th.run_dir("robot") / "bag"
    # the heartbeats the base had received (the recorder's log time is sim time here) when its
    # watchdog tripped (the e-stop's stamp); after the restore the driver answers the ticks it
    # missed and heartbeats stamped during the cut arrive late (counted at their stamp: too old)
    hbs = [m.stamp.sec + 1e-9 * m.stamp.nanosec
           for t, m in _bag_series(bag, "/base/heartbeat", Header) if t <= es["t"]]
    t_last = max(hbs)
    truth = [(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, m) for _, m in _bag_series(bag, "/sim/ground_truth", Odometry)]
    speed = [(t, math.hypot(m.twist.twist.linear.x, m.twist.twist.linear.y)) for t, m in truth]
    v_cut = max(v for t, v in speed if t_last - 0.5 <= t <= t_last)
    stop_s = rest["t"] - t_last                            # rest: still from then on for >= 0.25 s
    bound = LINK_TIMEOUT + 0.1 + v_cut / STOP_DECEL + 0.3    # + heartbeat period, ramp, motor lag
    print(f"link cut: last heartbeat at {t_last:.2f} s sim, at rest {stop_s:.2f} s later (bound {bound:.2f} s, "
          f"speed {v_cut:.2f} m/s); watchdog at {es['t']:.2f} s; cut lasted {cut_wall:.1f} s wall; "
          f"fresh goal moved it at {moved['t']:.2f} s; the goal sent during the cut "
          f"{'arrived after the restore and was refused' if stale_seen else 'never arrived'}")
    # the base's own account of the silence it tripped on (its last receipt of a command or a
    # heartbeat, sim time): the watchdog's bound, at most one control period past it
    m = re.search(r"for ([0-9.]+) s > ", es["text"])
    assert m, es["text"]
    assert LINK_TIMEOUT <= float(m.group(1)) <= LINK_TIMEOUT + 0.15
    # and against the recorder's heartbeats: never later than that. The recorder is another reader:
    # the last heartbeat before the cut can reach it and not the base (seen once on a loaded
    # machine: 0.92 s), so the bag bounds the trip from above only
    assert es["t"] - t_last <= LINK_TIMEOUT + 0.15
    assert stop_s <= bound
    # no motion between the rest and the fresh goal, in the truth: the pose stays within 5 mm
    p0 = next(m.pose.pose.position for t, m in truth if t >= rest["t"])
    still = [m.pose.pose.position for t, m in truth if rest["t"] <= t < moved["t"] - 0.05]
    assert still and max(math.hypot(q.x - p0.x, q.y - p0.y) for q in still) < 0.005
    # the base's /diagnostics said it: link tripped, e-stop by the link watchdog
    diags = _bag_series(bag, "/diagnostics", DiagnosticArray)
    said = [{kv.key: kv.value for kv in st.values} for _, m in diags for st in m.status]
    assert any(kv.get("link") == "tripped" and "link watchdog" in kv.get("estop", "") for kv in said)
    # the launcher's lockstep note: the offboard participant was late (timed out) while cut
    log = (th.run_dir("robot") / "launcher.log").read_text()
    note = next(ln for ln in log.splitlines() if "lockstep:" in ln and "timeouts" in ln)
    print(note)
    assert "offboard" in note and "timeouts" in note
    n_to = int(note.split("timeouts", 1)[1].split("offboard", 1)[1].split(",")[0].strip().split()[0])
    assert n_to >= 1, note


@pytest.mark.timeout(720)
def test_mission_across_the_link_under_30_percent_loss(tmp_path):
    # office_104 (behind the open door_104, 6.5 m down the hall): the demo's mission (go_to, stop and
    # sense, the door, guarded creep), about 140 s of wall time on an idle machine and 297-360 s on a
    # loaded one; the limit leaves room for a busy machine (a dozen processes start in two namespaces). `mobi experiment two_hosts` runs the
    # demo's office_105 over five seeds through this same run_mission
    r = run_mission(tmp_path / "mission", loss=30, seed=1, goal="office_104", timeout=600.0, domain=31, echo=print)
    print(summary_line(r))
    assert r["success"], r
    assert r["goal_err_cm"] is not None and r["goal_err_cm"] < 15.0, r
    assert r["counters"].get("loss_out", 0) > 1000 and r["counters"].get("loss_in", 0) > 1000, r["counters"]
    dl = r["delivery"]
    assert dl["reliable_topics"] > 10 and not dl["undelivered_every_sample"], dl["undelivered_every_sample"]
    for side in ("robot", "offboard"):        # the lockstep ticks crossed the link whole
        assert dl["sides"][side]["/wheels/state"]["messages"] > 1000
    assert "timeouts" in (r["lockstep"] or ""), r["lockstep"]
    assert not netns.link(r["link"]).exists()


def test_experiment_command_and_its_summary(tmp_path):
    """`mobi experiment two_hosts` is registered; its summary and figure from run records (the runs
    themselves go through run_mission, as the mission test above)."""
    from mobi_launch.two_hosts import _figure, summarize
    p = subprocess.run([sys.executable, "-m", "mobi_launch.cli", "experiment", "two_hosts", "--help"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and "--loss" in p.stdout and "--seeds" in p.stdout, p.stderr
    dl_ok = {"sides": {"robot": {"/wheels/state": {"messages": 5, "lost": 0, "sequence_gaps": 0}}},
             "undelivered": [], "undelivered_every_sample": [], "reliable_topics": 1}
    dl_bad = {"sides": {"robot": {"/odom": {"messages": 5, "lost": 2, "sequence_gaps": 2}}},
              "undelivered": ["robot: /odom: lost 2, sequence gaps 2"],
              "undelivered_every_sample": ["robot: /odom: lost 2, sequence gaps 2"], "reliable_topics": 1}
    runs = [{"loss_pct": 30.0, "seed": 1, "success": True, "mission_sim_s": 220.0, "mission_wall_s": 300.0,
             "goal_err_cm": 2.0, "delivery": dl_ok, "counters": {"loss_out": 9, "loss_in": 3}},
            {"loss_pct": 30.0, "seed": 2, "success": True, "mission_sim_s": 240.0, "mission_wall_s": 280.0,
             "goal_err_cm": 4.0, "delivery": dl_bad, "counters": {}},
            {"loss_pct": 30.0, "seed": 3, "success": False, "message": "sense failed", "mission_sim_s": None,
             "mission_wall_s": None, "goal_err_cm": None, "delivery": None, "problems": []}]
    s = summarize(runs)["30"]
    assert (s["runs"], s["arrived"], s["every_sample_streams_delivered"]) == (3, 2, 1)
    assert s["mission_sim_s"] == {"min": 220.0, "max": 240.0, "mean": 230.0}
    assert s["goal_err_cm"]["max"] == 4.0
    assert "ARRIVED" in summary_line(runs[0]) and "dropped 12 packets" in summary_line(runs[0])
    assert "NOT delivered: robot: /odom" in summary_line(runs[1])
    assert "FAILED (sense failed)" in summary_line(runs[2])
    assert _figure(runs, tmp_path / "f.png").stat().st_size > 1000
