"""Benchmark: Mobi's vertical-edge stereo against OpenCV StereoSGBM on the same 640x480 pairs.

For views of the default hallway rendered by the simulator (level head, seeded noise), both
methods run on the same pair in the same process:
* time per pair (best of ``--repeat`` runs each, so other load on the machine counts least);
* depth error at the truth verticals: ours = the matched edge's triangulated depth; SGBM = the
  median of its valid disparities in the three columns around the true column over the rows of
  the edge, with the same disparity range (depths from min_depth on: numDisparities = 304 for
  0.5 m); also a variant generous to SGBM that picks, per row, the column nearest the true
  disparity (the correct side of a depth step, which a user of the map could not know).
Compared over the truth edges within ``--max-range`` both methods give a depth for.
Also saves the paper's Fig 9 for the robot's start pose as bench/out/fig9_stereo_ellipses.png.

    python bench/stereo_vs_sgbm.py [--views 10] [--repeat 5]
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

from mobi_common.description import load_robot
from mobi_sim.camera_model import RenderSettings, Rig, Scene, map_to_base, render_pair, truth_verticals
from mobi_sim.world import default_world_path, load_world
from mobi_stereo.figures import fig9
from mobi_stereo.pipeline import CameraModel, StereoSettings, process_pair


def best_time(fn, repeat: int) -> float:
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return min(ts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--views", type=int, default=10)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--max-range", type=float, default=10.0)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "out"))
    a = ap.parse_args()

    world = load_world(default_world_path())
    scene = Scene.from_world(world)
    rig = Rig.from_description(load_robot())
    cam = CameraModel(rig.f, rig.cx, rig.cy, rig.width, rig.height, rig.baseline)
    settings = StereoSettings()
    st = RenderSettings()
    d, f = rig.d, rig.f
    dmax = 2 * d * f / settings.min_depth
    ndisp = int(np.ceil(dmax / 16.0)) * 16
    bs = 5
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=ndisp, blockSize=bs, P1=8 * bs * bs,
                                 P2=32 * bs * bs, uniquenessRatio=10, speckleWindowSize=100, speckleRange=2)

    t_ours, t_sgbm = [], []
    err_ours, err_sgbm, err_oracle = [], [], []
    n_truth = n_ours = n_sgbm = 0
    for k in range(a.views):
        rng = np.random.default_rng([a.seed, k])
        pose = np.array([rng.uniform(1.0, 18.0), rng.uniform(-0.6, 0.6), rng.choice([0.0, np.pi]) + rng.uniform(-0.4, 0.4)])
        pan = rng.uniform(-0.5, 0.5)
        left, right = render_pair(scene, pose, pan, 0.0, rig, st, rng)
        truth = [t for t in truth_verticals(scene, pose, pan, 0.0, rig, st) if np.hypot(*t.base_xy) <= a.max_range]
        res = process_pair(left, right, cam, pan, 0.0, settings, rig.angle_sigma, rig.head_height)
        disp = sgbm.compute(left, right).astype(np.float32) / 16.0
        t_ours.append(best_time(lambda: process_pair(left, right, cam, pan, 0.0, settings, rig.angle_sigma,
                                                     rig.head_height), a.repeat))
        t_sgbm.append(best_time(lambda: sgbm.compute(left, right), max(1, a.repeat // 2)))
        cols = np.column_stack([res.column_left, res.column_right])
        for t in truth:
            n_truth += 1
            Zt = t.depth
            # ours
            zo = None
            if len(cols):
                dc = np.abs(cols - [t.column_left, t.column_right]).max(axis=1)
                i = int(np.argmin(dc))
                if dc[i] <= 1.0:
                    zo = float(res.head_xz[i, 1])
            # SGBM at the edge, rows of the wall at that depth
            top = max(int(rig.cy - f * (scene.ceiling - rig.head_height) / Zt) + 3, 0)
            bot = min(int(rig.cy + f * rig.head_height / Zt) - 3, rig.height - 1)
            c = int(round(t.column_left))
            Dt = 2 * d * f / Zt
            zs = zs_oracle = None
            if bot > top and 1 <= c < rig.width - 1:
                win = disp[top:bot + 1, c - 1:c + 2]
                valid = win[win > 0]
                if valid.size >= 5:
                    zs = float(2 * d * f / np.median(valid))
                    # generous variant: per row the column whose disparity is nearest the truth
                    rows = np.where(win > 0, win, np.nan)
                    ok = np.isfinite(rows).any(axis=1)
                    r = rows[ok]
                    best = r[np.arange(len(r)), np.nanargmin(np.abs(np.nan_to_num(r, nan=1e9) - Dt), axis=1)]
                    zs_oracle = float(2 * d * f / np.median(best))
            n_ours += zo is not None
            n_sgbm += zs is not None
            if zo is not None and zs is not None:
                err_ours.append(abs(zo - Zt))
                err_sgbm.append(abs(zs - Zt))
                err_oracle.append(abs(zs_oracle - Zt))
    err_ours, err_sgbm, err_oracle = np.array(err_ours), np.array(err_sgbm), np.array(err_oracle)
    to, ts = float(np.median(t_ours)), float(np.median(t_sgbm))
    print(f"pairs: {a.views} views of the default hallway, 640x480, SGBM numDisparities {ndisp}, blockSize {bs}")
    print(f"time per pair: vertical-edge stereo {1e3 * to:.1f} ms, StereoSGBM {1e3 * ts:.1f} ms "
          f"-> speed ratio SGBM/ours = {ts / to:.1f}x (target >= 20x)")
    print(f"truth verticals within {a.max_range:g} m: {n_truth}; with a depth: ours {n_ours}, SGBM {n_sgbm}; "
          f"compared on {len(err_ours)}")
    if len(err_ours):
        mo, ms = float(np.median(err_ours)), float(np.median(err_sgbm))
        ro, rs = float(np.sqrt(np.mean(err_ours ** 2))), float(np.sqrt(np.mean(err_sgbm ** 2)))
        print(f"depth error at the edges: median ours {100 * mo:.2f} cm, SGBM {100 * ms:.2f} cm -> ratio SGBM/ours "
              f"{ms / mo:.1f}x; RMS ours {100 * ro:.2f} cm, SGBM {100 * rs:.2f} cm -> ratio {rs / ro:.1f}x")
        mq, rq = float(np.median(err_oracle)), float(np.sqrt(np.mean(err_oracle ** 2)))
        print(f"  (SGBM with the side of each depth step chosen by the truth, per row: median {100 * mq:.2f} cm "
              f"-> ratio {mq / mo:.1f}x, RMS {100 * rq:.2f} cm -> ratio {rq / ro:.1f}x)")

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    pose = np.array(world.robot_start, dtype=float)
    left, right = render_pair(scene, pose, 0.0, 0.0, rig, st, np.random.default_rng(a.seed))
    res = process_pair(left, right, cam, 0.0, 0.0, settings, rig.angle_sigma, rig.head_height)
    T = np.array([t.base_xy for t in truth_verticals(scene, pose, 0.0, 0.0, rig, st)])
    segs = world.segments
    walls = np.column_stack([map_to_base(segs[:, :2], pose), map_to_base(segs[:, 2:], pose)])
    fig9(out / "fig9_stereo_ellipses.png", res.xy, res.cov, T, walls,
         title=f"one stereo view down the hallway (Fig 9): {len(res)} verticals")
    print(f"figure: {out / 'fig9_stereo_ellipses.png'}")


if __name__ == "__main__":
    main()
