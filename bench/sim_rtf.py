#!/usr/bin/env python3
"""Real-time factor of the simulator, as real processes over DDS.

Runs, each in its own ROS domain (localhost only):
  1. baseline: ``sim`` at ``rate 1`` (should read 1.0x: the measurement itself is checked);
  2. ``sim`` alone at ``rate 0`` (as fast as possible), no devices, then ``sim`` + ``base`` (the
     `robot` profile's load: the base on sim time subscribes /clock, wheels/state, sonar and
     bumpers and publishes wheels/command at its control rate, holding a zero twist);
  3. issue 3's target, every sensor at its configured rate (sonar ring 12 x 10 Hz, bumpers 50 Hz,
     a stereo pair at 1 Hz, pan/tilt state), ``rate 0``: the sim alone standing at several places
     of the default hallway (what the sensors see sets their cost), the sim alone with the robot
     turning in place (the probe sends wheels/command; every sonar sweeps the walls), and sim +
     base at the start and in the middle of the hall.
  4. issue 10's target, the base closing the loop: the `robot` profile through the launcher, every
     sensor on, the base following a 44 m Smooth Driver loop (a FollowPath goal) at rate 0, once
     free running (``--no-lockstep``) and once in lockstep, in the same invocation, and the same pair
     with the base turning in place (``--paths``; free running at rate 0 the base misses control
     periods and loses the loop, which ends the run before the window, while a turn in place goes
     on, so the ratio is measured on the turn): the lockstep
     real-time factor, its ratio to the free-running one, and the wall time the sim spent waiting
     on each participant (its /diagnostics ``lockstep.wait_s.<name>``). ``--repeat N`` measures the
     pair N times; ``--baseline-tree DIR`` (another checkout, e.g. ``git worktree add /tmp/old
     HEAD~1``) measures that tree's sim, base and mobi_common alternately with this tree's, so a
     before/after on a shared machine sees the same load.
The sim's own /diagnostics (1 Hz, wall) report its sim time with its own reading of the monotonic
clock (``wall_monotonic``; a probe's arrival time when the sim does not send one), so RTF = delta
sim time / delta wall time over the window after a warm-up.
Figures are printed as ratios against real time (1x) and against the baseline run of this process,
with the CPU seconds each process spends per sim second (what bounds the RTF when a core is free).

    python bench/sim_rtf.py [--seconds 6] [--steps-per-spin 40] [--physics-rate 200] [--only-loop] [--tick-rate 50]
                            [--repeat N] [--paths loop,turn] [--baseline-tree DIR]
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

from diagnostic_msgs.msg import DiagnosticArray

from mobi_common.testing import Probe, isolated_ros_env


def start(module: str, params: list[str], env: dict, log: Path, extra: list[str]) -> subprocess.Popen:
    cmd = [sys.executable, "-m", module, "--ros-args"]
    for p in params:
        cmd += ["--params-file", p]
    cmd += extra
    return subprocess.Popen(cmd, env=env, stdout=log.open("w"), stderr=subprocess.STDOUT,
                            start_new_session=True)


def cpu_seconds(pid: int) -> float:
    """CPU seconds (user + system) process ``pid`` has used so far (nan when it is gone)."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


