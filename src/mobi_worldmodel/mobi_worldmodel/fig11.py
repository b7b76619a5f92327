"""The Fig 11 experiment, offline and in-process (no ROS): `mobi experiment fig11`.

Per seed: the robot stops 8 times about 1.2 m apart along a hallway. Its true legs follow the
hallway (small seeded jitter); the odometry reading of each leg is the true leg plus an error
drawn from the base's covariance model (mobi_base.odometry, the defaults fitted to mobi_sim's
slip), so odometry-only chaining drifts as in the sim (about 3° heading sigma after 8.4 m). At
each stop the head pans to ``pans`` (both walls, ahead and behind); each pair is rendered by
mobi_sim.camera_model at the true pose and pan and processed by the real mobi_stereo pipeline with
the head angles the encoders report (true + N(0, angle_sigma), one draw per view, as the sim's
pan_tilt/state). Edges are put into correspondence (mobi_worldmodel.correspond) against the
pairwise filter's prediction of the previous stop's points and against the earlier views of the
same stop, and merged with (a) the pairwise filter online; (b) the full joint filter and (c) the
batch optimum then run on the same recorded problem. Truth (sim poses, truth_verticals) is used
only to score. The same images are then re-used with the odometry heading noise scaled 4x
(q x 16): plain single-step EKF against the IEKF.

Writes DIR/seed<N>.json (the problem, the decisions, the estimates, the truth; schema in
docs/worldmodel.md), DIR/metrics.json, DIR/fig11.png, DIR/fig10.png, DIR/fig4.png.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np
from scipy.stats import chi2

from mobi_common import se2

from .correspond import CorrespondSettings, Edge, characteristics_agree, correspond, correspond_tiers, mahalanobis2
from .frames import observe_point, observe_point_jacobians
from .merge import Estimate, MergeSettings, PairwiseFilter, batch, fixed_points, full_ekf, odometry_only, pairwise
from .problem import Problem

__all__ = ["Fig11Settings", "stereo_run", "build_problem", "evaluate", "evaluate_recorded", "run_seed", "run"]


@dataclass(frozen=True)
class Fig11Settings:
    """The experiment's settings."""

    n_stops: int = 8
    spacing: float = 1.2                   # [m] between stops
    #: [rad] head pans per stop: both walls, ahead and behind, every 0.46 rad (docs/worldmodel.md: why 11)
    pans: tuple = (0.0, 0.46, -0.46, 0.92, -0.92, 1.38, -1.38, 1.84, -1.84, 2.3, -2.3)
    max_range: float = 6.0                 # [m] edges farther than this are not used (docs/worldmodel.md)
    jitter_xy: float = 0.05                # [m] truth path jitter (uniform half-width)
    jitter_yaw: float = 0.02               # [rad]
    heading_scale: float = 1.0             # scales the odometry heading sigma (q by its square)
    coarse_gate_scale: float = 9.0         # pass-1 motion covariance inflation (<= 1: one pass only)
    lone_match: bool = True                # pass 1: a stop whose only candidate pair is one edge and one point takes it
    pair_hypotheses: bool = True           # pass 1: two-point hypotheses when no one-point one found a second match
    fixed_point_p: float = 0.999           # (b), (c): χ² level of merge.fixed_points (0: off)
    merge: MergeSettings = MergeSettings()
    correspond: CorrespondSettings = CorrespondSettings()


def _rig():
    from mobi_common.description import load_robot
    from mobi_sim.camera_model import Rig
    return Rig.from_description(load_robot())


def _truth_path(world, s: Fig11Settings, rng) -> np.ndarray:
    """(n, 3) true stop poses in map along the start heading."""
    x0 = np.array(world.robot_start, dtype=float)
    out = [x0]
    c, sn = math.cos(x0[2]), math.sin(x0[2])
    for i in range(1, s.n_stops):
        a = s.spacing * i + rng.uniform(-s.jitter_xy, s.jitter_xy)
        b = rng.uniform(-s.jitter_xy, s.jitter_xy)
        out.append(np.array([x0[0] + c * a - sn * b, x0[1] + sn * a + c * b,
                             se2.wrap(x0[2] + rng.uniform(-s.jitter_yaw, s.jitter_yaw))]))
    return np.array(out)


def view_covariance(res, cam, pan: float, pan_sigma: float, tilt_sigma: float) -> np.ndarray:
    """Joint (2m, 2m) covariance of one view's edges: the stereo's 2x2 blocks on the diagonal and
    the common head error off it, σ_pan² g_i g_jᵀ + σ_tilt² k_i k_jᵀ, with g = perp(p) and
    k = kz (cos pan, sin pan), kz = -Z y_row / f: the pan and tilt sensitivities of
    mobi_stereo.triangulation.head_to_base (pan axis at the base_link origin)."""
    m = len(res)
    if m == 0:
        return np.zeros((0, 0))
    g = np.column_stack([-res.xy[:, 1], res.xy[:, 0]])
    y_row = 0.5 * (res.left.row_top + res.left.row_bottom) + (res.row_offset - cam.cy)
    kz = -res.head_xz[:, 1] * y_row / cam.f
    k = kz[:, None] * np.array([math.cos(pan), math.sin(pan)])[None, :]
    G, Kv = g.reshape(-1), k.reshape(-1)
    R = pan_sigma ** 2 * np.outer(G, G) + tilt_sigma ** 2 * np.outer(Kv, Kv)
    for i in range(m):
        R[2 * i:2 * i + 2, 2 * i:2 * i + 2] = res.cov[i]
    return 0.5 * (R + R.T)


