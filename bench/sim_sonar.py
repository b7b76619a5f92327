"""Benchmark of the simulated sonar: one firing and a full ring, vectorized (mobi_sim.sonar_model)
against the naive per-face Python loop of the same physics (sonar_model.reference_first_echo) run in
the same process, and the stereo pair's render + noise per image (camera_model), as the sensors' CPU
load per sim second; also checks that both give the same first echo, and writes the Fig 7 scan to bench/out/fig7_sonar_scan.png.

    python bench/sim_sonar.py [--repeats N] [--out DIR]
"""
from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from mobi_common.description import load_robot
from mobi_sim.bumper_model import BumperModel, BumperRing
from mobi_sim.camera_model import RenderSettings, Rig, Scene, add_noise, render_camera, render_pair
from mobi_sim.sonar_model import (SonarModel, SonarModelSettings, SonarRing, SonarScene, plot_rotational_scan,
                                  reference_first_echo, rotational_scan, scan_phenomena)
from mobi_sim.world import load_world


def timeit(fn, repeats):
    """CPU seconds per call (process time: steadier than wall time on a machine shared with others)."""
    fn()
    t0 = time.process_time()
    for _ in range(repeats):
        fn()
    return (time.process_time() - t0) / repeats


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "out"))
    args = ap.parse_args()

    world = load_world()
    robot = load_robot()
    scene = SonarScene.from_world(world)
    ring = SonarRing.from_robot(robot)
    exact = SonarModelSettings(fading_sigma=0.0, noise_rel=0.0)
    model = SonarModel(scene, ring, SonarModelSettings())
    model_exact = SonarModel(scene, ring, exact)
    rng = np.random.default_rng(0)
    pose = (5.0, 0.0, 0.1)
    S, th = ring.sensor_poses(pose)

    # agreement of the vectorized model with the baseline (noise and fading off)
    prng = np.random.default_rng(1)
    agree = total = 0
    for _ in range(6):
        p = (prng.uniform(1.0, 18.0), prng.uniform(-0.6, 0.6), prng.uniform(-math.pi, math.pi))
        Sx, tx = ring.sensor_poses(p)
        vec = model_exact.fire_at(Sx, tx, rng)
        for k in range(ring.count):
            r_ref, m_ref = reference_first_echo(scene, ring, exact, Sx[k], tx[k])
            total += 1
            same_r = (math.isinf(r_ref) and math.isinf(vec[k].true_range)) or abs(r_ref - vec[k].true_range) < 5e-3
            agree += same_r and m_ref == vec[k].mechanism
    print(f"world {world.name}: {len(world.segments)} faces, {len(world.concave)} dihedrals, "
          f"{len(world.convex)} edges, {len(world.posts)} round posts")
    print(f"agreement with the baseline (first echo, range within 5 mm, same mechanism): {agree}/{total}")

    n_base = max(3, args.repeats // 10)
    t_base1 = timeit(lambda: reference_first_echo(scene, ring, exact, S[0], th[0]), n_base)
    t_one = timeit(lambda: model.fire_at(S[:1], th[:1], rng), args.repeats)
    t_ring = timeit(lambda: model.fire_at(S, th, rng), args.repeats)
    t_slot = timeit(lambda: model.fire(pose, [0, 3, 6, 9], rng, simultaneous=True), args.repeats)
    bump = BumperModel.from_world(BumperRing.from_robot(robot), world)
    t_bump = timeit(lambda: bump.press(pose), args.repeats * 4)
    print("times are CPU time per call (time.process_time)")
    print(f"baseline (Python loop), one firing : {t_base1 * 1e3:9.3f} ms   (1.00x)")
    print(f"vectorized, one firing             : {t_one * 1e3:9.3f} ms   ({t_base1 / t_one:7.1f}x faster)")
    print(f"baseline, full ring (12 x one)     : {12 * t_base1 * 1e3:9.3f} ms   (1.00x)")
    print(f"vectorized, full ring in one call  : {t_ring * 1e3:9.3f} ms   ({12 * t_base1 / t_ring:7.1f}x faster)")
    print(f"vectorized, one slot of 4 + crosstalk: {t_slot * 1e3:7.3f} ms")
    # the sim node at rate 0: a burst of 40 steps at 200 Hz (0.2 s) holds 6 slots, fired in one call
    # (the robot moving 1 cm per slot)
    order = [[0, 3, 6, 9], [1, 4, 7, 10], [2, 5, 8, 11]]
    burst = [((5.0 + 0.01 * k, 0.0, 0.1), order[k % 3]) for k in range(6)]
    t_burst = timeit(lambda: model.fire_many(burst, rng), args.repeats)
    print(f"vectorized, 6 slots in one call (a burst): {t_burst * 1e3:.3f} ms   "
          f"({6 * t_slot / t_burst:.2f}x faster than 6 slot calls)")
    print(f"sonar load at 12 x 10 Hz in slots of 4: {30 * t_slot * 1e3:.1f} ms per sim second one slot at a time, "
          f"{5 * t_burst * 1e3:.1f} ms in bursts of 6 (caps the real-time factor at {1.0 / (5 * t_burst):.0f}x)")
    print(f"bumper ring, one step               : {t_bump * 1e3:9.3f} ms   ({t_bump / t_one:.2f}x one firing)")
    # the stereo pair (mobi_sim.camera_model) for the same per-sim-second budget
    cscene = Scene.from_world(world)
    rig = Rig.from_description(robot)
    rset = RenderSettings()
    n_cam = max(3, args.repeats // 10)
    t_lvl = timeit(lambda: render_camera(cscene, pose, 0.0, 0.0, "left", rig, rset), n_cam)
    t_tlt = timeit(lambda: render_camera(cscene, pose, 0.0, 0.2, "left", rig, rset), n_cam)
    img = render_camera(cscene, pose, 0.0, 0.0, "left", rig, rset)
    add_noise(img, rig.pixel_noise, rng)          # builds its quantile table once: not part of the time
    t_noise = timeit(lambda: add_noise(img, rig.pixel_noise, rng), n_cam)
    pair = 2 * (t_lvl + t_noise)
    print(f"camera {rig.width}x{rig.height}, render level / tilted : {t_lvl * 1e3:7.3f} / {t_tlt * 1e3:.3f} ms "
          f"({t_tlt / t_lvl:.2f}x level)")
    print(f"camera add_noise                    : {t_noise * 1e3:9.3f} ms   ({t_noise / t_lvl:.2f}x one render)")
    t_pair = timeit(lambda: render_pair(cscene, pose, 0.0, 0.0, rig, rset, rng), n_cam)
    print(f"image pair (left + right, rendered and noised): {t_pair * 1e3:7.3f} ms   "
          f"({t_pair / pair:.2f}x the sum of its parts)")
    per_s = 5 * t_burst + pair
    print(f"sensor load per sim second (sonar 5 bursts of 6 slots + one level pair): {per_s * 1e3:.1f} ms "
          f"(sonar {5 * t_burst / per_s:.0%}, cameras {pair / per_s:.0%}; caps the real-time factor at "
          f"{1.0 / per_s:.0f}x)")

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = rotational_scan(model, (5.0, 0.0), 0.0, 6, math.radians(5), 5, np.random.default_rng(11))
    ph = scan_phenomena(rows, world)
    png = out / "fig7_sonar_scan.png"
    plot_rotational_scan(rows, world, png, ph)
    print(f"Fig 7 scan: {png}  (phenomena found: " +
          ", ".join(f"{k}={len(ph[k])}" for k in "abcdef") + ")")


if __name__ == "__main__":
    main()
