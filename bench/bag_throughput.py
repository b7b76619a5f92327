#!/usr/bin/env python3
"""Bag recording throughput and recorder CPU, against a bare rosbags Writer in the same run.

Figures on the same pre-serialized messages (two 640x480 mono8 camera streams and a
small JointState stream, interleaved 1 image pair : 10 small):
  1. baseline: ``rosbags.rosbag2.Writer`` (version 9, MCAP), bare ``write()`` calls to a temp dir;
  2. ``mobi_bag.storage.BagWriter`` (the recorder's storage layer: chunk CRCs, flushes, splits)
     on the same bytes — ratio against 1;
  3. the live recorder: ``python -m mobi_bag.record`` as its own process, fed over DDS by a
     publisher in this process as fast as reliable delivery allows; throughput = recorded bytes /
     (last - first receive stamp in the bag); it must also keep every message — ratio against 1;
  4. the same run per CPU second of the recorder process (all its threads, DDS included).
1 and 2 are CPU seconds of this process (best of ``--repeat``), so a loaded machine does not
distort their ratio.
Then the recorder's CPU (user + system, /proc) while the demo's streams run at their rates for a
few seconds (/clock 200 Hz, wheels/state 50, wheels/command 100, odom 50, sim/ground_truth 50,
pan_tilt/state 20, sonar/range 24, two camera images + camera_info at 1 Hz): percent of one core.

    python bench/bag_throughput.py [--frames 200] [--cpu-seconds 5] [--compression none|zstd]
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import rclpy
from nav_msgs.msg import Odometry
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState, Range

from mobi_bag.storage import BagWriter, open_bag
from mobi_common.testing import Probe, isolated_ros_env

MB = 1e6
#: deep enough to hold the whole burst: a keep-last writer must not overwrite unacknowledged samples
QOS = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)


def make_messages(frames: int):
    """[(topic, type, cdr)] : per frame two images and ten JointStates."""
    import numpy as np
    rng = np.random.default_rng(0)
    pixels = rng.integers(0, 256, size=(480, 640), dtype=np.uint8).tobytes()
    out = []
    for i in range(frames):
        for side in ("left", "right"):
            m = Image(height=480, width=640, encoding="mono8", step=640)
            m.header.frame_id = f"camera_{side}"
            m.header.stamp.sec = i
            m.data = i.to_bytes(4, "little") + pixels[4:]
            out.append((f"/stereo/{side}/image_raw", "sensor_msgs/msg/Image", m))
        for k in range(10):
            js = JointState(name=["wheel_0", "wheel_1", "wheel_2"], position=[0.1 * k, 0.2, 0.3],
                            velocity=[1.0, 2.0, 3.0])
            js.header.stamp.sec, js.header.stamp.nanosec = i, k * 1000
            out.append(("/wheels/state", "sensor_msgs/msg/JointState", js))
    return [(t, ty, m, serialize_message(m)) for t, ty, m in out]


def bare_rosbags(msgs, path: Path, compression: str) -> float:
    store = get_typestore(Stores.ROS2_JAZZY)
    t0 = time.process_time()
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if compression == "zstd":
        w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    w.open()
    conns = {}
    for i, (topic, typ, _m, data) in enumerate(msgs):
        if topic not in conns:
            conns[topic] = w.add_connection(topic, typ, typestore=store)
        w.write(conns[topic], 1_000_000_000 + i * 1000, data)
    w.close()
    return time.process_time() - t0


def mobi_writer(msgs, path: Path, compression: str) -> float:
    t0 = time.process_time()
    with BagWriter(path, compression=compression) as w:
        hs = {}
        for i, (topic, typ, _m, data) in enumerate(msgs):
            if topic not in hs:
                hs[topic] = w.add_topic(topic, typ)
            w.write(hs[topic], 1_000_000_000 + i * 1000, data)
    return time.process_time() - t0


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def live_recorder(msgs, tmp: Path, compression: str, env: dict) -> tuple[float, int, int, int]:
    """(seconds between first and last receive stamp, recorded messages, recorded bytes, sent)."""
    bag = tmp / "live"
    rec = subprocess.Popen([sys.executable, "-m", "mobi_bag.record", "-o", str(bag), "-e", "^/(stereo|wheels)/",
                            "--compression", compression], env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    probe = Probe("bench_pub")
    try:
        pubs = {}
        for topic, _typ, m, _d in msgs:
            if topic not in pubs:
                pubs[topic] = probe.node.create_publisher(type(m), topic, QOS)
        probe.wait_for(lambda: all(p.get_subscription_count() >= 1 for p in pubs.values()), 30.0,
                       "recorder subscribed")
        c0 = cpu_seconds(rec.pid)
        for topic, _typ, m, _d in msgs:
            pubs[topic].publish(m)
        for p in pubs.values():
            p.wait_for_all_acked(rclpy.duration.Duration(seconds=30))
        probe.wait_for(lambda: _recorded(bag) >= len(msgs), 30.0, "recorder wrote everything")
        cpu = cpu_seconds(rec.pid) - c0
    finally:
        rec.send_signal(signal.SIGINT)
        out, err = rec.communicate(timeout=60)
        probe.close()
    b = open_bag(bag)
    n = b.message_count
    nbytes = sum(t.nbytes for t in b.topics.values())
    return (b.end - b.start) / 1e9, n, nbytes, len(msgs), cpu


def _recorded(bag: Path) -> int:
    """Messages in the bag's closed chunks so far (the recorder closes one every 0.5 s)."""
    from mobi_bag.mcap_io import scan_mcap
    return sum(sum(c.counts.values()) for f in bag.glob("*.mcap") for c in scan_mcap(f).chunks)