def stereo_run(world, seed: int, s: Fig11Settings = Fig11Settings()) -> dict:
    """Render and process every view of one seed's path. Returns truth poses and per stop a list
    of views {pan, pan_measured, xy, cov (2x2 blocks), R (joint), chars, truth ids}."""
    from mobi_sim.camera_model import RenderSettings, Scene, render_pair, truth_verticals
    from mobi_stereo.pipeline import CameraModel, StereoSettings, process_pair

    rig = _rig()
    cam = CameraModel(rig.f, rig.cx, rig.cy, rig.width, rig.height, rig.baseline)
    scene = Scene.from_world(world)
    st_all = RenderSettings(truth_min_contrast=0.0)
    settings = StereoSettings()
    rng = np.random.default_rng([seed, 11])
    poses = _truth_path(world, s, rng)
    stops = []
    for i, pose in enumerate(poses):
        views = []
        for pan in s.pans:
            left, right = render_pair(scene, pose, pan, 0.0, rig, RenderSettings(), rng)
            pan_m = pan + rng.normal(0.0, rig.angle_sigma)
            tilt_m = rng.normal(0.0, rig.angle_sigma)
            res = process_pair(left, right, cam, pan_m, tilt_m, settings, rig.angle_sigma, rig.head_height)
            keep = np.hypot(res.xy[:, 0], res.xy[:, 1]) <= s.max_range if len(res) else np.zeros(0, bool)
            sig_tilt = math.hypot(rig.angle_sigma, tilt_m) if abs(tilt_m) < settings.detilt_min_tilt else rig.angle_sigma
            R = view_covariance(res, cam, pan_m, rig.angle_sigma, sig_tilt)
            idx = np.nonzero(keep)[0]
            sel = np.concatenate([[2 * a, 2 * a + 1] for a in idx]).astype(int) if len(idx) else np.zeros(0, int)
            truth = truth_verticals(scene, pose, pan, 0.0, rig, st_all)
            A = np.array([[t.column_left, t.column_right] for t in truth]).reshape(-1, 2)
            tids = []
            for a in idx:
                c = np.array([res.column_left[a], res.column_right[a]])
                d = np.abs(A - c).max(axis=1) if len(A) else np.array([np.inf])
                j = int(np.argmin(d))
                tids.append(truth_id(truth[j]) if d[j] <= 2.0 else None)
            views.append(dict(pan=float(pan), pan_measured=float(pan_m), xy=res.xy[idx], cov=res.cov[idx],
                              R=R[np.ix_(sel, sel)], polarity=res.left.polarity[idx].astype(int),
                              grey_left=res.left.grey_left[idx].astype(float),
                              grey_right=res.left.grey_right[idx].astype(float),
                              contrast=res.left.contrast[idx].astype(float), truth=tids))
        stops.append(views)
    return dict(poses=poses, stops=stops, rig=rig)


def truth_id(t) -> str:
    """Truth edge id: owner@x,y (map) for fixed verticals; a round post's silhouette (which moves
    with the viewpoint) is one id per post and side, owner@silhouette."""
    if ".silhouette_" in t.owner:
        return f"{t.owner}@silhouette"
    return f"{t.owner}@{t.map_xy[0]:.3f},{t.map_xy[1]:.3f}"


def truth_verticals_all(scene):
    """(id, map_xy) of every candidate vertical of the scene (ids as in :func:`stereo_run`)."""
    return [(f"{o}@{v[0]:.3f},{v[1]:.3f}", (float(v[0]), float(v[1]))) for o, v in zip(scene.vertical_owner, scene.verticals)]


def odometry_legs(poses: np.ndarray, seed: int, s: Fig11Settings):
    """Odometry readings of the legs: true leg + a draw from the base's covariance model."""
    from mobi_base.odometry import OdometrySettings, step_covariance

    o = OdometrySettings()
    o = replace(o, q=o.q * s.heading_scale ** 2, k_phi=o.k_phi * s.heading_scale ** 2)
    rng = np.random.default_rng([seed, 7])
    links, covs = [], []
    for i in range(1, len(poses)):
        true = se2.compose(se2.inverse(poses[i - 1]), poses[i])
        d = np.array([true[0], true[1], true[2]])
        C = step_covariance(d, o)
        e = rng.multivariate_normal(np.zeros(3), C)
        m = true + e
        m[2] = se2.wrap(m[2])
        links.append(m)
        covs.append(C)
    return np.array(links), np.array(covs)


