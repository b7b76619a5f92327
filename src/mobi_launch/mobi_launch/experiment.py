"""`mobi experiment NAME`: long, many-seed measurements that write metrics and figures.

Experiments:

``loop_seeds``  the odometry loop (``mobi loop``, its defaults: lockstep at rate 0, the default hallway)
                for each seed: exit code, every corner's odometry error against the truth, its
                1-sigma and NEES. Writes ``metrics.json`` and ``loop_seeds.png`` (the error at
                each corner and the 1-sigma the base reported, per seed; the NEES against the
                chi-square(3) band) into the output directory, and prints one line per seed as
                it goes. Exit code 0 when every seed's demo exited 0.

    mobi experiment loop_seeds [--seeds 1-10] [--out DIR]

``sonar_features``  the sonar interpreter (mobi_sonar.features) on seeded rotational scans (72 x 5
                deg, 5 readings per step, the simulator's echo physics) at one random stop per
                seed in each of the default hallway, a T-junction with deeper door recesses and a
                room of posts, scored against the simulator's truth labels: wall lines (angle,
                offset, NEES), corners (precision, recall, position), specular / multipath flags,
                free space. Writes ``metrics.json``, ``sonar_features.png`` and one Fig 7 replica
                per world; then the same with a second stop 1 m away whose scan is combined with the
                first (``two_views`` in the metrics). Exit code 0 when it ran (the numbers are the result).

    mobi experiment sonar_features [--seeds 1-50] [--out DIR]

``fig11``       the world model (mobi_worldmodel.fig11): 8 stops along a hallway, stereo at several
                head pans, correspondence, the pairwise / full / batch merges against truth.
                Writes per-seed JSON, ``metrics.json``, Fig 11, Fig 10 and Fig 4 (docs/worldmodel.md).

    mobi experiment fig11 [--seeds 1-50] [--out DIR] [--world FILE]

``two_hosts``   the mission (planner/go_to office_105, the demo's mission code) across two network
                namespaces joined by a veth radio link with random packet loss (mobi_launch.two_hosts):
                per seed and loss level, arrived, goal-pose error, mission sim and wall time, every
                reliable topic's delivery on both sides. Writes ``metrics.json`` and ``two_hosts.png``
                (docs/two_hosts.md). Needs root.

    mobi experiment two_hosts [--seeds 1-5] [--loss 30] [--out DIR]
"""
from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path

EXPERIMENTS = {"loop_seeds": "the odometry loop for each seed: exit codes, corner errors, NEES (metrics + figure)",
               "sonar_features": "sonar interpretation on seeded scans of three worlds against truth (metrics + figures)",
               "fig11": "the world model's Fig 11: 8 stops, stereo, correspondence, pairwise / full / batch merge against truth",
               "missions": "the mission (mobi demo) over worlds, goals, seeds, merge / odometry; hierarchy against truth "
                           "(missions --help, docs/missions.md)",
               "crash": "the mission with each offboard node killed (SIGKILL) part-way: restarts, restored "
                        "snapshot, frames kept (crash --help)",
               "two_hosts": "the mission across two network namespaces over a lossy veth link, per seed and loss "
                            "(two_hosts --help, docs/two_hosts.md)"}

_CORNER = re.compile(r"corner (\d): odom \(\s*([-\d.]+),\s*([-\d.]+),\s*([-\d.]+) deg\)\s+truth \(\s*([-\d.]+),"
                     r"\s*([-\d.]+),\s*([-\d.]+) deg\)\s+error \(\s*([-\d.]+) cm,\s*([-\d.]+) cm,\s*([-\d.]+) deg\)"
                     r"\s+1-sigma \(\s*([\d.]+) cm,\s*([\d.]+) cm,\s*([\d.]+) deg\)\s+NEES\s+([\d.]+)")


def parse_seeds(text: str) -> list[int]:
    """``1-10`` or ``1,3,5`` or ``4`` -> the seeds; ValueError names the problem."""
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not m:
            raise ValueError(f"--seeds {text!r}: expected N, N-M or a comma list of them")
        a, b = int(m.group(1)), int(m.group(2) or m.group(1))
        if b < a:
            raise ValueError(f"--seeds {text!r}: {a}-{b} is empty")
        out.extend(range(a, b + 1))
    return out