def measure(rate: float, with_base: bool, seconds: float, domain: int, sps: int, physics: float,
            outdir: Path, clock_every: int = 1, devices: str = "none", pose=None, spin: float = 0.0):
    """RTF and CPU s per sim s of each process for one configuration. ``pose`` (x, y, yaw) where the
    robot stands (None: the world's start); ``spin`` [rad/s]: turn in place at this rate (the probe
    sends the wheel commands; sim alone only)."""
    env = isolated_ros_env(domain)
    os.environ.update(env)   # the probe joins the same domain
    tag = f"rate{rate:g}{'_base' if with_base else ''}_{devices.replace(',', '+')}"
    if pose is not None:
        tag += "_at_" + "_".join(f"{v:g}" for v in pose)
    if spin:
        tag += f"_spin{spin:g}"
    extra = ["-p", f"rate:={float(rate)}", "-p", f"devices:=[{devices}]", "-p", f"steps_per_spin:={sps}",
             "-p", f"physics_rate:={float(physics)}", "-p", f"clock_every:={clock_every}"]
    if pose is not None:
        extra += ["-p", "start_pose:=[" + ",".join(f"{float(v)!r}" for v in pose) + "]"]
    sim = start("mobi_sim.sim_node", [str(ROOT / "src/mobi_sim/config/sim.yaml")], env, outdir / f"{tag}_sim.log",
                extra)
    procs = [sim]
    if with_base:
        procs.append(start("mobi_base.base_node", [str(ROOT / "src/mobi_base/config/base.yaml")], env,
                           outdir / f"{tag}_base.log", []))
    samples: list[tuple[float, float, list]] = []
    def cpu(p: subprocess.Popen) -> float:
        return cpu_seconds(p.pid)

    probe = Probe("rtf_probe", domain_id=domain)
    try:
        def on_diag(msg):
            for st in msg.status:
                if st.name.startswith("sim:") and st.hardware_id == "/sim":
                    for kv in st.values:
                        if kv.key == "sim_time":
                            samples.append((time.monotonic(), float(kv.value), [cpu(p) for p in procs]))

        probe.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
        if spin:
            # turning in place: every wheel at the same rate. The sim's command watchdog needs silence
            # in sim *and* wall time, so a 20 Hz wall timer keeps the robot turning at any RTF.
            from sensor_msgs.msg import JointState

            from mobi_base import kinematics
            from mobi_common.description import RobotGeometry, load_robot

            robot = load_robot()
            geom = RobotGeometry.from_description(robot)
            cmd = JointState(name=[str(n) for n in robot["wheels"]["names"]],
                             velocity=[float(v) for v in kinematics.inverse(0.0, 0.0, spin, geom)])
            pub = probe.node.create_publisher(JointState, "wheels/command", 10)
            probe.node.create_timer(0.05, lambda: pub.publish(cmd))
        probe.wait_for(lambda: len(samples) >= 2, 30.0, f"{tag}: sim diagnostics")
        t0 = time.monotonic()
        probe.wait_for(lambda: samples[-1][0] - t0 >= seconds, seconds + 15.0, f"{tag}: {seconds} s of samples")
        for p in procs:
            if p.poll() is not None:
                raise RuntimeError(f"{tag}: a node died (exit {p.returncode}); see {outdir}")
    finally:
        probe.close()
        for p in reversed(procs):
            stop(p)
    (w0, s0, c0), (w1, s1, c1) = samples[1], samples[-1]
    cpu_per_sim = [(b - a) / (s1 - s0) for a, b in zip(c0, c1)]   # CPU s per sim s, per process
    return (s1 - s0) / (w1 - w0), cpu_per_sim