def _supported(filt: PairwiseFilter, last_obs, views, T, C, s: "Fig11Settings"):
    """The unambiguous matches of every view (χ²₂ 95 % gate, characteristics) around the prediction
    through T ± C: (tracks, z list, per-view index lists, Σ d²). A track is counted once."""
    tiers = prediction_tiers(filt, filt.predict(T, C), last_obs)
    tracks, z, sels, d2 = [], [], [], 0.0
    for vw in views:
        obs_e = _view_edges(vw)
        cr = correspond_tiers(tiers, obs_e, s.correspond)
        sel = [a for a in range(len(obs_e)) if cr.assign[a] is not None and cr.assign[a] not in tracks]
        for a in sel:
            tracks.append(cr.assign[a])
            z.append(vw["xy"][a])
            d2 += cr.d2[a]
        sels.append(sel)
    return tracks, z, sels, d2


def prediction_tiers(filt: PairwiseFilter, pred, last_obs, exclude=()) -> List[List[Edge]]:
    """The predictions ``filt.predict`` made, as correspondence tiers with the tracks' edge
    characteristics: [the previous stop's points, the older points carried into its frame]."""
    current = set(filt.keys)
    tiers: List[List[Edge]] = [[], []]
    for k, m, c in pred:
        if k in exclude:
            continue
        lo = last_obs[k]
        tiers[0 if k in current else 1].append(Edge(m, c, lo.polarity, lo.grey_left, lo.grey_right, lo.contrast, k))
    return tiers


def _view_edges(vw) -> List[Edge]:
    return [Edge(vw["xy"][a], vw["cov"][a], int(vw["polarity"][a]), float(vw["grey_left"][a]),
                 float(vw["grey_right"][a]), float(vw["contrast"][a])) for a in range(len(vw["xy"]))]


def one_point_motion(T, C, p, Pp, z, R, iterations: int = 5):
    """The motion T ± C updated by one correspondence alone: point p ± Pp of the earlier frame seen
    at z ± R from the new one (an iterated EKF on the 3 motion states; the point's uncertainty goes
    into the measurement noise). Returns (T', C')."""
    T0 = np.asarray(T, float)
    C0 = np.asarray(C, float)
    x = T0.copy()
    for _ in range(iterations):
        HX, Hp = observe_point_jacobians(x, p)
        S = HX @ C0 @ HX.T + Hp @ Pp @ Hp.T + R
        K = C0 @ HX.T @ np.linalg.inv(S)
        dx = x - T0
        dx[2] = se2.wrap(dx[2])
        nxt = T0 + K @ (np.asarray(z, float) - observe_point(x, p) + HX @ dx)
        nxt[2] = se2.wrap(nxt[2])
        step = nxt - x
        step[2] = se2.wrap(step[2])
        x = nxt
        if float(np.linalg.norm(step)) < 1e-9:
            break
    HX, Hp = observe_point_jacobians(x, p)
    S = HX @ C0 @ HX.T + Hp @ Pp @ Hp.T + R
    K = C0 @ HX.T @ np.linalg.inv(S)
    I_KH = np.eye(3) - K @ HX
    C1 = I_KH @ C0 @ I_KH.T + K @ (Hp @ Pp @ Hp.T + R) @ K.T
    return x, 0.5 * (C1 + C1.T)


def coarse_motion(filt: PairwiseFilter, pred, last_obs, views, T, C, s: "Fig11Settings"):
    """Pass 1 of the correspondence: a hypothesis search over the motion (one-point RANSAC, as in
    EKF SLAM: Civera et al. 2010), so that one leg's large odometry error does not leave every
    re-observation outside the gate -- and so that widening the gate does not turn every
    re-observation ambiguous instead.

    Candidates: every (observed edge, predicted point) pair whose characteristics agree and whose d²
    is inside the gate under the motion covariance inflated by ``coarse_gate_scale`` (ambiguous pairs
    included). Each candidate alone updates the motion (:func:`one_point_motion`); its support is the
    set of unambiguous matches (χ²₂ 95 % gate) around the prediction through that motion. The best
    hypothesis (most support, then least Σ d²) with at least two matches merges the motion
    provisionally from its support alone; pass 2 then decides every match around the prediction
    through that motion. A single match is enough only when it is the stop's one candidate point,
    with one candidate edge per view (``lone_match``). No hypothesis: the odometry (T, C) is returned."""
    import copy
    from scipy.linalg import block_diag
    T = np.asarray(T, float)
    C = np.asarray(C, float)
    wide = filt.predict(T, C * s.coarse_gate_scale)
    prior_keys, prior_y, prior_Py = filt.prior_points()
    keys = {k: a for a, k in enumerate(prior_keys)}
    best = None
    tried = set()
    cand_keys, cand_per_view = set(), []
    cands = []                                   # (view, edge, Edge, track, point, its covariance, T_h, C_h)
    for vw in views:
        cand_per_view.append(0)
        obs_e = _view_edges(vw)
        for a, o in enumerate(obs_e):
            for k, m, c in wide:
                lo = last_obs[k]
                p_e = Edge(m, c, lo.polarity, lo.grey_left, lo.grey_right, lo.contrast, k)
                if not characteristics_agree(o, p_e, s.correspond) or mahalanobis2(o, p_e) > s.correspond.gate:
                    continue
                cand_keys.add(k)
                cand_per_view[-1] += 1
                j = keys[k]
                p = prior_y[2 * j:2 * j + 2]
                Pp = prior_Py[2 * j:2 * j + 2, 2 * j:2 * j + 2]
                T_h, C_h = one_point_motion(T, C, p, Pp, o.mean, o.cov)
                cands.append((len(cand_per_view) - 1, a, o, k, p, Pp, T_h, C_h))
                sig = tuple(np.round(T_h / np.array([1e-3, 1e-3, 1e-4])).astype(int))
                if sig in tried:
                    continue
                tried.add(sig)
                tracks, z, sels, d2 = _supported(filt, last_obs, views, T_h, C_h, s)
                score = (len(tracks), -d2)
                if best is None or score > best[0]:
                    best = (score, tracks, z, sels)
    if s.pair_hypotheses and (best is None or len(best[1]) < 2):
        best = _pair_hypotheses(filt, last_obs, views, s, cands, best)
    # two matches make a hypothesis; one does only when the stop has one candidate point at all, and
    # one candidate edge in each view (lone_match): a frame tied to the map by one point, not by none
    lone = s.lone_match and len(cand_keys) == 1 and max(cand_per_view, default=0) == 1
    if best is None or len(best[1]) < (1 if lone else 2):
        return T, C
    _, tracks, z, sels = best
    blocks = []
    for vw, sel in zip(views, sels):
        idx = np.concatenate([[2 * a, 2 * a + 1] for a in sel]).astype(int) if sel else np.zeros(0, int)
        blocks.append(vw["R"][np.ix_(idx, idx)])
    f = copy.deepcopy(filt)
    info = f.step(T, C, tracks, np.concatenate(z), block_diag(*blocks))
    return info["posterior"]