def parse_corners(out: str) -> list[dict]:
    rows = []
    for m in _CORNER.finditer(out):
        v = [float(x) for x in m.groups()[1:]]
        rows.append({"corner": int(m.group(1)), "odom": v[0:3], "truth": v[3:6],
                     "error_cm_cm_deg": v[6:9], "sigma_cm_cm_deg": v[9:12], "nees": v[12]})
    return rows


def loop_seeds(seeds: list[int], out: Path, extra: list[str]) -> int:
    out.mkdir(parents=True, exist_ok=True)
    results = []
    t0 = time.monotonic()
    for i, seed in enumerate(seeds):
        run_dir = out / f"seed{seed}"
        t = time.monotonic()
        proc = subprocess.run([sys.executable, "-m", "mobi_launch.cli", "loop", "--seed", str(seed),
                               "--run-dir", str(run_dir), *extra], capture_output=True, text=True)
        (out / f"seed{seed}.log").write_text(proc.stdout + proc.stderr)
        corners = parse_corners(proc.stdout)
        why = next((ln for ln in proc.stdout.splitlines() if "ended with outcome" in ln or "exited early" in ln), "")
        results.append({"seed": seed, "exit": proc.returncode, "corners": corners, "why": why,
                        "wall_s": round(time.monotonic() - t, 2)})
        nees = [c["nees"] for c in corners]
        print(f"[experiment] {i + 1}/{len(seeds)} seed {seed}: exit {proc.returncode}, {len(corners)} corners"
              + (f", worst cross-track error {max(abs(c['error_cm_cm_deg'][1]) for c in corners):.1f} cm, "
                 f"mean NEES {sum(nees) / len(nees):.2f}" if corners else "")
              + (f" ({why.strip()})" if why else "") + f" [{time.monotonic() - t:.0f} s]", flush=True)
    passed = sum(r["exit"] == 0 for r in results)
    all_nees = [c["nees"] for r in results for c in r["corners"]]
    summary = {"experiment": "loop_seeds", "seeds": seeds, "passed": passed, "failed": len(seeds) - passed,
               "mean_nees": (sum(all_nees) / len(all_nees)) if all_nees else None,
               "wall_s": round(time.monotonic() - t0, 1), "runs": results}
    (out / "metrics.json").write_text(json.dumps(summary, indent=2))
    figure = _figure(results, out / "loop_seeds.png")
    print(f"[experiment] loop_seeds: {passed}/{len(seeds)} exited 0; mean NEES over "
          f"{len(all_nees)} corners {summary['mean_nees'] if all_nees else float('nan'):.2f} (3 dof: about 3)")
    print(f"[experiment] metrics {out / 'metrics.json'}; figure {figure}")
    return 0 if passed == len(seeds) else 1


def sonar_features(seeds: list[int], out: Path) -> int:
    from mobi_sonar.evaluation import evaluate, figures

    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()

    def progress(i, n, world, seed):
        print(f"[experiment] scan {i}/{n}: {world} seed {seed} ({time.monotonic() - t0:.0f} s)", flush=True)

    metrics, rows = evaluate(seeds, progress=progress, keep_rows=True)
    print("[experiment] the same stops again, each scored after a second stop 1 m away (two viewpoints)", flush=True)
    metrics["two_views"] = evaluate(seeds, progress=progress, two_views=True)
    metrics["two_views"].pop("per_scan", None)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    paths = figures(metrics, rows, out)
    ln, c, sp = metrics["lines"], metrics["corners"], metrics["specular"]
    print(f"[experiment] walls: {ln['matched']} matched, angle error median {ln['angle_err_deg_median_over_scans']:.2f} deg, "
          f"offset {100 * ln['offset_err_m_median_over_scans']:.2f} cm (median over scans), NEES mean "
          f"{ln['nees_mean']:.2f} (95 % band {ln['nees_band_95'][0]:.2f}-{ln['nees_band_95'][1]:.2f})")
    print(f"[experiment] corners: precision {c['precision']:.3f}, recall {c['recall']:.3f} "
          f"({c['recall_within_3m']:.3f} within 3 m), position error median {100 * c['position_err_m_median']:.1f} cm")
    c2, a2 = metrics["two_views"]["corners"], metrics["two_views"]["alone"]
    sp2 = metrics["two_views"]["specular"]
    print(f"[experiment] second stops alone: corner precision {a2['corners']['precision']:.3f}, recall within 3 m "
          f"{a2['corners']['recall_within_3m']:.3f}; specular precision {a2['specular']['precision']:.3f}, recall "
          f"{a2['specular']['recall']:.3f}; with the first stop's walls: specular precision {sp2['precision']:.3f}, "
          f"recall {sp2['recall']:.3f}")
    print(f"[experiment] corners with a second viewpoint: precision {c2['precision']:.3f}, recall {c2['recall']:.3f} "
          f"({c2['recall_within_3m']:.3f} within 3 m), position error median {100 * c2['position_err_m_median']:.1f} cm, "
          f"NEES mean {c2['nees_mean']:.2f}")
    print(f"[experiment] specular: precision {sp['precision']:.3f}, recall {sp['recall']:.3f}; free space: deepest "
          f"wall {100 * metrics['free_space']['max_intrusion_m']:.1f} cm inside")
    print(f"[experiment] wrote {out / 'metrics.json'} and {', '.join(str(p) for p in paths)} "
          f"in {time.monotonic() - t0:.0f} s")
    return 0


