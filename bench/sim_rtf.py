#!/usr/bin/env python3
"""Real-time factor of the simulator, as real processes over DDS.

Runs, each in its own ROS domain (localhost only):
  1. baseline: ``sim`` at ``rate 1`` (should read 1.0x: the measurement itself is checked);
  2. ``sim`` alone at ``rate 0`` (as fast as possible);
  3. ``sim`` + ``base`` (if src/mobi_base/mobi_base/base_node.py exists) at ``rate 0``, as two processes:
     the base on sim time subscribes /clock and wheels/state and publishes wheels/command at its
     control rate, i.e. the load of the `robot` profile (the base holds a zero twist).
The sim's own /diagnostics (1 Hz, wall) report its sim time; a probe takes the wall time of
their arrival, so RTF = delta sim time / delta wall time over the window after a warm-up.
Figures are printed as ratios against real time (1x) and against the baseline run of this process.

    python bench/sim_rtf.py [--seconds 6] [--steps-per-spin 4] [--physics-rate 200]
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


def stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


def measure(rate: float, with_base: bool, seconds: float, domain: int, sps: int, physics: float,
            outdir: Path, clock_every: int = 1, devices: str = "none") -> float:
    env = isolated_ros_env(domain)
    os.environ.update(env)   # the probe joins the same domain
    tag = f"rate{rate:g}{'_base' if with_base else ''}_{devices.replace(',', '+')}"
    sim = start("mobi_sim.sim_node", [str(ROOT / "src/mobi_sim/config/sim.yaml")], env, outdir / f"{tag}_sim.log",
                ["-p", f"rate:={float(rate)}", "-p", f"devices:=[{devices}]", "-p", f"steps_per_spin:={sps}",
                 "-p", f"physics_rate:={float(physics)}", "-p", f"clock_every:={clock_every}"])
    procs = [sim]
    if with_base:
        procs.append(start("mobi_base.base_node", [str(ROOT / "src/mobi_base/config/base.yaml")], env,
                           outdir / f"{tag}_base.log", []))
    samples: list[tuple[float, float, list]] = []
    tick = os.sysconf("SC_CLK_TCK")

    def cpu(p: subprocess.Popen) -> float:
        """CPU seconds (user + system) the process has used so far."""
        try:
            f = Path(f"/proc/{p.pid}/stat").read_text().rsplit(")", 1)[1].split()
            return (int(f[11]) + int(f[12])) / tick
        except (OSError, IndexError, ValueError):
            return float("nan")

    probe = Probe("rtf_probe", domain_id=domain)
    try:
        def on_diag(msg):
            for st in msg.status:
                if st.name.startswith("sim:") and st.hardware_id == "/sim":
                    for kv in st.values:
                        if kv.key == "sim_time":
                            samples.append((time.monotonic(), float(kv.value), [cpu(p) for p in procs]))

        probe.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=6.0, help="wall seconds measured per configuration")
    ap.add_argument("--steps-per-spin", type=int, default=20)
    ap.add_argument("--physics-rate", type=float, default=200.0)
    ap.add_argument("--clock-every", type=int, default=1, help="publish /clock every N physics steps")
    # 215..232 are valid localhost domains that the test harness (pick_domain_id: 1..100) never uses,
    # so a concurrent test session cannot publish a second /clock into the measurement
    ap.add_argument("--domain", type=int, default=215 + os.getpid() % 18)
    args = ap.parse_args()
    outdir = ROOT / "bench" / "out" / "sim_rtf"
    outdir.mkdir(parents=True, exist_ok=True)
    has_base = (ROOT / "src/mobi_base/mobi_base/base_node.py").is_file()
    rows = []
    common = (args.seconds, args.domain, args.steps_per_spin, args.physics_rate, outdir, args.clock_every)
    base, base_cpu = measure(1.0, False, *common)
    rows.append(("sim, rate 1 (baseline)", base, base_cpu))
    rows.append(("sim alone, rate 0", *measure(0.0, False, *common)))
    if has_base:
        rows.append(("sim + base, rate 0", *measure(0.0, True, *common)))
        # issue 3: every sensor at its configured rate (sonar ring, bumpers, stereo cameras)
        rows.append(("sim(all sensors)+base", *measure(0.0, True, *common, devices="sonar,bumpers,cameras")))
    load = os.getloadavg()[0]
    print(f"simulator real-time factor (physics {args.physics_rate:g} Hz, steps_per_spin {args.steps_per_spin}, "
          f"clock every {args.clock_every} step(s), {os.cpu_count()} cores, load average {load:.1f}, "
          f"{args.seconds:g} s windows)")
    print(f"{'configuration':24s} {'sim s / wall s':>15s} {'vs baseline':>12s} {'CPU s per sim s':>22s} "
          f"{'CPU-bound RTF':>14s}")
    for name, rtf, cps in rows:
        cpu_txt = " + ".join(f"{c:.4f}" for c in cps)
        bound = 1.0 / max(cps) if cps and max(cps) > 0 else float("nan")
        print(f"{name:24s} {rtf:14.2f}x {rtf / base:11.2f}x {cpu_txt:>22s} {bound:13.1f}x")
    print("CPU s per sim s: per process (sim[, base]); CPU-bound RTF = 1 / the busiest process, what the run")
    print("would reach with a free core per process (the wall figure depends on the other load on the machine)")
    if not has_base:
        print("(mobi_base/base_node.py not found: sim + base not measured)")
    print("targets: >= 20x for sim + base at rate 0 (issue 2); >= 10x with all sensors (issue 3)")
    print(f"node logs: {outdir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