#: χ²₂ 99.9 %: a two-point hypothesis's second candidate around the prediction through its first
PAIR_GATE = 13.815510557964274


def _pair_hypotheses(filt: PairwiseFilter, last_obs, views, s: "Fig11Settings", cands, best):
    """Pass 1's two-point hypotheses, tried when no one-point hypothesis found a second match: on
    a plane two points fix the motion (the minimal set of SE(2)); one fixes two of its three states,
    the odometry the third. After a leg whose heading is 3σ off, each candidate alone moves the
    motion only part of the way, and the other re-observations stay outside the χ²₂ gate around
    it (a default demo's stop F_4: points 1.3 m and 3.1 m away, each hypothesis supported by
    itself alone; docs/worldmodel.md). A pair of candidates on two different edges and two
    different points: the first updates the motion, the second must then fall inside the χ²₂
    99.9 % gate (:data:`PAIR_GATE`) around the prediction through it -- that prediction rests on
    an odometry prior several σ off, so its covariance is too small -- and updates it again; the
    support is counted around the result as for one point (χ²₂ 95 %). In F_4 of that demo the true
    pair scored 8.4 and 11.7 (both orders) and the pairs with a false candidate (a round pillar's
    edge seen from its other side) 25–105. Returns the best of ``best`` and the pairs."""
    n = len(cands)
    for i in range(n):
        vi, ai, oi, ki, _, _, T1, C1 = cands[i]      # the first candidate's one-point motion
        pred1 = {k: (m, c) for k, m, c in filt.predict(T1, C1)}
        for j in range(i + 1, n):
            vj, aj, oj, kj, pj, Pj, _, _ = cands[j]
            if kj == ki or (vj, aj) == (vi, ai) or kj not in pred1:
                continue
            m, c = pred1[kj]
            lo = last_obs[kj]
            if mahalanobis2(oj, Edge(m, c, lo.polarity, lo.grey_left, lo.grey_right, lo.contrast, kj)) > PAIR_GATE:
                continue
            T2, C2 = one_point_motion(T1, C1, pj, Pj, oj.mean, oj.cov)
            tracks, z, sels, d2 = _supported(filt, last_obs, views, T2, C2, s)
            score = (len(tracks), -d2)
            if best is None or score > best[0]:
                best = (score, tracks, z, sels)
    return best


def build_problem(run_data: dict, links: np.ndarray, covs: np.ndarray, s: Fig11Settings):
    """Correspondence and the pairwise filter online, stop after stop (the node's own loop,
    :class:`mobi_worldmodel.online.WorldModelCore`). Returns (problem, filter, stats)."""
    from .online import WorldModelCore

    core = WorldModelCore(s)
    for i, views in enumerate(run_data["stops"]):
        core.add_stop(None if i == 0 else links[i - 1], None if i == 0 else covs[i - 1], views)
    return core.prob, core.filt, core.counts


def _truth_in_f0(run_data):
    X0 = run_data["poses"][0]
    return np.array([se2.compose(se2.inverse(X0), p) for p in run_data["poses"]])