def _figure(results: list[dict], path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from scipy.stats import chi2

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    for r in results:
        c = r["corners"]
        if not c:
            continue
        k = [x["corner"] for x in c]
        ax.plot(k, [x["error_cm_cm_deg"][1] for x in c], "o-", alpha=0.7, label=f"seed {r['seed']}")
    sig = next((r["corners"] for r in results if r["corners"]), [])
    if sig:
        k = [x["corner"] for x in sig]
        s = np.array([x["sigma_cm_cm_deg"][1] for x in sig])
        ax.fill_between(k, -2 * s, 2 * s, color="0.85", label="±2σ reported")
    ax.set_xlabel("corner")
    ax.set_ylabel("lateral odometry error [cm]")
    ax.set_title("odometry − truth at each corner")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, ncol=2)
    nees = [x["nees"] for r in results for x in r["corners"]]
    if nees:
        bx.hist(nees, bins=12, color="tab:blue", alpha=0.7)
        lo, hi = chi2.ppf([0.025, 0.975], 3)
        bx.axvline(lo, color="k", ls="--")
        bx.axvline(hi, color="k", ls="--", label="χ²(3) 95 %")
        bx.legend()
    bx.set_xlabel("NEES per corner")
    bx.set_title(f"{sum(r['exit'] == 0 for r in results)}/{len(results)} runs completed")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["missions"]:                 # its own options (--worlds, --goals, --modes)
        from mobi_launch.missions import main as missions_main
        return missions_main(argv[1:])
    if argv[:1] == ["crash"]:                    # its own options (--nodes, --after, --delay)
        from mobi_launch.crash import main as crash_main
        return crash_main(argv[1:])
    if argv[:1] == ["two_hosts"]:                # its own options (--seeds, --loss, --goal)
        from mobi_launch.two_hosts import experiment_main
        return experiment_main(argv[1:])
    ap = argparse.ArgumentParser(prog="mobi experiment", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("name", choices=sorted(EXPERIMENTS), help="the experiment")
    ap.add_argument("--seeds", default="1-10", help="seeds: N, N-M or a comma list (default 1-10)")
    ap.add_argument("--out", default=None, help="output directory (default runs/experiment-<name>-<time>)")
    ap.add_argument("--no-record", action="store_true", help="do not record a bag per run")
    ap.add_argument("--world", default=None, help="fig11: world file (default: the shipped hallway)")
    args = ap.parse_args(argv)
    try:
        seeds = parse_seeds(args.seeds)
    except ValueError as e:
        ap.error(str(e))
    out = Path(args.out or Path("runs") / time.strftime(f"experiment-{args.name}-%Y%m%d-%H%M%S")).resolve()
    print(f"[experiment] {args.name}: seeds {seeds}; writing to {out}", flush=True)
    if args.name == "sonar_features":
        return sonar_features(seeds, out)
    if args.name == "fig11":
        from mobi_worldmodel.fig11 import run as fig11_run
        return fig11_run(seeds, out, args.world)
    return loop_seeds(seeds, out, ["--no-record"] if args.no_record else [])


if __name__ == "__main__":
    sys.exit(main())
