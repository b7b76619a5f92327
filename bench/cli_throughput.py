#!/usr/bin/env python3
"""Do ``mobi topic echo`` and ``hz`` keep up with the stack's highest-rate topics at ``--rate 0``?

Starts the ``sim`` profile (sim, base, stereo) at rate 0 through the real launcher on a domain of
its own, then runs each tool on ``/clock`` and ``/wheels/state`` for ``--seconds`` of wall time:

* ``echo``: every message it printed carries its sim time (``clock`` / ``header.stamp``); the
  simulator published one per period between the first and the last of them, so
  handled / published = printed / (span / period + 1).
* ``hz``: its last average rate over an unbounded window against the topic's nominal sim-time rate
  (a dropped message lowers the count over the same span).

The tools write to a file (a pipe nobody reads would stall them and, through the reliable writers,
the lockstep simulator). Prints messages per second handled and published, and their ratio.
Lockstep (the default): /clock goes out once per wheels/state tick (50 Hz of sim time);
``--no-lockstep``: /clock every physics step (200 Hz).

    python bench/cli_throughput.py [--seconds 10] [--domain 90] [--no-lockstep]
"""
from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from mobi_launch.harness import LaunchedRun


def run_tool(domain: int, args: list[str], seconds: float, out: Path) -> tuple[str, float]:
    with open(out, "w") as fh:
        p = subprocess.Popen([sys.executable, "-m", "mobi_cli.topic", *args, "--domain", str(domain)],
                             stdout=fh, stderr=subprocess.DEVNULL)
        t0 = time.monotonic()
        try:
            p.wait(seconds)
        except subprocess.TimeoutExpired:
            p.send_signal(signal.SIGINT)
            p.wait(10.0)
        wall = time.monotonic() - t0
    return out.read_text(), wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--domain", type=int, default=90)
    ap.add_argument("--no-lockstep", action="store_true")
    a = ap.parse_args()
    clock_period = 0.005 if a.no_lockstep else 0.02
    topics = {"/clock": clock_period, "/wheels/state": 0.02}
    tmp = Path(tempfile.mkdtemp(prefix="cli_throughput_"))
    extra = ["--no-lockstep"] if a.no_lockstep else []
    run = LaunchedRun("sim", tmp / "run", ["--domain", str(a.domain), "--rate", "0", *extra]).start()
    try:
        run.wait_started(60.0)
        for topic, period in topics.items():
            text, wall = run_tool(a.domain, ["echo", topic], a.seconds, tmp / "echo.txt")
            loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
            docs = [yaml.load(d, Loader=loader) for d in text.split("---\n") if d.strip()]
            st = [d["clock"] if "clock" in d else d["header"]["stamp"] for d in docs]
            ts = [s["sec"] + 1e-9 * s["nanosec"] for s in st]
            if len(ts) < 2:
                print(f"echo {topic}: {len(ts)} message(s) in {wall:.1f} s")
                continue
            published = round((ts[-1] - ts[0]) / period) + 1
            print(f"echo {topic}: {len(ts)} handled / {published} published = {len(ts) / published:.4f} "
                  f"({(ts[-1] - ts[0]):.1f} s of sim time, about {published / wall:.0f} msg/s of wall time)")
            text, wall = run_tool(a.domain, ["hz", topic, "--window", "1000000"], a.seconds, tmp / "hz.txt")
            rates = [float(ln.split(": ")[1]) for ln in text.splitlines() if ln.startswith("average rate: ")]
            windows = [ln.rsplit("window: ", 1)[1] for ln in text.splitlines() if "window: " in ln]
            if rates:
                nominal = 1.0 / period
                print(f"hz {topic}: {rates[-1]:.3f} Hz of {nominal:g} nominal = {rates[-1] / nominal:.4f} "
                      f"({windows[-1]} messages; {text.splitlines()[0]})")
            else:
                print(f"hz {topic}: no report")
    finally:
        run.stop(40.0)
        run.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