def demo_rates_cpu(seconds: float, tmp: Path, env: dict) -> tuple[float, float, int]:
    """(recorder CPU seconds, wall seconds, messages recorded) at the demo's stream rates."""
    import numpy as np
    bag = tmp / "demo"
    rec = subprocess.Popen([sys.executable, "-m", "mobi_bag.record", "-o", str(bag)], env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    probe = Probe("bench_demo")
    node = probe.node
    pixels = np.random.default_rng(1).integers(0, 256, size=(480, 640), dtype=np.uint8).tobytes()
    streams = [  # topic, class, rate [Hz], factory
        ("/clock", Clock, 200.0, lambda: Clock()),
        ("wheels/state", JointState, 50.0, lambda: JointState(name=["wheel_0", "wheel_1", "wheel_2"],
                                                               position=[0.0] * 3, velocity=[0.0] * 3)),
        ("wheels/command", JointState, 100.0, lambda: JointState(name=["wheel_0", "wheel_1", "wheel_2"],
                                                                 velocity=[0.0] * 3)),
        ("odom", Odometry, 50.0, Odometry),
        ("sim/ground_truth", Odometry, 50.0, Odometry),
        ("pan_tilt/state", JointState, 20.0, lambda: JointState(name=["pan", "tilt"], position=[0.0, 0.0])),
        ("sonar/range", Range, 24.0, Range),
        ("stereo/left/image_raw", Image, 1.0, lambda: Image(height=480, width=640, encoding="mono8",
                                                            step=640, data=pixels)),
        ("stereo/right/image_raw", Image, 1.0, lambda: Image(height=480, width=640, encoding="mono8",
                                                             step=640, data=pixels)),
        ("stereo/left/camera_info", CameraInfo, 1.0, CameraInfo),
        ("stereo/right/camera_info", CameraInfo, 1.0, CameraInfo),
    ]
    try:
        pubs = [(node.create_publisher(cls, topic, QOS), rate, make) for topic, cls, rate, make in streams]
        probe.wait_for(lambda: all(p.get_subscription_count() >= 1 for p, _, _ in pubs), 30.0, "recorder subscribed")
        prepared = [(p, rate, make()) for p, rate, make in pubs]
        timers = [node.create_timer(1.0 / rate, (lambda p=p, m=m: p.publish(m))) for p, rate, m in prepared]
        c0, w0 = cpu_seconds(rec.pid), time.monotonic()
        probe.wait_for(lambda: time.monotonic() - w0 >= seconds, seconds + 5, "demo window")
        c1, w1 = cpu_seconds(rec.pid), time.monotonic()
        for t in timers:
            t.cancel()
    finally:
        rec.send_signal(signal.SIGINT)
        rec.communicate(timeout=60)
        probe.close()
    return c1 - c0, w1 - w0, open_bag(bag).message_count


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--cpu-seconds", type=float, default=5.0)
    ap.add_argument("--compression", choices=["none", "zstd"], default="none")
    ap.add_argument("--repeat", type=int, default=3, help="best of N for the in-process writers")
    a = ap.parse_args()
    env = isolated_ros_env(90 + os.getpid() % 10)
    os.environ.update(env)
    msgs = make_messages(a.frames)
    total = sum(len(m[3]) for m in msgs)
    n = len(msgs)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        t_bare = t_mobi = float("inf")
        for k in range(a.repeat):  # interleaved, best of N: the machine is shared
            t_bare = min(t_bare, bare_rosbags(msgs, tmp / f"bare{k}", a.compression))
            t_mobi = min(t_mobi, mobi_writer(msgs, tmp / f"mobi{k}", a.compression))
        span, n_rec, b_rec, sent, rec_cpu = live_recorder(msgs, tmp, a.compression, env)
        cpu, wall, n_demo = demo_rates_cpu(a.cpu_seconds, tmp, env)

    def fig(name, sec, count, nbytes):
        return f"{name:<34} {nbytes / MB / sec:9.1f} MB/s {count / sec:10.0f} msg/s"

    print(f"{n} messages, {total / MB:.1f} MB ({a.frames} image pairs of 640x480 + {10 * a.frames} JointState), "
          f"compression {a.compression}")
    print("figures per CPU second of the writing process (1, 2: best of --repeat; 4: recorder process);"
          " 3 is wall clock")
    print(fig("1 bare rosbags Writer (baseline)", t_bare, n, total))
    print(fig("2 mobi_bag BagWriter", t_mobi, n, total) + f"   ratio {t_bare / t_mobi:.2f}x baseline")
    print(fig("3 live recorder over DDS", span, n_rec, b_rec) +
          f"   ratio {(b_rec / span) / (total / t_bare):.2f}x baseline; kept {n_rec}/{sent}")
    print(fig("4 live recorder per CPU second", rec_cpu, n_rec, b_rec) +
          f"   ratio {(b_rec / rec_cpu) / (total / t_bare):.2f}x baseline "
          f"({1e6 * rec_cpu / n_rec:.0f} us CPU per message)")
    print(f"recorder CPU at demo rates: {100 * cpu / wall:.1f} % of one core over {wall:.1f} s "
          f"({n_demo} messages recorded)")
    return 0 if n_rec == sent else 1


if __name__ == "__main__":
    rclpy.init()  # noqa: the probes use their own contexts; this one serves Duration only
    try:
        sys.exit(main())
    finally:
        rclpy.try_shutdown()