def _point_truth_f0(prob: Problem, X0) -> Dict[int, Optional[np.ndarray]]:
    """track -> true position in F_0 (majority truth id of its observations; None if unlabelled or mixed)."""
    out = {}
    for t, ks in prob.tracks().items():
        ids = [prob.observations[k].truth for k in ks]
        if any(x is None for x in ids) or len(set(ids)) != 1 or ids[0].endswith("@silhouette"):
            out[t] = None
            continue
        xy = np.array([float(v) for v in ids[0].rsplit("@", 1)[1].split(",")])
        c, s = math.cos(X0[2]), math.sin(X0[2])
        d = xy - X0[:2]
        out[t] = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
    return out


def score(prob: Problem, est: Estimate, truth_poses: np.ndarray, pts_truth, merged: set) -> dict:
    e = se2.difference(est.poses[-1], truth_poses[-1])
    C = est.pose_covs[-1]
    nees = float(e @ np.linalg.solve(C, e)) if np.all(np.linalg.eigvalsh(C) > 0) else float("nan")
    errs = [np.linalg.norm(est.points[t][0] - pts_truth[t]) for t in merged if pts_truth.get(t) is not None and t in est.points]
    pn = [float((est.points[t][0] - pts_truth[t]) @ np.linalg.solve(est.points[t][1], est.points[t][0] - pts_truth[t]))
          for t in merged if pts_truth.get(t) is not None and t in est.points and np.linalg.det(est.points[t][1]) > 0]
    return {"final_pos_err_m": float(np.hypot(e[0], e[1])), "final_yaw_err_rad": float(abs(e[2])), "nees": nees,
            "final_error": e.tolist(), "points_rms_m": float(np.sqrt(np.mean(np.square(errs)))) if errs else float("nan"),
            "points_nees": float(np.mean(pn)) if pn else float("nan"), "n_points": len(errs)}


def correspondence_score(prob: Problem) -> dict:
    """Decided matches that are true (truth ids), and true re-observations that were matched.

    A re-observation is an observation whose truth id was already observed at this stop by an
    earlier view or at the previous stop (the candidates the correspondence is offered)."""
    first_truth = {}
    seen_at: Dict[str, set] = {}
    tp = fp = reobs = reobs_matched = 0
    order = sorted(range(len(prob.observations)), key=lambda k: (prob.observations[k].frame, prob.observations[k].view))
    for k in order:
        o = prob.observations[k]
        if o.status == "matched":
            ok = o.truth is not None and first_truth.get(o.track) == o.truth
            tp += ok
            fp += not ok
        if o.truth is not None:
            fr = seen_at.get(o.truth, set())
            if o.frame in fr or (o.frame - 1) in fr:
                reobs += 1
                reobs_matched += o.status == "matched" and first_truth.get(o.track) == o.truth
            seen_at.setdefault(o.truth, set()).add(o.frame)
        first_truth.setdefault(o.track, o.truth)
    return {"matches": tp + fp, "true_matches": tp, "precision": tp / (tp + fp) if tp + fp else float("nan"),
            "reobservations": reobs, "reobservations_matched": reobs_matched,
            "recall": reobs_matched / reobs if reobs else float("nan")}


def evaluate(rd: dict, links: np.ndarray, covs: np.ndarray, s: Fig11Settings, seed: int = 0) -> dict:
    """Everything after the stereo: the online loop (correspondence + pairwise), then (b) and (c) on
    the same decided problem, each scored against the truth. ``rd``: {"poses": (n, 3) true stop poses
    in the world, "stops": per stop the views (with "truth" edge ids, None where unknown)}."""
    t0 = time.monotonic()
    truth = _truth_in_f0(rd)
    prob, filt, counts = build_problem(rd, links, covs, s)
    est = {"odometry": odometry_only(prob), "pairwise": filt.estimate()}
    t1 = time.monotonic()
    # (b), (c): each on the decided tracks, then again without those that are not one fixed point
    probs = {"odometry": prob, "pairwise": prob}
    est["full"], probs["full"], _ = fixed_points(lambda p: full_ekf(p, s.merge), prob, s.fixed_point_p)
    t2 = time.monotonic()
    est["batch"], probs["batch"], _ = fixed_points(batch, prob, s.fixed_point_p)
    t3 = time.monotonic()
    pts_truth = _point_truth_f0(prob, rd["poses"][0])
    merged = merged_tracks(prob)
    scores = {}
    for k, e in est.items():
        pk = probs[k]
        scores[k] = score(pk, e, truth, pts_truth if pk is prob else _point_truth_f0(pk, rd["poses"][0]),
                          merged if pk is prob else merged_tracks(pk))
        scores[k]["not_fixed"] = len(e.info.get("not_fixed", []))
    out = {"seed": seed, "problem": prob, "problems": probs, "estimates": est, "truth_poses": truth,
           "points_truth": pts_truth,
           "merged": merged, "scores": scores, "correspondence": correspondence_score(prob), "counts": counts,
           "times_s": {"stereo": 0.0, "correspond_pairwise": t1 - t0, "full": t2 - t1, "batch": t3 - t2},
           "run": rd}
    return out


def settings_json(s: Fig11Settings) -> dict:
    """The settings as JSON (the map file keeps the ones that made it: :func:`evaluate_recorded`)."""
    return asdict(s)