def measure_loop(lockstep: bool, seconds: float, domain: int, outdir: Path, tick_rate: float = 50.0,
                 path: str = "loop"):
    """The robot profile (all sensors) with the base following ``path`` at rate 0: ``loop``, three
    laps of 7 m x 0.3 m (44 m at 0.25 m/s, about 190 s of sim time) of Smooth Driver; ``turn``, a rotation in place
    of 100 rad at 0.5 rad/s (the follower closes the loop on the heading; free running, the base
    that misses control periods cannot run into a wall, so the free-running RTF can be measured).
    Returns (RTF, waited on the base per wall second or None, [CPU s per sim s of sim, base])."""
    from geometry_msgs.msg import Pose2D
    from rclpy.action import ActionClient

    from mobi_interfaces.action import FollowPath
    from mobi_launch.harness import LaunchedRun

    env = isolated_ros_env(domain)
    os.environ.update(env)
    tag = f"{path}_lockstep" if lockstep else f"{path}_free"
    # link_timeout 0: no heartbeat sender here (a non-participant's heartbeat lags a rate-0 sim);
    # low slip: 44 m on odometry stays inside the 2 m hall
    args = ["--domain", str(domain), "--rate", "0", "--set", "base.safety.link_timeout=0.0",
            "--set", "sim.slip_sigma=0.0045", "--set", "sim.radius_sigma=0.0001",
            "--set", f"sim.wheel_state_rate={float(tick_rate)}"]
    if not lockstep:
        args.append("--no-lockstep")
    run = LaunchedRun("robot", outdir / tag, args, env=dict(os.environ)).start()
    samples: list[tuple[float, float, float, list]] = []
    probe = None
    try:
        run.wait_started(60.0)
        pids = [run.node_pid("sim"), run.node_pid("base")]
        cpu = cpu_seconds
        probe = Probe("rtf_loop_probe", domain_id=domain)

        def on_diag(msg):
            for st in msg.status:
                if st.name.startswith("sim:") and st.hardware_id == "/sim":
                    kv = {v.key: v.value for v in st.values}
                    if "sim_time" in kv:
                        # the sim's own monotonic reading (same clock, system-wide) when it sends one:
                        # a probe starved on a loaded machine takes its messages late and unevenly
                        wall = float(kv.get("wall_monotonic", time.monotonic()))
                        waits = {k[len("lockstep.wait_s."):]: float(v) for k, v in kv.items()
                                 if k.startswith("lockstep.wait_s.")}
                        samples.append((wall, float(kv["sim_time"]), waits, [cpu(p) for p in pids]))

        probe.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
        client = ActionClient(probe.node, FollowPath, "base/follow_path")
        probe.wait_for(client.server_is_ready, 60.0, f"{tag}: base/follow_path")
        # 0.25 m/s: the loop lasts about 190 s of sim time, 8 s of wall time at 24x (at 0.4 m/s,
        # 120 s, it ended before the window on a fast machine)
        goal = FollowPath.Goal(frame_id="odom", mode=FollowPath.Goal.MODE_SMOOTH_DRIVER,
                               heading_mode=FollowPath.Goal.HEADING_FIXED, max_speed=0.25, max_accel=0.4,
                               max_lat_accel=0.4, max_lat_jerk=1.0, max_yaw_rate=0.5)
        if path == "turn":
            goal.mode, goal.rotate_angle = FollowPath.Goal.MODE_ROTATE, 100.0
        else:
            # 3 times (44 m; the base takes at most 50 m), west of the pillar at x = 10
            lap = ((7.0, 0.0), (7.0, 0.3), (0.0, 0.3), (0.0, 0.0))
            goal.points = [Pose2D(x=x, y=y, theta=0.0) for x, y in ((0.0, 0.0),) + 3 * lap]
        feedback = []
        handle = probe.wait_for_future(
            probe.in_spin(lambda: client.send_goal_async(goal, feedback_callback=feedback.append)), 60.0,
            f"{tag}: goal accepted")
        if not handle.accepted:
            raise RuntimeError(f"{tag}: goal rejected")
        done = probe.in_spin(handle.get_result_async)
        # the window starts once the base follows (its first feedback): planning the goal is a one-off
        # (seconds of CPU on a loaded machine, the simulation holding for it in lockstep)
        probe.wait_for(lambda: feedback or done.done(), 60.0, f"{tag}: first feedback")
        n0 = len(samples)
        probe.wait_for(lambda: len(samples) >= n0 + 2, 30.0, f"{tag}: sim diagnostics")
        t0 = time.monotonic()
        probe.wait_for(lambda: samples[-1][0] - t0 >= seconds or done.done(), seconds + 15.0,
                       f"{tag}: {seconds} s of samples")
        if done.done() and done.result().result.outcome != FollowPath.Result.OUTCOME_SUCCEEDED:
            # free running, a loaded machine makes the base miss control periods: it can crash
            print(f"  ({tag}: the goal ended after {samples[-1][0] - t0:.1f} s of the window: "
                  f"{done.result().result.message})", flush=True)
        if samples[-1][0] - t0 < 2.0:
            raise RuntimeError(f"{tag}: less than 2 s of samples")
    finally:
        if probe is not None:
            probe.close()
        run.stop(30.0)
        run.close()
    (w0, s0, q0, c0), (w1, s1, q1, c1) = samples[n0 + 1], samples[-1]
    # wall seconds waited on each participant per wall second of the window
    waited = {n: (q1[n] - q0[n]) / (w1 - w0) for n in q1 if n in q0} if lockstep else None
    return (s1 - s0) / (w1 - w0), waited, [(b - a) / (s1 - s0) for a, b in zip(c0, c1)]


def loop_pair(seconds: float, domain: int, outdir: Path, tick_rate: float = 50.0, path: str = "loop"):
    """Free running then lockstep, back to back: (free RTF, lockstep RTF, waited, CPU free, CPU lockstep)."""
    try:
        free, _, cf = measure_loop(False, seconds, domain, outdir, tick_rate, path)
    except RuntimeError as e:             # free running, the base may lose the loop at once
        print(f"  free running: not measured ({e})", flush=True)
        free, cf = float("nan"), [float("nan")] * 2
    try:
        lock, waited, cl = measure_loop(True, seconds, domain, outdir, tick_rate, path)
    except RuntimeError as e:             # the path ended before the window (a machine faster than planned)
        print(f"  lockstep: not measured ({e})", flush=True)
        lock, waited, cl = float("nan"), None, [float("nan")] * 2
    return free, lock, waited, cf, cl


