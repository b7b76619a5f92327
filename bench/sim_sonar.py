"""Benchmark of the simulated sonar: one firing and a full ring, vectorized (mobi_sim.sonar_model)
against a naive per-face Python loop of the same physics run in the same process; also checks that
both give the same first echo, and writes the Fig 7 scan to bench/out/fig7_sonar_scan.png.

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
from mobi_sim.sonar_model import (SonarModel, SonarModelSettings, SonarRing, SonarScene, beam_gain,
                                  plot_rotational_scan, rotational_scan, scan_phenomena)
from mobi_sim.world import load_world


# ------------------------------------------------------------------------------------------------
# the baseline: the same echo physics, one face / vertex / post at a time in plain Python

def _seg_hit(p0, p1, a, b):
    r = (p1[0] - p0[0], p1[1] - p0[1])
    s = (b[0] - a[0], b[1] - a[1])
    den = r[0] * s[1] - r[1] * s[0]
    if abs(den) <= 1e-12:
        return False
    q = (a[0] - p0[0], a[1] - p0[1])
    t = (q[0] * s[1] - q[1] * s[0]) / den
    u = (q[0] * r[1] - q[1] * r[0]) / den
    dt = 1e-7 / math.hypot(*r)
    return dt < t < 1 - dt and -1e-9 <= u <= 1 + 1e-9


def _blocked(scene, legs):
    for p0, p1 in legs:
        for s in scene.segments:
            if _seg_hit(p0, p1, s[:2], s[2:]):
                return True
        for c in scene.posts:
            r = (p1[0] - p0[0], p1[1] - p0[1])
            L2 = r[0] ** 2 + r[1] ** 2
            t = min(1.0, max(0.0, ((c[0] - p0[0]) * r[0] + (c[1] - p0[1]) * r[1]) / L2))
            if math.hypot(p0[0] + t * r[0] - c[0], p0[1] + t * r[1] - c[1]) < c[2] - 1e-7:
                return True
    return False


def naive_first_echo(scene: SonarScene, ring: SonarRing, st: SonarModelSettings, S, th):
    """(range, mechanism) of the first echo above threshold, no fading, no noise."""
    h = ring.half_angle
    u = (math.cos(th), math.sin(th))

    def off(v):
        n = math.hypot(*v)
        return math.acos(max(-1.0, min(1.0, (u[0] * v[0] + u[1] * v[1]) / n)))

    def gain(a):
        return float(beam_gain(a, h, st.beam_falloff))

    cands = []
    segs = scene.segments
    for i, s in enumerate(segs):
        a, d = s[:2], s[2:] - s[:2]
        L2 = d @ d
        rho = st.rho_specular_plane if scene.seg_specular[i] else st.rho_rough_plane
        uf = ((S - a) @ d) / L2
        F = a + uf * d
        r = math.hypot(*(F - S))
        if -1e-9 <= uf <= 1 + 1e-9 and r > 1e-9 and off(F - S) <= h * (1 + 1e-9):
            cands.append((r, rho * gain(off(F - S)) / r * st.ref_range, "plane", [(S, F)]))
        if not scene.seg_specular[i]:
            # the face part inside the cone, sampled like the model
            us = [k / 2000 for k in range(2001)]
            inside = [x for x in us if off(a + x * d - S) <= h]
            if inside:
                lo, hi = min(inside), max(inside)
                n = np.array([-d[1], d[0]]) / math.sqrt(L2)
                pts = [lo + (hi - lo) * k / (st.diffuse_samples - 1) for k in range(st.diffuse_samples)]
                pts.append(min(hi, max(lo, uf)))
                for x in pts:
                    P = a + x * d
                    r = math.hypot(*(P - S))
                    cb = abs(n @ (P - S)) / r
                    cands.append((r, st.rho_diffuse * cb * gain(min(h, off(P - S))) * (st.ref_range / r) ** 2,
                                  "diffuse", [(S, P)]))
    for k, V in enumerate(scene.concave):
        r = math.hypot(*(V - S))
        da, db = scene.concave_wedge[k]
        w = S - V
        ok = np.isnan(da[0]) or (da[0] * w[1] - da[1] * w[0] >= -1e-9 and w[0] * db[1] - w[1] * db[0] >= -1e-9)
        if ok and off(V - S) <= h * (1 + 1e-9):
            cands.append((r, st.rho_dihedral * gain(off(V - S)) * st.ref_range / r, "dihedral", [(S, V)]))
    for k, E in enumerate(scene.convex):
        r = math.hypot(*(E - S))
        ok = True
        if scene.convex_wedge is not None:
            da, db = scene.convex_wedge[k]
            w = S - E
            ok = not (db[0] * w[1] - db[1] * w[0] > 1e-9 and w[0] * da[1] - w[1] * da[0] > 1e-9)
        if ok and off(E - S) <= h * (1 + 1e-9):
            cands.append((r, st.rho_edge * gain(off(E - S)) * (st.ref_range / r) ** 2, "edge", [(S, E)]))
    for C in scene.posts:
        dc = math.hypot(*(C[:2] - S))
        if dc > C[2] and off(C[:2] - S) <= h * (1 + 1e-9):
            r = dc - C[2]
            P = C[:2] - C[2] * (C[:2] - S) / dc
            cands.append((r, st.rho_post * gain(off(C[:2] - S)) * math.sqrt(C[2] / (2 * r)) * st.ref_range / r,
                          "post", [(S, P)]))
    for j, m in enumerate(segs):                       # multipath: mirror j then face i or corner
        if not scene.seg_specular[j]:
            continue
        a, d = m[:2], m[2:] - m[:2]
        n = np.array([-d[1], d[0]]) / math.hypot(*d)
        sd = (S - a) @ n
        Sp = S - 2 * sd * n
        targets = []
        for i, s in enumerate(segs):
            if i == j:
                continue
            ai, di = s[:2], s[2:] - s[:2]
            uf = ((Sp - ai) @ di) / (di @ di)
            if -1e-9 <= uf <= 1 + 1e-9:
                rho = st.rho_specular_plane if scene.seg_specular[i] else st.rho_rough_plane
                targets.append((ai + uf * di, rho))
        for k, V in enumerate(scene.concave):
            da, db = scene.concave_wedge[k]
            w = Sp - V
            if np.isnan(da[0]) or (da[0] * w[1] - da[1] * w[0] >= -1e-9 and w[0] * db[1] - w[1] * db[0] >= -1e-9):
                targets.append((V, st.rho_dihedral))
        for T, rho in targets:
            ts = (T - a) @ n
            if not (np.sign(ts) == np.sign(sd) and abs(ts) > 1e-7):
                continue
            v = T - Sp
            tq = ((a - Sp) @ n) / (v @ n)
            if not 0 < tq < 1:
                continue
            Q = Sp + tq * v
            uq = ((Q - a) @ d) / (d @ d)
            if not (-1e-9 <= uq <= 1 + 1e-9) or off(Q - S) > h * (1 + 1e-9):
                continue
            r = math.hypot(*v)
            cands.append((r, st.rho_mirror * rho * gain(off(Q - S)) * st.ref_range / r, "multipath", [(S, Q), (Q, T)]))
    best = (math.inf, "none")
    for r, s, mech, legs in sorted(cands, key=lambda c: c[0]):
        if s >= st.threshold and r <= ring.max_range and not _blocked(scene, legs):
            best = (r, mech)
            break
    return best


def timeit(fn, repeats):
    fn()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats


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
            r_ref, m_ref = naive_first_echo(scene, ring, exact, Sx[k], tx[k])
            total += 1
            same_r = (math.isinf(r_ref) and math.isinf(vec[k].true_range)) or abs(r_ref - vec[k].true_range) < 5e-3
            agree += same_r and m_ref == vec[k].mechanism
    print(f"world {world.name}: {len(world.segments)} faces, {len(world.concave)} dihedrals, "
          f"{len(world.convex)} edges, {len(world.posts)} round posts")
    print(f"agreement with the baseline (first echo, range within 5 mm, same mechanism): {agree}/{total}")

    n_base = max(3, args.repeats // 10)
    t_base1 = timeit(lambda: naive_first_echo(scene, ring, exact, S[0], th[0]), n_base)
    t_one = timeit(lambda: model.fire_at(S[:1], th[:1], rng), args.repeats)
    t_ring = timeit(lambda: model.fire_at(S, th, rng), args.repeats)
    t_slot = timeit(lambda: model.fire(pose, [0, 3, 6, 9], rng, simultaneous=True), args.repeats)
    bump = BumperModel.from_world(BumperRing.from_robot(robot), world)
    t_bump = timeit(lambda: bump.press(pose), args.repeats * 4)
    print(f"baseline (Python loop), one firing : {t_base1 * 1e3:9.3f} ms   (1.00x)")
    print(f"vectorized, one firing             : {t_one * 1e3:9.3f} ms   ({t_base1 / t_one:7.1f}x faster)")
    print(f"baseline, full ring (12 x one)     : {12 * t_base1 * 1e3:9.3f} ms   (1.00x)")
    print(f"vectorized, full ring in one call  : {t_ring * 1e3:9.3f} ms   ({12 * t_base1 / t_ring:7.1f}x faster)")
    print(f"vectorized, one slot of 4 + crosstalk: {t_slot * 1e3:7.3f} ms")
    print(f"sonar load at 12 x 10 Hz in slots of 4: {30 * t_slot * 1e3:.1f} ms per sim second "
          f"(caps the real-time factor at {1.0 / (30 * t_slot):.0f}x)")
    print(f"bumper ring, one step               : {t_bump * 1e3:9.3f} ms   ({t_bump / t_one:.2f}x one firing)")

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
