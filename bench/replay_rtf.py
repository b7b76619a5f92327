#!/usr/bin/env python3
"""Offboard replay speed (issue 14 part 5; docs/replay.md): a recorded run's robot side replayed into
fresh stereo, sonar and worldmodel nodes in lockstep, against the run's own length.

The baseline is the recorded run itself: its sim seconds (the span the replay plays) against the
replay's wall seconds, both taken by the replay in this command, gives the real-time factor (target:
>= 5x). Also printed: the wall time with reading the bag and starting the nodes, the load average
beside it (the replay shares the machine), and whether the map came out the same (it must).

    python bench/replay_rtf.py [BAG] [--repeat 1]

BAG defaults to the newest ``runs/**/bag`` that holds ``/worldmodel/new_frame`` (a demo from
after that topic was added); the tests check correctness, not this speed.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def newest_replayable() -> Path | None:
    for bag in sorted((ROOT / "runs").glob("**/bag"), key=lambda p: p.stat().st_mtime, reverse=True):
        meta = bag / "metadata.yaml"
        if meta.is_file() and "/worldmodel/new_frame" in meta.read_text(errors="replace"):
            return bag
    return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bag", nargs="?", default=None)
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args(argv)
    bag = Path(args.bag) if args.bag else newest_replayable()
    if bag is None or not bag.exists():
        print("bench/replay_rtf.py: no bag given and no runs/**/bag with /worldmodel/new_frame; "
              "run `scripts/mobi demo` first", file=sys.stderr)
        return 2
    from mobi_bag.replay_offboard import BagError, replay
    rows = []
    for k in range(max(1, args.repeat)):
        with tempfile.TemporaryDirectory(prefix="replay-bench-") as out:
            try:
                rep = replay(str(bag), out, log=lambda *a, **kw: None)
            except BagError as e:
                print(f"bench/replay_rtf.py: {e}", file=sys.stderr)
                return 2
        load = os.getloadavg()[0]
        rows.append((rep.get("sim_s", float("nan")), rep.get("wall_s", float("nan")), rep.get("total_wall_s", float("nan")),
                     rep.get("real_time_factor", float("nan")), rep["equal"], load))
        print(f"run {k + 1}: {rows[-1][0]:.1f} s of run replayed in {rows[-1][1]:.1f} s wall "
              f"(real-time factor {rows[-1][3]:.1f}x; {rows[-1][2]:.1f} s with reading the bag and starting the nodes; "
              f"load average {load:.1f}); map {'the same' if rows[-1][4] else 'DIFFERENT'}", flush=True)
    best = max(r[3] for r in rows)
    print(f"replay of {bag}: best real-time factor {best:.1f}x (target >= 5x: {'met' if best >= 5.0 else 'NOT met'}); "
          f"every map the same: {all(r[4] for r in rows)}")
    return 0 if all(r[4] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