def loop_runs(seconds: float, domain: int, outdir: Path, tick_rate: float = 50.0, repeat: int = 1,
              baseline_tree: Path | None = None, paths: tuple = ("loop", "turn")) -> None:
    """Issue 10's figures, ``repeat`` times, for each of ``paths`` (see :func:`measure_loop`). With
    ``baseline_tree`` (the root of another checkout, e.g. a ``git worktree`` of an older commit) each
    repetition measures that tree's sim and base first and then this tree's, in the same minute: the
    load of a shared machine changes faster than a bench runs, so a before/after is only fair side
    by side."""
    print(f"base closing the loop (robot profile, all sensors, FollowPath, rate 0, wheels/state and "
          f"lockstep ticks at {tick_rate:g} Hz; {seconds:g} s windows; paths: {', '.join(paths)}):", flush=True)
    trees = [("baseline", baseline_tree), ("this tree", None)] if baseline_tree is not None else [("", None)]
    rows = []
    for k in range(repeat):
        for path in paths:
            for label, tree in trees:
                saved = os.environ.get("PYTHONPATH")
                if tree is not None:      # the other tree's nodes shadow this tree's (the launcher passes the env on)
                    os.environ["PYTHONPATH"] = os.pathsep.join(
                        [str(tree / "src" / p) for p in ("mobi_sim", "mobi_base", "mobi_common")]
                        + ([saved] if saved else []))
                try:
                    load = os.getloadavg()[0]
                    free, lock, waited, cf, cl = loop_pair(seconds, domain, outdir, tick_rate, path)
                finally:
                    if saved is None:
                        os.environ.pop("PYTHONPATH", None)
                    else:
                        os.environ["PYTHONPATH"] = saved
                rows.append((label, k, path, load, free, lock, waited, cf, cl))
                wait_txt = ", ".join(f"{n} {100 * w:.0f} %" for n, w in (waited or {}).items())
                print(f"  {(label + ' ') if label else ''}run {k + 1}, {path}: free running {free:.2f}x, "
                      f"lockstep {lock:.2f}x, ratio {lock / free:.2f}; waited on {wait_txt or '-'} of the wall "
                      f"time; load {load:.1f}", flush=True)
    print(f"\n{'tree':10s} {'run':>3s} {'path':>5s} {'load':>5s} {'free':>7s} {'lockstep':>8s} {'ratio':>6s} "
          f"{'waited':>12s} {'CPU s/sim s free (sim+base)':>28s} {'lockstep (sim+base)':>20s}")
    for label, k, path, load, free, lock, waited, cf, cl in rows:
        wait_txt = ",".join(f"{100 * w:.0f}%" for w in (waited or {}).values())
        print(f"{label or '-':10s} {k + 1:3d} {path:>5s} {load:5.1f} {free:6.2f}x {lock:7.2f}x {lock / free:6.2f} "
              f"{wait_txt:>12s} {cf[0]:>14.4f} + {cf[1]:.4f} {cl[0]:>11.4f} + {cl[1]:.4f}")
    for path in paths:
        mine = [r for r in rows if r[0] != "baseline" and r[2] == path]
        ratios = [r[5] / r[4] for r in mine if r[4] == r[4]]     # a free run that failed has no ratio
        locks = [r[5] for r in mine if r[5] == r[5]] or [float("nan")]
        ratio_txt = (f"{min(ratios):.2f}-{max(ratios):.2f} (target >= 0.7: "
                     f"{'met' if min(ratios) >= 0.7 else 'NOT met'})"
                     if ratios else "not measured (no free run completed)")
        print(f"{path}: lockstep {min(locks):.2f}-{max(locks):.2f}x (target >= 10x: "
              f"{'met' if min(locks) >= 10.0 else 'NOT met'}); lockstep / free running: {ratio_txt}")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print("waited: wall time the sim spent waiting on each participant's answer, per wall second; CPU s per "
          "sim s: per process, what bounds the RTF when each process has a core")