def settings_from_json(d: dict) -> Fig11Settings:
    """Inverse of :func:`settings_json`. Raises ValueError on an unknown or malformed field."""
    try:
        d = dict(d)
        merge, corr = MergeSettings(**d.pop("merge")), CorrespondSettings(**d.pop("correspond"))
        if "pans" in d:
            d["pans"] = tuple(float(p) for p in d["pans"])
        return Fig11Settings(**d, merge=merge, correspond=corr)
    except (KeyError, TypeError) as e:
        raise ValueError(f"settings: {type(e).__name__}: {e}") from None


def label_views(views: List[dict], pose: np.ndarray, scene, p: float = 0.999,
                silhouette_sigma: float = 0.02) -> List[dict]:
    """Truth ids for a recorded stop's edges (scoring only), as :func:`stereo_run` names them. An
    edge is the fixed vertical of the scene (:func:`truth_verticals_all`), or the left or right
    silhouette of a round post (its tangent point seen from the stop, ``silhouette_sigma`` added for
    the two cameras' rays meeting behind it), that its position, carried into the world through
    the stop's true ``pose``, falls on within the χ²₂ ``p`` gate of its covariance, if exactly one
    does; otherwise None (clutter, or two candidates at once)."""
    gate = chi2.ppf(p, 2)
    cands = [(i, v, 0.0) for i, v in truth_verticals_all(scene)]
    for owner, (px, py, r) in zip(scene.post_owner, scene.posts):
        dv = np.array([px, py]) - pose[:2]
        d = float(np.hypot(*dv))
        if d <= r:
            continue
        a, base, t = math.asin(r / d), math.atan2(dv[1], dv[0]), math.sqrt(d * d - r * r)
        for name, ang in (("left", base + a), ("right", base - a)):      # ccw (viewer's left) / cw tangent
            cands.append((f"{owner}.silhouette_{name}@silhouette",
                          (pose[0] + t * math.cos(ang), pose[1] + t * math.sin(ang)), silhouette_sigma ** 2))
    ids = [c[0] for c in cands]
    V = np.array([c[1] for c in cands], float).reshape(-1, 2)
    extra = np.array([c[2] for c in cands], float)
    c, sn = math.cos(pose[2]), math.sin(pose[2])
    Rot = np.array([[c, -sn], [sn, c]])
    out = []
    for vw in views:
        tids = []
        for xy, C in zip(np.asarray(vw["xy"], float).reshape(-1, 2), np.asarray(vw["cov"], float).reshape(-1, 2, 2)):
            d = V - (pose[:2] + Rot @ xy)
            Cw = Rot @ C @ Rot.T
            d2 = np.array([dk @ np.linalg.solve(Cw + e * np.eye(2), dk) for dk, e in zip(d, extra)])
            hit = np.nonzero(d2 <= gate)[0]
            tids.append(ids[int(hit[0])] if len(hit) == 1 else None)
        out.append(dict(vw, truth=tids))
    return out


def evaluate_recorded(snapshot: dict, truth_poses: np.ndarray, world, settings: Optional[Fig11Settings] = None,
                      seed: int = 0) -> dict:
    """The experiment's evaluation of a run through the real processes: the world model's map file
    (``worldmodel/save`` or the node's snapshot: every stop's odometry link and views as the node
    received them) and the true pose of each stop in the world (from ``sim/ground_truth``; scoring
    only). The views are labelled with :func:`label_views` and :func:`evaluate` re-runs the online
    loop, (b) and (c) on them. With the settings the map file records, (a) equals the node's."""
    from mobi_sim.camera_model import Scene

    from .online import WorldModelCore

    if settings is None:
        settings = settings_from_json(snapshot["settings"]) if "settings" in snapshot else Fig11Settings()
    core, names, _ = WorldModelCore.from_json(snapshot, settings)
    truth_poses = np.asarray(truth_poses, float).reshape(-1, 3)
    if len(truth_poses) != core.n_frames:
        raise ValueError(f"{len(truth_poses)} true poses for {core.n_frames} stops")
    scene = Scene.from_world(world)
    rd = {"poses": truth_poses,
          "stops": [label_views(st["views"], truth_poses[i], scene) for i, st in enumerate(core.stops)]}
    links = np.array([st["T"] for st in core.stops[1:]]).reshape(-1, 3)
    covs = np.array([st["C"] for st in core.stops[1:]]).reshape(-1, 3, 3)
    out = evaluate(rd, links, covs, settings, seed)
    out["frames"] = names
    return out


