"""Scoring the sonar interpreter against the simulator's truth (tests, the experiment, the bench).

Not used by any node: it imports the simulator's pure models to make seeded rotational scans offline
(the same echo physics as ``mobi_sim``) and compares features with the truth labels. Everything is
in the scan frame: base_link at the scan's start pose.

A seeded scan: the robot turns in place at ``start`` (x, y, yaw in map) by ``step`` ``steps`` times;
at each step every sensor fires ``reads`` times (paper Fig 7). The odometry the interpreter is given
drifts from the truth by ``frac_i * e``, e ~ N(0, ``pose_cov_end``), frac_i = the fraction of the
scan done, and reports covariance ``frac_i^2 * pose_cov_end``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mobi_common import se2

from .features import Features, InterpretSettings, Ring, ScanData, interpret, prepare

__all__ = ["SimScan", "simulate_scan", "score_scan", "ScanScore", "true_line", "DEFAULT_POSE_COV_END"]

#: odometry drift over a full turn in place (x, y, yaw) [m^2, m^2, rad^2]
DEFAULT_POSE_COV_END = np.diag([0.004 ** 2, 0.004 ** 2, math.radians(0.4) ** 2])


@dataclass
class SimScan:
    data: ScanData
    truth: list              # SonarReading (mobi_sim.sonar_model) per reading, in the order received
    start: np.ndarray        # scan frame in map
    world: object


def _to_frame(start, xy):
    """Map points (n, 2) into the frame whose pose in map is ``start``."""
    c, s = math.cos(start[2]), math.sin(start[2])
    d = np.asarray(xy, float) - start[:2]
    return np.column_stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]])


def simulate_scan(world, start, robot: dict, seed: int, steps: int = 72, step: float = math.radians(5),
                  reads: int = 5, pose_cov_end=DEFAULT_POSE_COV_END, model_settings=None,
                  settings: InterpretSettings | None = None) -> SimScan:
    """A seeded rotational scan of ``world`` at ``start`` (module docstring), ready to interpret."""
    from mobi_sim.sonar_model import SonarModel, SonarModelSettings, SonarRing, SonarScene

    rng = np.random.default_rng(seed)
    start = np.asarray(start, float)
    ring = SonarRing.from_robot(robot)
    model = SonarModel(SonarScene.from_world(world), ring, model_settings or SonarModelSettings())
    P_end = np.asarray(pose_cov_end, float)
    e = rng.multivariate_normal(np.zeros(3), P_end) if np.any(P_end) else np.zeros(3)
    sensor, bearing, rngs, pose, pcov, truth = [], [], [], [], [], []
    total = max(steps * reads - 1, 1)
    for i in range(steps):
        true_rel = np.array([0.0, 0.0, i * step])
        true_map = se2.compose(start, true_rel)
        S, th = ring.sensor_poses(true_map)
        for rep in range(reads):
            frac = (i * reads + rep) / total
            rep_pose = true_rel - frac * e          # what odometry says, in the scan frame
            reads_k = model.fire_at(S, th, rng, group=None)
            for k, rd in enumerate(reads_k):
                sensor.append(k)
                bearing.append(rep_pose[2] + ring.angles[k])
                rngs.append(rd.range)
                pose.append(rep_pose)
                pcov.append(frac ** 2 * P_end)
                truth.append(rd)
    data = prepare(np.array(sensor), np.array(bearing), np.array(rngs), np.array(pose), np.array(pcov),
                   Ring.from_robot(robot), settings or InterpretSettings())
    return SimScan(data=data, truth=truth, start=start, world=world)


def true_line(seg, start):
    """(rho, alpha) of a world face (x0, y0, x1, y1) in the scan frame, rho >= 0."""
    a, b = _to_frame(start, np.array([seg[:2], seg[2:]]))
    d = b - a
    n = np.array([-d[1], d[0]]) / float(np.hypot(*d))
    rho = float(n @ a)
    if rho < 0:
        n, rho = -n, -rho
    return rho, math.atan2(n[1], n[0])


@dataclass
class ScanScore:
    """Per-scan comparison with truth. Lists hold one entry per matched feature."""

    line_err: list           # (d_rho, d_alpha, nees) per line matched to a true wall
    lines_unmatched: int
    corner_err: list         # position error [m] of certain corners matched to a true concave vertex
    corner_nees: list
    corners_false: int       # certain corners with no true concave vertex near
    corners_seen: int        # true concave vertices that made a region of dihedral first echoes
    corners_found: int       # ... of them found as a certain corner
    corners_found_any: int   # ... found as a certain or ambiguous corner
    spec_true: int           # readings whose truth is multipath / crosstalk
    spec_flagged: int
    spec_hits: int
    free_intrusion: float    # deepest true-wall point inside the free-space polygon [m]
    corners_seen_near: int = 0    # true vertices seen within ``near`` of the robot
    corners_found_near: int = 0   # ... of them found as a certain corner
    corner_err_near: list = None  # position errors of matched certain corners within ``near``


def _majority(truth, idxs):
    from collections import Counter

    c = Counter((truth[i].mechanism, truth[i].owner) for i in idxs)
    (mech, owner), n = c.most_common(1)[0]
    return mech, owner, n / max(len(idxs), 1)


def _nearest_face(world, start, hits):
    """The world face nearest (median) to the truth hit points (map), index."""
    P = np.median(np.asarray(hits, float), axis=0)
    segs = world.segments
    A, B = segs[:, :2], segs[:, 2:]
    d = B - A
    t = np.clip(np.einsum("ij,ij->i", P - A, d) / np.einsum("ij,ij->i", d, d), 0, 1)
    dist = np.hypot(*(A + t[:, None] * d - P).T)
    return int(np.argmin(dist))


def _polygon_depth(poly: np.ndarray, pts: np.ndarray) -> float:
    """Deepest of ``pts`` inside the polygon (distance to its boundary), 0 when none is inside."""
    from matplotlib.path import Path

    if len(poly) < 3 or not len(pts):
        return 0.0
    inside = Path(poly).contains_points(pts)
    if not inside.any():
        return 0.0
    A, B = poly, np.roll(poly, -1, axis=0)
    d = B - A
    best = 0.0
    for p in pts[inside]:
        t = np.clip(np.einsum("ij,ij->i", p - A, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-12), 0, 1)
        best = max(best, float(np.min(np.hypot(*(A + t[:, None] * d - p).T))))
    return best


def score_scan(sim: SimScan, feats: Features, ring: Ring, settings: InterpretSettings | None = None,
               corner_match: float = 0.15, near: float = 3.0) -> ScanScore:
    s = settings or InterpretSettings()
    truth, world, start = sim.truth, sim.world, sim.start
    # lines: majority truth of their readings is a plane echo of one face
    line_err, unmatched = [], 0
    for ln in feats.lines:
        if ln.may_be_corner:
            continue
        mech, owner, frac = _majority(truth, ln.readings)
        if mech not in ("plane", "diffuse") or frac < 0.6:
            unmatched += 1
            continue
        k = _nearest_face(world, start, [truth[i].hit for i in ln.readings if truth[i].mechanism == mech])
        rho, al = true_line(world.segments[k], start)
        d = np.array([ln.rho - rho, float((ln.alpha - al + math.pi) % (2 * math.pi) - math.pi)])
        line_err.append((float(d[0]), float(d[1]), float(d @ np.linalg.solve(ln.cov, d))))
    # corners
    V_true = _to_frame(start, world.concave) if len(world.concave) else np.zeros((0, 2))

    def match(c):
        """The true vertex a corner estimate is of: the nearest, when within ``corner_match`` or
        within 50 cm and 99.9 % of its own covariance (a far corner seen at grazing incidence is
        localised loosely, and says so); else None."""
        if not len(V_true):
            return None
        dist = np.hypot(*(V_true - c.point).T)
        j = int(np.argmin(dist))
        d = c.point - V_true[j]
        if dist[j] <= corner_match or (dist[j] <= 0.5 and float(d @ np.linalg.solve(c.cov, d)) <= 13.8):
            return j
        return None

    corner_err, corner_nees, false = [], [], 0
    err_near = []
    found_by = {}                    # true vertex -> matched (certain, any)
    for c in feats.corners:
        j = match(c)
        if j is not None:
            cert, anyc = found_by.get(j, (False, False))
            found_by[j] = (cert or not c.ambiguous, True)
        if c.ambiguous:
            continue
        if j is None:
            false += 1
            continue
        d = c.point - V_true[j]
        corner_err.append(float(np.hypot(*d)))
        corner_nees.append(float(d @ np.linalg.solve(c.cov, d)))
        if float(np.hypot(*V_true[j])) <= near:
            err_near.append(float(np.hypot(*d)))
    # which true vertices made a region: >= min_region_groups bearings led by dihedral echoes of it
    from collections import defaultdict

    pos = {int(ix): p for p, ix in enumerate(sim.data.index)}
    per_vertex = defaultdict(set)
    for i, rd in enumerate(truth):
        if rd.mechanism == "dihedral" and math.isfinite(rd.range) and len(V_true) and i in pos:
            hv = _to_frame(start, np.asarray(rd.hit, float)[None])[0]
            j = int(np.argmin(np.hypot(*(V_true - hv).T)))
            per_vertex[j].add(int(round(float(sim.data.bearing[pos[i]]) / math.radians(5))))
    seen = {j for j, bs in per_vertex.items() if len(bs) >= s.min_region_groups}
    close = {j for j in seen if float(np.hypot(*V_true[j])) <= near}
    found = sum(1 for j in seen if found_by.get(j, (False, False))[0])
    found_any = sum(1 for j in seen if found_by.get(j, (False, False))[1])
    found_near = sum(1 for j in close if found_by.get(j, (False, False))[0])
    # specular / multipath readings
    true_spec = {i for i, rd in enumerate(truth) if rd.mechanism in ("multipath", "crosstalk")}
    flagged = set(feats.specular)
    # free space: sample every face, find the deepest intrusion
    pts = []
    for seg in world.segments:
        a, b = _to_frame(start, np.array([seg[:2], seg[2:]]))
        n = max(2, int(math.ceil(float(np.hypot(*(b - a))) / 0.02)))
        pts.append(a + np.linspace(0, 1, n)[:, None] * (b - a))
    depth = _polygon_depth(feats.free_space, np.vstack(pts)) if pts else 0.0
    return ScanScore(line_err=line_err, lines_unmatched=unmatched, corner_err=corner_err, corner_nees=corner_nees,
                     corners_false=false, corners_seen=len(seen), corners_found=found, corners_found_any=found_any,
                     corners_seen_near=len(close), corners_found_near=found_near, corner_err_near=err_near,
                     spec_true=len(true_spec), spec_flagged=len(flagged), spec_hits=len(flagged & true_spec),
                     free_intrusion=depth)


def run_scan(world, start, robot, seed, settings=None, **kw):
    """Simulate, interpret and score one scan: (SimScan, Features, ScanScore)."""
    s = settings or InterpretSettings()
    ring = Ring.from_robot(robot)
    sim = simulate_scan(world, start, robot, seed, settings=s, **kw)
    feats = interpret(sim.data, ring, s)
    return sim, feats, score_scan(sim, feats, ring, s)


# ----------------------------------------------------------------------------------------------
# many seeds, several worlds

#: the worlds of the experiment and where the robot may stand in each (label polygons, used only
#: to place the robot): the default hallway, a T-junction with deeper door recesses, a room of posts
CASES = {
    "default_hallway": ("corridor_1", "corridor_2"),
    "t_junction": ("main_hall", "branch"),
    "room_posts": ("hall_room",),
}


def world_path(name: str):
    from mobi_sim.world import default_world_path

    return default_world_path().parent / f"{name}.yaml"


def random_stop(world, regions, rng, clearance: float = 0.55, tries: int = 2000) -> np.ndarray:
    """A pose (x, y, yaw) inside one of the labelled ``regions`` at least ``clearance`` from every
    face and post."""
    from matplotlib.path import Path

    polys = [world.halls.get(r, world.rooms.get(r)) for r in regions]
    polys = [np.asarray(p, float) for p in polys if p is not None]
    segs = world.segments
    A, D = segs[:, :2], segs[:, 2:] - segs[:, :2]
    for _ in range(tries):
        poly = polys[int(rng.integers(len(polys)))]
        lo, hi = poly.min(axis=0), poly.max(axis=0)
        p = lo + rng.random(2) * (hi - lo)
        if not Path(poly).contains_point(p):
            continue
        t = np.clip(np.einsum("ij,ij->i", p - A, D) / np.einsum("ij,ij->i", D, D), 0, 1)
        if np.min(np.hypot(*(A + t[:, None] * D - p).T)) < clearance:
            continue
        if len(world.posts) and np.min(np.hypot(*(world.posts[:, :2] - p).T) - world.posts[:, 2]) < clearance:
            continue
        return np.array([p[0], p[1], float(rng.uniform(-math.pi, math.pi))])
    raise RuntimeError(f"no free stop found in {regions}")


#: odometry between two stops about a metre apart (x, y, yaw) [m^2, m^2, rad^2]
DEFAULT_MOTION_COV = np.diag([0.02 ** 2, 0.02 ** 2, math.radians(1.0) ** 2])


def second_stop(world, regions, stop, rng, distance: float = 1.0, clearance: float = 0.55, tries: int = 400):
    """A stop ``distance`` from ``stop`` in a free direction (clear of faces and posts by
    ``clearance`` and with a clear straight path), any heading."""
    from matplotlib.path import Path

    from mobi_sim.world import segments_intersect

    polys = [np.asarray(p, float) for p in (world.halls.get(r, world.rooms.get(r)) for r in regions) if p is not None]
    segs = world.segments
    A, D = segs[:, :2], segs[:, 2:] - segs[:, :2]
    for _ in range(tries):
        a = rng.uniform(-math.pi, math.pi)
        p = stop[:2] + distance * np.array([math.cos(a), math.sin(a)])
        if not any(Path(poly).contains_point(p) for poly in polys):
            continue
        t = np.clip(np.einsum("ij,ij->i", p - A, D) / np.einsum("ij,ij->i", D, D), 0, 1)
        if np.min(np.hypot(*(A + t[:, None] * D - p).T)) < clearance:
            continue
        if len(world.posts) and np.min(np.hypot(*(world.posts[:, :2] - p).T) - world.posts[:, 2]) < clearance:
            continue
        if any(segments_intersect(stop[:2], p, s[:2], s[2:]) for s in segs):
            continue
        return np.array([p[0], p[1], float(rng.uniform(-math.pi, math.pi))])
    return None


def run_pair(world, stop_a, stop_b, robot, seed, settings=None, motion_cov=DEFAULT_MOTION_COV, **kw):
    """Two scans, A then B, and B's features improved by A's (``combine_views``) with an odometry
    estimate of the motion drawn from ``motion_cov``: (SimScan B, Features B, ScanScore B, counts,
    ScanScore of B alone, Features of B alone)."""
    from .features import combine_views, walls_in_frame

    s = settings or InterpretSettings()
    ring = Ring.from_robot(robot)
    sim_a = simulate_scan(world, stop_a, robot, seed, settings=s, **kw)
    sim_b = simulate_scan(world, stop_b, robot, seed + 100_000, settings=s, **kw)
    rng = np.random.default_rng(seed + 200_000)
    T_true = se2.compose(se2.inverse(np.asarray(stop_a, float)), np.asarray(stop_b, float))
    T_odo = T_true + rng.multivariate_normal(np.zeros(3), motion_cov)
    fa = interpret(sim_a.data, ring, s)
    T_ba, T_ba_cov = se2.inverse_cov(T_odo, motion_cov)
    fb = interpret(sim_b.data, ring, s, map_lines=walls_in_frame(fa, T_ba, T_ba_cov))
    counts = combine_views(fa, fb, T_odo, motion_cov)
    alone = interpret(sim_b.data, ring, s)
    return sim_b, fb, score_scan(sim_b, fb, ring, s), counts, score_scan(sim_b, alone, ring, s), alone


def evaluate(seeds, worlds=tuple(CASES), robot=None, steps: int = 72, reads: int = 5,
             settings: InterpretSettings | None = None, progress=None, keep_rows: bool = False,
             two_views: bool = False):
    """Seeded scans (one random stop per seed and world), interpreted and scored; the metrics of
    issue 11 as a dict (see docs/sonar.md). ``two_views``: each scored scan is the second of two
    stops 1 m apart, its features combined with the first's (``combine_views``)."""
    from mobi_common.description import load_robot
    from mobi_sim.world import load_world

    robot = robot or load_robot()
    s = settings or InterpretSettings()
    rows, alone = [], []
    total = len(seeds) * len(worlds)
    for wi, name in enumerate(worlds):
        world = load_world(world_path(name))
        for si, seed in enumerate(seeds):
            rng = np.random.default_rng(10_000 + int(seed))
            stop = random_stop(world, CASES[name], rng)
            if two_views:
                stop_b = second_stop(world, CASES[name], stop, rng)
                if stop_b is None:
                    continue
                sim, feats, sc, _, sc_alone, f_alone = run_pair(world, stop, stop_b, robot, int(seed), settings=s,
                                                                 steps=steps, reads=reads)
                alone.append((name, int(seed), stop_b, sc_alone, f_alone, None))
            else:
                sim, feats, sc = run_scan(world, stop, robot, int(seed), settings=s, steps=steps, reads=reads)
            rows.append((name, int(seed), stop, sc, feats, sim if keep_rows else None))
            if progress:
                progress(wi * len(seeds) + si + 1, total, name, int(seed))
    out = summarize(rows)
    if two_views:                     # the same second stops, each scan alone: the paired baseline
        out["alone"] = summarize(alone)
        out["alone"].pop("per_scan", None)
    return (out, rows) if keep_rows else out