#: places of the default hallway where the all-sensor runs stand: the start (west end, facing the
#: long hall), mid-hall facing the open door of office 105 (doors, recesses, a pillar in view), and
#: in the second hall facing north (the L-turn behind)
POSES = {"start": None, "mid-hall": (12.0, 0.0, 1.5708), "hall 2": (21.0, 6.0, 1.5708)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=6.0, help="wall seconds measured per configuration")
    ap.add_argument("--steps-per-spin", type=int, default=40)
    ap.add_argument("--physics-rate", type=float, default=200.0)
    ap.add_argument("--clock-every", type=int, default=1, help="publish /clock every N physics steps")
    # 215..232 are valid localhost domains that the test harness (pick_domain_id: 1..100) never uses,
    # so a concurrent test session cannot publish a second /clock into the measurement
    ap.add_argument("--domain", type=int, default=215 + os.getpid() % 18)
    ap.add_argument("--only-loop", action="store_true", help="measure only the base closing the loop "
                    "(free running and lockstep)")
    ap.add_argument("--tick-rate", type=float, default=50.0, help="the sim's wheel_state_rate in the loop runs "
                    "[Hz]: the lockstep control period (the trade of control rate against speed)")
    ap.add_argument("--repeat", type=int, default=1, help="loop runs: measure the free-running/lockstep pair "
                    "this many times")
    ap.add_argument("--paths", default="loop,turn", help="loop runs: the paths followed, of loop (Smooth Driver, "
                    "44 m) and turn (in place, 100 rad)")
    ap.add_argument("--baseline-tree", type=Path, default=None, help="loop runs: the root of another checkout "
                    "(e.g. `git worktree add /tmp/old HEAD~3`): its sim, base and mobi_common are measured "
                    "alternately with this tree's, in the same minute")
    args = ap.parse_args()
    outdir = ROOT / "bench" / "out" / "sim_rtf"
    outdir.mkdir(parents=True, exist_ok=True)
    if args.only_loop:
        loop_runs(args.seconds, args.domain, outdir, args.tick_rate, args.repeat, args.baseline_tree,
                  tuple(p for p in args.paths.split(",") if p))
        return 0
    has_base = (ROOT / "src/mobi_base/mobi_base/base_node.py").is_file()
    rows = []
    common = (args.seconds, args.domain, args.steps_per_spin, args.physics_rate, outdir, args.clock_every)
    allsens = "sonar,bumpers,cameras"

    def run(name, *a, **k):
        rtf, cps = measure(*a, **k)
        rows.append((name, rtf, cps))
        print(f"  {name}: {rtf:.2f}x", flush=True)

    print("measuring (each configuration starts its own processes):", flush=True)
    run("sim, rate 1 (baseline)", 1.0, False, *common)
    run("sim alone, rate 0", 0.0, False, *common)
    if has_base:
        run("sim + base, rate 0", 0.0, True, *common)
    target_rows = []
    for where, pose in POSES.items():
        run(f"all sensors, {where}", 0.0, False, *common, devices=allsens, pose=pose)
        target_rows.append(rows[-1])
    run("all sensors, turning", 0.0, False, *common, devices=allsens, spin=0.5)
    target_rows.append(rows[-1])
    if has_base:
        for where in ("start", "mid-hall"):
            run(f"all sensors + base, {where}", 0.0, True, *common, devices=allsens, pose=POSES[where])
            target_rows.append(rows[-1])
    base = rows[0][1]
    load = os.getloadavg()[0]
    print(f"\nsimulator real-time factor (physics {args.physics_rate:g} Hz, steps_per_spin {args.steps_per_spin}, "
          f"clock every {args.clock_every} step(s), {os.cpu_count()} cores, load average {load:.1f}, "
          f"{args.seconds:g} s windows)")
    print(f"{'configuration':30s} {'sim s / wall s':>15s} {'vs baseline':>12s} {'CPU s per sim s':>22s} "
          f"{'CPU-bound RTF':>14s}")
    for name, rtf, cps in rows:
        cpu_txt = " + ".join(f"{c:.4f}" for c in cps)
        bound = 1.0 / max(cps) if cps and max(cps) > 0 else float("nan")
        print(f"{name:30s} {rtf:14.2f}x {rtf / base:11.2f}x {cpu_txt:>22s} {bound:13.1f}x")
    print("CPU s per sim s: per process (sim[, base]); CPU-bound RTF = 1 / the busiest process, what the run")
    print("would reach with a free core per process (the wall figure depends on the other load on the machine)")
    if not has_base:
        print("(mobi_base/base_node.py not found: sim + base not measured)")
    worst = min(target_rows, key=lambda r: r[1])
    print(f"all sensors at rate 0: worst {worst[1]:.2f}x ({worst[0]}), best {max(r[1] for r in target_rows):.2f}x; "
          f"target >= 10x (issue 3): {'met' if worst[1] >= 10.0 else 'NOT met'}")
    ref = rows[1][1]
    print(f"the machine's own speed varies (this 2-core machine: the no-device sim alone read 66x-146x on one "
          f"day); here {ref:.1f}x, and the worst all-sensor run is {worst[1] / ref:.3f} of it (0.14-0.16 seen)")
    print("target >= 20x for sim + base at rate 0 without sensors (issue 2)")
    if has_base:
        print()
        loop_runs(args.seconds, args.domain, outdir, args.tick_rate, args.repeat, args.baseline_tree,
                  tuple(p for p in args.paths.split(",") if p))
    print(f"node logs: {outdir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
