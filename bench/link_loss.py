#!/usr/bin/env python3
"""Mission time and pose error across a lossy radio link, at 0 %, 10 % and 30 % loss, in one run.

Each level is the two-host mission of ``mobi_launch.two_hosts`` (docs/two_hosts.md): the onboard
profile (sim, base) in one network namespace, the offboard profile (stereo, sonar, bumpers, world
model, planner) in another, joined by a veth pair that nftables makes drop the given percentage of
packets each way; the demo's mission (planner/go_to office_105) runs offboard. Per level it prints
the mission's sim time (first to last motion of the true pose), its wall time (go_to sent to
result), the final pose's error to the room's goal pose (truth) and the filtered pose's error to
the truth, each as a ratio against the 0 % run of this same invocation (the baseline), and whether
every reliable topic was delivered. Needs root (namespaces, nftables).

    python bench/link_loss.py [--levels 0,10,30] [--seed 1] [--goal office_105] [--out DIR]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

TOP = Path(__file__).resolve().parents[1]


def ratio(x, base):
    if x is None or base in (None, 0):
        return "   -  "
    return f"{x / base:6.2f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--levels", default="0,10,30", help="loss levels [%%] (the first is the baseline)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--goal", default="office_105")
    ap.add_argument("--timeout", type=float, default=900.0, help="wall-clock limit per mission [s]")
    ap.add_argument("--out", default=None, help="output directory (default bench/out/link_loss-<time>)")
    args = ap.parse_args(argv)
    from mobi_launch import netns
    from mobi_launch.two_hosts import run_mission, summary_line

    why = netns.available()
    if why:
        print(f"link_loss: cannot run: {why}", file=sys.stderr)
        return 2
    levels = [float(x) for x in args.levels.split(",")]
    out = Path(args.out or TOP / "bench" / "out" / time.strftime("link_loss-%Y%m%d-%H%M%S")).resolve()
    runs = []
    for lv in levels:
        print(f"[link_loss] loss {lv:g} % ...", flush=True)
        r = run_mission(out / f"loss{lv:g}", loss=lv, seed=args.seed, goal=args.goal, timeout=args.timeout)
        runs.append(r)
        print(f"[link_loss] {summary_line(r)} [{r['wall_s']:.0f} s]", flush=True)
    (out / "link_loss.json").write_text(json.dumps(runs, indent=2))
    b = runs[0]
    print(f"\nmission across the link, seed {args.seed}, ratios against the {levels[0]:g} % run of this invocation")
    print(f"{'loss':>5} {'arrived':>8} {'sim s':>7} {'ratio':>6} {'wall s':>7} {'ratio':>6} {'goal cm':>8} {'ratio':>6} "
          f"{'filt cm':>8} {'ratio':>6}  delivered")
    for r in runs:
        dl = r.get("delivery") or {}
        print(f"{r['loss_pct']:5g} {('yes' if r['success'] else 'NO'):>8} "
              f"{(r.get('mission_sim_s') or float('nan')):7.1f} {ratio(r.get('mission_sim_s'), b.get('mission_sim_s'))} "
              f"{(r.get('mission_wall_s') or float('nan')):7.1f} {ratio(r.get('mission_wall_s'), b.get('mission_wall_s'))} "
              f"{(r.get('goal_err_cm') if r.get('goal_err_cm') is not None else float('nan')):8.1f} "
              f"{ratio(r.get('goal_err_cm'), b.get('goal_err_cm'))} "
              f"{(r.get('filtered_err_cm') if r.get('filtered_err_cm') is not None else float('nan')):8.1f} "
              f"{ratio(r.get('filtered_err_cm'), b.get('filtered_err_cm'))}  "
              + (("every-sample streams whole" if not dl.get("undelivered_every_sample")
                  else f"NOT: {'; '.join(dl['undelivered_every_sample'][:3])}")
                 + f"; {len(dl.get('undelivered', []))} other topic/side pairs with samples a recorder missed"
                 if dl else "no bags"))
    print(f"\nresults {out / 'link_loss.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
