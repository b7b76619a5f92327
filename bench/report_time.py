#!/usr/bin/env python3
"""Report time per minute of recorded run: ``mobi report`` against just reading the bag, same process.

On one bag (default: the newest ``runs/demo-*/bag``):
  1. baseline: open the bag and read every message (``Bag.messages()``: the chunks decompressed,
     the payloads handed out, nothing decoded);
  2. the report's reading pass (``mobi_bag.report.read_run``: every message's timing, the header
     stamps from the CDR bytes, the report's topics decoded) — ratio against 1;
  3. the whole report (``make_report``: reading, metrics, the seven figures, report.md and
     metrics.json) — ratio against 1.
Times are CPU seconds of this process (best of ``--repeat``), so a busy machine does not distort the
ratios; wall seconds are printed beside them. "Per minute of run" divides by the bag's duration
(bag time: sim time for a simulated run).

    python bench/report_time.py [BAG] [--repeat 3]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def newest_demo_bag() -> Path | None:
    runs = sorted((ROOT / "runs").glob("demo-*/bag"), key=lambda p: p.stat().st_mtime)
    return runs[-1] if runs else None


def timed(fn, repeat: int):
    """(best CPU s, wall s of that run, result)."""
    best = None
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        r = fn()
        c, w = time.process_time() - c0, time.perf_counter() - w0
        if best is None or c < best[0]:
            best = (c, w, r)
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bag", nargs="?", help="bag directory or .mcap (default: the newest runs/demo-*/bag)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    from mobi_bag.report import make_report, read_run
    from mobi_bag.storage import NS, BagError, open_bag

    bag_path = Path(args.bag) if args.bag else newest_demo_bag()
    if bag_path is None:
        print("bench/report_time.py: no bag given and no runs/demo-*/bag: run scripts/mobi demo first", file=sys.stderr)
        return 2
    try:
        bag = open_bag(bag_path)
    except BagError as e:
        print(f"bench/report_time.py: {e}", file=sys.stderr)
        return 2
    minutes = (bag.end - bag.start) / NS / 60.0 if bag.start is not None else 0.0
    size = sum(f.size for f in bag.files)
    print(f"bag {bag_path}: {bag.message_count} messages, {size / 1e6:.1f} MB, {60 * minutes:.1f} s of recorded run")

    def baseline():
        b = open_bag(bag_path)
        return sum(len(d) for _, _, d in b.messages())

    def reading():
        return read_run(open_bag(bag_path))

    with tempfile.TemporaryDirectory() as tmp:
        def whole():
            return make_report(bag_path, Path(tmp) / "out", progress=False)
        rows = [("1. read every message (baseline)", timed(baseline, args.repeat)),
                ("2. the report's reading pass", timed(reading, args.repeat)),
                ("3. the whole report (7 figures)", timed(whole, args.repeat))]
    base = rows[0][1][0]
    print(f"{'':36s} {'CPU s':>7s} {'wall s':>7s} {'x baseline':>10s} {'CPU s / min of run':>19s}")
    for name, (c, w, _r) in rows:
        per_min = c / minutes if minutes > 0 else float("nan")
        print(f"{name:36s} {c:7.2f} {w:7.2f} {c / base:10.1f} {per_min:19.2f}")
    total = rows[2][1][0]
    print(f"report time per minute of recorded run: {total / minutes:.2f} CPU s "
          f"({total / base:.1f}x reading the bag; {60 * minutes / total:.0f}x faster than the run)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