def run_seed(world, seed: int, s: Fig11Settings = Fig11Settings(), variants: bool = True) -> dict:
    """One seed end to end; returns a dict with the problem, estimates, scores (JSON-ready parts)."""
    t0 = time.monotonic()
    rd = stereo_run(world, seed, s)
    t_stereo = time.monotonic() - t0
    links, covs = odometry_legs(rd["poses"], seed, s)
    out = evaluate(rd, links, covs, s, seed)
    out["times_s"]["stereo"] = t_stereo
    truth = out["truth_poses"]
    if variants:            # heading noise x4 on the same images: single-step EKF against IEKF
        s4 = replace(s, heading_scale=4.0 * s.heading_scale)
        l4, c4 = odometry_legs(rd["poses"], seed, s4)
        v = {}
        for name, it in (("ekf_single_step", 1), ("iekf", s.merge.iterations)):
            s_it = replace(s4, merge=replace(s.merge, iterations=it))
            p4, f4, _ = build_problem(rd, l4, c4, s_it)
            merged4 = {t for t, ks in p4.tracks().items() if len({p4.observations[k].frame for k in ks}) > 1}
            v[name] = score(p4, f4.estimate(), truth, _point_truth_f0(p4, rd["poses"][0]), merged4)
        # the same contrast in (b), which is not conservative by construction as the chained (a) is
        for name, it in (("full_ekf_single_step", 1), ("full_iekf", s.merge.iterations)):
            e4, pk, _ = fixed_points(lambda p: full_ekf(p, replace(s.merge, iterations=it)), p4, s.fixed_point_p)
            v[name] = score(pk, e4, truth, _point_truth_f0(pk, rd["poses"][0]), merged_tracks(pk))
        odo = odometry_only(p4)
        v["odometry"] = score(p4, odo, truth, {}, set())
        v["max_heading_err_deg"] = float(np.degrees(np.max(np.abs(se2.wrap(odo.poses[:, 2] - truth[:, 2])))))
        v["max_leg_heading_err_deg"] = float(np.degrees(np.max(np.abs(se2.wrap(
            l4[:, 2] - np.array([se2.compose(se2.inverse(truth[i]), truth[i + 1])[2] for i in range(len(l4))]))))))
        out["heading_x4"] = v
    return out


def merged_tracks(prob: Problem) -> set:
    """The tracks seen from more than one frame."""
    return {t for t, ks in prob.tracks().items() if len({prob.observations[k].frame for k in ks}) > 1}


def seed_json(r: dict) -> dict:
    prob: Problem = r["problem"]
    d = prob.to_json()
    d["seed"] = r["seed"]
    d["per_stop_counts"] = r["counts"]
    d["estimates"] = {}
    for k, e in r["estimates"].items():
        tracks = r.get("problems", {}).get(k, prob).tracks()
        d["estimates"][k] = {"poses": e.poses.tolist(), "pose_covs": e.pose_covs.tolist(),
                             "points": [{"track": t, "mean": p.tolist(), "cov": c.tolist(),
                                         "frames_seen": len({prob.observations[j].frame for j in tracks[t]}),
                                         "observations": len(tracks[t])}
                                        for t, (p, c) in sorted(e.points.items())]}
        if "not_fixed" in e.info:
            d["estimates"][k]["not_fixed"] = list(e.info["not_fixed"])
        if e.links is not None:
            d["estimates"][k]["links"] = e.links.tolist()
            d["estimates"][k]["link_covs"] = e.link_covs.tolist()
    d["truth"] = {"poses": r["truth_poses"].tolist(), "poses_map": r["run"]["poses"].tolist(),
                  "points": [{"track": t, "mean": (p.tolist() if p is not None else None)} for t, p in sorted(r["points_truth"].items())],
                  "observations": [{"id": k, "truth": o.truth} for k, o in enumerate(prob.observations)]}
    d["scores"] = r["scores"]
    d["correspondence_score"] = r["correspondence"]
    if "heading_x4" in r:
        d["heading_x4"] = r["heading_x4"]
    return d