def summarize(rows) -> dict:
    from scipy.stats import chi2

    le = np.array([e for r in rows for e in r[3].line_err]).reshape(-1, 3)
    med_scan_ang = [float(np.median(np.abs(np.degrees(np.array(r[3].line_err)[:, 1])))) for r in rows if r[3].line_err]
    med_scan_off = [float(np.median(np.abs(np.array(r[3].line_err)[:, 0]))) for r in rows if r[3].line_err]
    n = len(le)
    band = (chi2.ppf(0.025, 2 * n) / n, chi2.ppf(0.975, 2 * n) / n) if n else (math.nan, math.nan)
    cn = np.array([v for r in rows for v in r[3].corner_nees])
    nc = len(cn)
    cband = (chi2.ppf(0.025, 2 * nc) / nc, chi2.ppf(0.975, 2 * nc) / nc) if nc else (math.nan, math.nan)
    matched = sum(len(r[3].corner_err) for r in rows)
    false = sum(r[3].corners_false for r in rows)
    seen = sum(r[3].corners_seen for r in rows)
    found = sum(r[3].corners_found for r in rows)
    found_any = sum(r[3].corners_found_any for r in rows)
    sp_t = sum(r[3].spec_true for r in rows)
    sp_f = sum(r[3].spec_flagged for r in rows)
    sp_h = sum(r[3].spec_hits for r in rows)
    intr = [r[3].free_intrusion for r in rows]
    ce = [e for r in rows for e in r[3].corner_err]
    return {
        "scans": len(rows),
        "lines": {"matched": n, "unmatched": int(sum(r[3].lines_unmatched for r in rows)),
                  "angle_err_deg_median_over_scans": float(np.median(med_scan_ang)) if med_scan_ang else math.nan,
                  "offset_err_m_median_over_scans": float(np.median(med_scan_off)) if med_scan_off else math.nan,
                  "angle_err_deg_median": float(np.median(np.abs(np.degrees(le[:, 1])))) if n else math.nan,
                  "offset_err_m_median": float(np.median(np.abs(le[:, 0]))) if n else math.nan,
                  "nees_mean": float(np.mean(le[:, 2])) if n else math.nan,
                  "nees_band_95": [float(band[0]), float(band[1])],
                  "nees_median": float(np.median(le[:, 2])) if n else math.nan,
                  "nees_frac_over_chi2_95": float(np.mean(le[:, 2] > 5.991)) if n else math.nan},
        "corners": {"certain": matched + false, "matched": matched, "false": false,
                    "precision": matched / (matched + false) if matched + false else math.nan,
                    "seen": seen, "found": found, "recall": found / seen if seen else math.nan,
                    "recall_incl_ambiguous": found_any / seen if seen else math.nan,
                    "position_err_m_median": float(np.median(ce)) if ce else math.nan,
                    "seen_within_3m": int(sum(r[3].corners_seen_near for r in rows)),
                    "recall_within_3m": (sum(r[3].corners_found_near for r in rows) /
                                         max(1, sum(r[3].corners_seen_near for r in rows))),
                    "position_err_m_median_within_3m": float(np.median([e for r in rows for e in r[3].corner_err_near]))
                    if any(r[3].corner_err_near for r in rows) else math.nan,
                    "nees_mean": float(np.mean(cn)) if nc else math.nan,
                    "nees_median": float(np.median(cn)) if nc else math.nan,
                    "nees_frac_over_chi2_95": float(np.mean(cn > 5.991)) if nc else math.nan,
                    "nees_band_95": [float(cband[0]), float(cband[1])]},
        "specular": {"true": sp_t, "flagged": sp_f, "hits": sp_h,
                     "precision": sp_h / sp_f if sp_f else math.nan, "recall": sp_h / sp_t if sp_t else math.nan},
        "free_space": {"max_intrusion_m": float(max(intr)) if intr else 0.0,
                       "scans_over_5cm": int(sum(1 for v in intr if v > 0.05))},
        "per_scan": [{"world": r[0], "seed": r[1], "stop": [float(v) for v in r[2]],
                      "lines": len(r[4].lines), "corners": len(r[4].corners),
                      "free_intrusion_m": r[3].free_intrusion} for r in rows],
    }