def summarize(results: List[dict], world_name: str) -> dict:
    N = len(results)
    names = ["odometry", "pairwise", "full", "batch"]
    m = {"seeds": N, "world": world_name, "estimators": {}, "points_rms_m": {}}
    for k in names:
        sc = [r["scores"][k] for r in results]
        m["estimators"][k] = {"final_pos_err_m": float(np.mean([x["final_pos_err_m"] for x in sc])),
                              "final_yaw_err_rad": float(np.mean([x["final_yaw_err_rad"] for x in sc])),
                              "nees": float(np.nanmean([x["nees"] for x in sc])),
                              "final_pos_rmse_m": float(np.sqrt(np.mean([x["final_pos_err_m"] ** 2 for x in sc]))),
                              "points_nees": float(np.nanmean([x["points_nees"] for x in sc])) if k != "odometry" else None,
                              "not_fixed_per_seed": float(np.mean([x.get("not_fixed", 0) for x in sc]))}
        m["points_rms_m"][k] = float(np.sqrt(np.nanmean([x["points_rms_m"] ** 2 for x in sc])))
    lo, hi = chi2.ppf([0.025, 0.975], 3 * N) / N
    m["nees_band_95"] = [float(lo), float(hi)]
    e = m["estimators"]
    m["ratios"] = {"pairwise_over_odometry": e["pairwise"]["final_pos_err_m"] / e["odometry"]["final_pos_err_m"],
                   "pairwise_over_batch": e["pairwise"]["final_pos_err_m"] / e["batch"]["final_pos_err_m"],
                   "full_over_batch": e["full"]["final_pos_err_m"] / e["batch"]["final_pos_err_m"]}
    cs = [r["correspondence"] for r in results]
    tm, mm = sum(c["true_matches"] for c in cs), sum(c["matches"] for c in cs)
    rm, ro = sum(c["reobservations_matched"] for c in cs), sum(c["reobservations"] for c in cs)
    m["correspondence"] = {"precision": tm / mm if mm else None, "recall": rm / ro if ro else None,
                           "matches": mm, "reobservations": ro,
                           "per_view_mean": {k: float(np.mean([c[k] / c["views"] for r in results for c in r["counts"]]))
                                             for k in ("matched", "new", "rejected", "edges")}}
    if all("heading_x4" in r for r in results):
        v = {}
        for k in ("odometry", "ekf_single_step", "iekf", "full_ekf_single_step", "full_iekf"):
            sc = [r["heading_x4"][k] for r in results if k in r["heading_x4"]]
            v[k] = {"final_pos_err_m": float(np.mean([x["final_pos_err_m"] for x in sc])),
                    "final_yaw_err_rad": float(np.mean([x["final_yaw_err_rad"] for x in sc])),
                    "nees": float(np.nanmean([x["nees"] for x in sc]))}
        v["max_leg_heading_err_deg_mean"] = float(np.mean([r["heading_x4"]["max_leg_heading_err_deg"] for r in results]))
        v["max_heading_err_deg_mean"] = float(np.mean([r["heading_x4"]["max_heading_err_deg"] for r in results]))
        m["heading_noise_x4"] = v
    m["per_seed"] = [{"seed": r["seed"], **{k: {kk: r["scores"][k][kk] for kk in ("final_pos_err_m", "final_yaw_err_rad", "nees", "points_rms_m")}
                                            for k in names}, "correspondence": r["correspondence"]} for r in results]
    m["times_s_mean"] = {k: float(np.mean([r["times_s"][k] for r in results])) for k in results[0]["times_s"]}
    return m


def run(seeds: List[int], out, world: Optional[str] = None, settings: Fig11Settings = Fig11Settings(),
        variants: bool = True, figures: bool = True) -> int:
    """The experiment command. Prints one line per seed; returns 0 when it ran."""
    from mobi_sim.world import load_world

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    w = load_world(world) if world else load_world()
    t0 = time.monotonic()
    results = []
    for n, seed in enumerate(seeds):
        t = time.monotonic()
        r = run_seed(w, seed, settings, variants)
        (out / f"seed{seed}.json").write_text(json.dumps(seed_json(r)))
        sc = r["scores"]
        cs = r["correspondence"]
        print(f"[fig11] {n + 1}/{len(seeds)} seed {seed}: final position error odometry "
              f"{100 * sc['odometry']['final_pos_err_m']:.1f} cm, pairwise {100 * sc['pairwise']['final_pos_err_m']:.1f}, "
              f"full {100 * sc['full']['final_pos_err_m']:.1f}, batch {100 * sc['batch']['final_pos_err_m']:.1f}; NEES "
              f"{sc['pairwise']['nees']:.2f}/{sc['full']['nees']:.2f}/{sc['batch']['nees']:.2f}; matches "
              f"{cs['true_matches']}/{cs['matches']} true, {cs['reobservations_matched']}/{cs['reobservations']} re-observations "
              f"[{time.monotonic() - t:.1f} s]", flush=True)
        if n == 0 and figures:
            from .figures import fig4, fig10, fig11
            paths = [fig11(r, w, out / "fig11.png"), fig10(r, out / "fig10.png"), fig4(r, out / "fig4.png")]
            print(f"[fig11] figures of seed {seed}: {', '.join(str(p) for p in paths)}", flush=True)
        for k in ("problem", "run"):
            r.pop(k)
        results.append(r)
    m = summarize(results, w.name)
    m["wall_s"] = time.monotonic() - t0
    (out / "metrics.json").write_text(json.dumps(m, indent=2))
    e = m["estimators"]
    print(f"[fig11] {len(seeds)} seeds in {m['wall_s']:.0f} s: final position error (mean) odometry "
          f"{100 * e['odometry']['final_pos_err_m']:.1f} cm, pairwise {100 * e['pairwise']['final_pos_err_m']:.2f}, "
          f"full {100 * e['full']['final_pos_err_m']:.2f}, batch {100 * e['batch']['final_pos_err_m']:.2f}; "
          f"NEES pairwise {e['pairwise']['nees']:.2f}, full {e['full']['nees']:.2f} (band {m['nees_band_95'][0]:.2f}.."
          f"{m['nees_band_95'][1]:.2f}); merged points RMS pairwise {100 * m['points_rms_m']['pairwise']:.2f} cm, "
          f"odometry {100 * m['points_rms_m']['odometry']:.2f} cm; correspondence precision "
          f"{m['correspondence']['precision']:.3f}, recall {m['correspondence']['recall']:.3f}", flush=True)
    print(f"[fig11] wrote {out / 'metrics.json'}", flush=True)
    return 0