def figures(metrics: dict, rows, out) -> list:
    """The experiment's figures in ``out``: one Fig 7 replica per world (its first seed) and a
    summary of the errors against truth. Returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from pathlib import Path

    from .figure import plot_scan

    out = Path(out)
    paths = []
    done = set()
    for name, seed, stop, sc, feats, sim in rows:
        if name in done or sim is None:
            continue
        done.add(name)
        segs = np.column_stack([_to_frame(sim.start, sim.world.segments[:, :2]),
                                _to_frame(sim.start, sim.world.segments[:, 2:])])
        p = out / f"fig7_{name}.png"
        plot_scan(sim.data, feats, p, title=f"Rotational scan, {name}, seed {seed} (paper Fig 7)", world_segments=segs)
        paths.append(p)
    le = np.array([e for r in rows for e in r[3].line_err]).reshape(-1, 3)
    fig, axs = plt.subplots(2, 2, figsize=(11, 8), dpi=110)
    if len(le):
        axs[0, 0].hist(np.degrees(le[:, 1]), bins=40, color="tab:blue")
        axs[0, 0].set_title(f"wall angle error [deg]: median |e| {metrics['lines']['angle_err_deg_median']:.2f}")
        axs[0, 1].hist(100 * le[:, 0], bins=40, color="tab:green")
        axs[0, 1].set_title(f"wall offset error [cm]: median |e| {100 * metrics['lines']['offset_err_m_median']:.2f}")
        nees = np.sort(le[:, 2])
        axs[1, 0].plot(nees, np.linspace(0, 1, len(nees)), label="(rho, alpha) NEES")
        x = np.linspace(0, max(12, float(nees[int(0.95 * len(nees))])), 200)
        axs[1, 0].plot(x, 1 - np.exp(-x / 2), "k--", label="chi-square(2)")
        axs[1, 0].set_xlim(0, x[-1])
        axs[1, 0].legend()
        b = metrics["lines"]["nees_band_95"]
        axs[1, 0].set_title(f"line NEES: mean {metrics['lines']['nees_mean']:.2f} (95 % band {b[0]:.2f}-{b[1]:.2f})")
    c, sp = metrics["corners"], metrics["specular"]
    vals = [c["precision"], c["recall"], c["recall_within_3m"], sp["precision"], sp["recall"]]
    axs[1, 1].bar(range(5), vals, color=["tab:purple"] * 3 + ["tab:red"] * 2)
    axs[1, 1].axhline(0.9, color="k", ls=":", lw=0.8)
    axs[1, 1].set_xticks(range(5), ["corner\nprecision", "corner\nrecall", "recall\n<= 3 m", "specular\nprecision",
                                    "specular\nrecall"], fontsize=8)
    axs[1, 1].set_ylim(0, 1)
    axs[1, 1].set_title(f"{metrics['scans']} scans; free space: deepest wall {100 * metrics['free_space']['max_intrusion_m']:.1f} cm in")
    fig.tight_layout()
    p = out / "sonar_features.png"
    fig.savefig(p)
    plt.close(fig)
    paths.append(p)
    return paths
