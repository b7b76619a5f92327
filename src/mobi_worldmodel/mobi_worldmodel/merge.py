"""Merging repeated views (paper §5, Fig 10; SCIENCE.md §8). Pure module: numpy + scipy.

Measurement model (frames.observe_point): a point p (2,) of a parent frame seen from pose X = (t, phi)
(3,) in that frame is z = h(X, p) = R(phi)ᵀ (p - t) + v, v ~ N(0, R_view); the observations of one
stereo view share one R_view (2m, 2m) (common head-angle error).

Three estimators over the same :class:`~mobi_worldmodel.problem.Problem`:

(a) :class:`PairwiseFilter` -- the paper's filter. At stop i the state is x = [T_{i-1,i} (3), the
    points seen from the earlier stop C_j (2 each, in F_{i-1}), the points new at stop i N_k (2
    each, in F_i)]; prior x0 = [odometry T, the previous step's estimates of the points in F_{i-1}
    with their joint covariance, the first observation of each new point with a flat prior
    (``flat_sigma``)], block-diagonal between T and the points (the paper assumes them
    independent). Measurements: every observation of stop i, z = h(T, C_j) or z = N_k. Update by
    :func:`iekf_update` (iterated, Joseph form). The points observed at stop i are then carried into
    F_i, y = [h(T, C_j); N_k], Cov y = G P Gᵀ, as the prior of the next stop (their correlation with
    T_{i-1,i} dropped: the chaining approximation). Poses in map compound the merged links as
    independent. Cost per stop: O((points in view)³), flat in the number of stops.
(b) :func:`full_ekf` -- one joint state [X_1 .. X_n (poses in map), every point (map)], augmented by
    odometry (X_i = X_{i-1} ⊕ T, exact first-order cross terms) and updated by the same IEKF at
    every stop. Cost grows with the map.
(c) :func:`batch` -- nonlinear least squares over the same residuals (odometry whitened by its
    covariance, each view by its joint covariance), scipy.optimize.least_squares, X_0 = 0 fixed;
    covariance (JᵀJ)⁻¹ at the optimum.

:func:`fixed_points` runs (b) or (c) again without the tracks whose observations are not one fixed
point: a track seen from two frames or more whose residuals about the estimate, Σ rᵀ R⁻¹ r over its n
observations (each against its own 2x2 R), exceed χ²_{2n-2} at level p (0.999) (a round post's
silhouette slides round the post as the robot moves; one edge taken for another). Their
observations become once-seen points (status ``moving``).

:func:`iekf_update` (Bell & Cathey's iterated EKF, a Gauss-Newton on the MAP cost)::

    K_k  = P0 H_kᵀ (H_k P0 H_kᵀ + R)⁻¹                 H_k = dh/dx at x_k
    x_k+1 = x0 + K_k (z - h(x_k) - H_k (x0 - x_k))     (angles wrapped)
    P    = (I - K H) P0 (I - K H)ᵀ + K R Kᵀ             Joseph form at the last linearisation

With ``iterations=1`` it is the ordinary EKF update. The Joseph form keeps P symmetric positive
definite for any gain, where P0 - K H P0 loses symmetry and definiteness to round-off.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
from scipy.optimize import least_squares

from mobi_common import se2

from .frames import observe_point, observe_point_jacobians, transform_point, transform_point_jacobians
from .problem import Problem

__all__ = ["MergeSettings", "iekf_update", "Estimate", "PairwiseFilter", "pairwise", "full_ekf",
           "batch", "odometry_only", "view_blocks", "track_misfit", "inconsistent_tracks", "split_tracks", "fixed_points"]


@dataclass(frozen=True)
class MergeSettings:
    """Settings of the three estimators."""

    iterations: int = field(default=10, metadata={"description": "IEKF iterations at most (1 = plain EKF)"})
    tol: float = field(default=1e-10, metadata={"description": "IEKF convergence: step norm [m, rad]"})
    flat_sigma: float = field(default=10.0, metadata={"description": "prior sigma of a point seen for the first time [m]"})
    reacquire_frames: int = field(default=8, metadata={
        "description": "points last seen up to this many stops before the previous one are offered to the next stop "
                       "again, carried through the merged links (0: only the previous stop's points)"})
    reacquire_range: float = field(default=9.0, metadata={
        "description": "... if they lie within this distance of the previous stop [m]"})

    def __post_init__(self):
        if (int(self.iterations) < 1 or not self.tol > 0 or not self.flat_sigma > 0 or int(self.reacquire_frames) < 0
                or not self.reacquire_range >= 0):
            raise ValueError(f"bad MergeSettings {self}")


def _symm(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + P.T)


def iekf_update(x0: np.ndarray, P0: np.ndarray, z: np.ndarray, R: np.ndarray,
                h: Callable[[np.ndarray], Tuple[np.ndarray, np.ndarray]], angle_idx: Sequence[int] = (),
                iterations: int = 10, tol: float = 1e-10) -> Tuple[np.ndarray, np.ndarray, int]:
    """Iterated EKF update of (x0 (n,), P0 (n, n)) by z (m,) with noise R (m, m); h(x) -> (h (m,), H (m, n)).

    Returns (x, P, iterations used). ``angle_idx``: state components wrapped to (-pi, pi].
    """
    x0 = np.asarray(x0, dtype=float)
    ai = np.asarray(angle_idx, dtype=int)
    x = x0.copy()
    n = len(x0)
    K = H = None
    used = 0
    for used in range(1, int(iterations) + 1):
        hx, H = h(x)
        S = H @ P0 @ H.T + R                               # S = H P0 Hᵀ + R
        K = np.linalg.solve(S, H @ P0).T                  # K = P0 Hᵀ S⁻¹ (S, P0 symmetric)
        dx0 = x0 - x
        if len(ai):
            dx0[ai] = se2.wrap(dx0[ai])
        x_new = x0 + K @ (z - hx - H @ dx0)                # Gauss-Newton step on the MAP cost
        if len(ai):
            x_new[ai] = se2.wrap(x_new[ai])
        d = x_new - x
        if len(ai):
            d[ai] = se2.wrap(d[ai])
        x = x_new
        if np.linalg.norm(d) < tol:
            break
    A = np.eye(n) - K @ H
    P = A @ P0 @ A.T + K @ R @ K.T                         # Joseph form
    return x, _symm(P), used


def view_blocks(problem: Problem, obs_idx: Sequence[int]) -> np.ndarray:
    """Joint noise covariance (2m, 2m) of observations ``obs_idx``: their views' joint blocks,
    zero between views."""
    m = len(obs_idx)
    R = np.zeros((2 * m, 2 * m))
    pos = {k: r for r, k in enumerate(obs_idx)}
    for vw in problem.views:
        rows = [(pos[k], a) for a, k in enumerate(vw.obs) if k in pos]
        for r1, a1 in rows:
            for r2, a2 in rows:
                R[2 * r1:2 * r1 + 2, 2 * r2:2 * r2 + 2] = vw.cov[2 * a1:2 * a1 + 2, 2 * a2:2 * a2 + 2]
    return R


@dataclass
class Estimate:
    """Poses of the frames in map (n, 3), their covariances (n, 3, 3), points in map per track."""

    poses: np.ndarray
    pose_covs: np.ndarray
    points: Dict[int, Tuple[np.ndarray, np.ndarray]]
    links: Optional[np.ndarray] = None          # merged T_{i-1,i} (n-1, 3) (pairwise)
    link_covs: Optional[np.ndarray] = None
    info: dict = field(default_factory=dict)


def _compound_chain(links: np.ndarray, covs: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    n = len(links) + 1
    P = np.zeros((n, 3))
    C = np.zeros((n, 3, 3))
    for i in range(1, n):
        P[i], C[i] = se2.compose_cov(P[i - 1], C[i - 1], links[i - 1], covs[i - 1])
    return P, C


def _to_map(X, CX, p, Cp) -> Tuple[np.ndarray, np.ndarray]:
    gT, gp = transform_point_jacobians(X, p)
    return transform_point(X, p), _symm(gT @ CX @ gT.T + gp @ Cp @ gp.T)


def odometry_only(problem: Problem) -> Estimate:
    """Poses by compounding the odometry; each point = mean of its observations placed by them."""
    P, C = _compound_chain(problem.links, problem.link_covs)
    pts = {}
    for t, ks in problem.tracks().items():
        placed = [_to_map(P[problem.observations[k].frame], C[problem.observations[k].frame],
                          problem.observations[k].mean, problem.observations[k].cov) for k in ks]
        pts[t] = (np.mean([p for p, _ in placed], axis=0), placed[0][1])
    return Estimate(P, C, pts)


# ----------------------------------------------------------------------------------------------
# (a) the pairwise filter

class PairwiseFilter:
    """The paper's chained two-view filter. Feed stops in order with :meth:`step`.

    Attributes after each step: ``keys`` (tracks seen at the current stop), ``y`` (2m,) their
    positions in the current frame, ``Py`` (2m, 2m); ``estimates[track] = (frame, xy, cov)`` the
    latest estimate of every track in the frame of its last stop.

    Reacquisition (the relational map's query "where is point j in frame k"): a point last seen at
    an earlier stop F_f (up to ``reacquire_frames`` before the current one, within
    ``reacquire_range`` of it) is offered to the next stop too, carried into the current frame
    through the merged links T_{f,f+1} .. with their covariances compounded onto its own. When the
    next stop sees it again it joins that step's state as a prior point, like the current stop's
    points; the correlation between the carried point and the links it rode on is dropped (the
    chaining approximation again). Correspondence tries these older points only for the
    observations that have no candidate among the current stop's points (online.py).
    """

    def __init__(self, settings: MergeSettings = MergeSettings()):
        self.s = settings
        self.frame = -1
        self.keys: List[int] = []
        self.y = np.zeros(0)
        self.Py = np.zeros((0, 0))
        self.estimates: Dict[int, Tuple[int, np.ndarray, np.ndarray]] = {}
        self.links: List[np.ndarray] = []
        self.link_covs: List[np.ndarray] = []
        self.steps: List[dict] = []
        self._prior_cache = None         # (frame, the reacquirable older points carried into it)
        self._last_frame: Dict[int, set] = {}   # frame -> the tracks whose latest estimate is in it

    def predict(self, T, C) -> List[Tuple[int, np.ndarray, np.ndarray]]:
        """The points the next stop may see again -- the current stop's (``keys``) first, then the
        reacquirable older ones -- seen from the next frame at T (3,) ± C (3, 3): [(key, mean, cov)]."""
        keys, y, Py = self.prior_points()
        out = []
        for a, key in enumerate(keys):
            p = y[2 * a:2 * a + 2]
            HX, Hp = observe_point_jacobians(T, p)
            cov = HX @ C @ HX.T + Hp @ Py[2 * a:2 * a + 2, 2 * a:2 * a + 2] @ Hp.T
            out.append((key, observe_point(T, p), _symm(cov)))
        return out

    def prior_points(self, extra: Sequence[int] = ()) -> Tuple[List[int], np.ndarray, np.ndarray]:
        """(keys, y (2m,), Py (2m, 2m)) in the current frame: the current stop's points with their
        joint covariance, then the older points within reach (reacquisition; block-diagonal), then
        any other earlier track named in ``extra`` however old (a recorded problem's decision)."""
        if self.frame < 0:
            return [], np.zeros(0), np.zeros((0, 0))
        cached = getattr(self, "_prior_cache", None)
        if cached is None or cached[0] != self.frame:
            old = self._carried(self._recent_tracks(), self.s.reacquire_range)
            cached = (self.frame, old)
            self._prior_cache = cached
        old = dict(cached[1])
        current = set(self.keys)
        more = [k for k in extra if k not in current and k not in old and k in self.estimates]
        if more:
            old.update(self._carried(more, None))
        keys = list(self.keys) + [k for k in old if k not in current]
        n0 = len(self.keys)
        y = np.zeros(2 * len(keys))
        Py = np.zeros((2 * len(keys), 2 * len(keys)))
        y[:2 * n0] = self.y
        Py[:2 * n0, :2 * n0] = self.Py
        for b, k in enumerate(keys[n0:], start=n0):
            y[2 * b:2 * b + 2], Py[2 * b:2 * b + 2, 2 * b:2 * b + 2] = old[k]
        return keys, y, Py

    def _recent_tracks(self) -> List[int]:
        current = set(self.keys)         # the last few frames' tracks only: the cost stays flat in the stops
        return [k for f in range(max(0, self.frame - int(self.s.reacquire_frames)), self.frame)
                for k in sorted(self._last_frame.get(f, ())) if k not in current]

    def _set_estimate(self, k: int, frame: int, xy: np.ndarray, cov: np.ndarray) -> None:
        old = self.estimates.get(k)
        if old is not None:
            self._last_frame.get(old[0], set()).discard(k)
        self.estimates[k] = (frame, xy, cov)
        self._last_frame.setdefault(frame, set()).add(k)

    def _carried(self, tracks: Sequence[int], max_range: Optional[float]) -> Dict[int, Tuple[np.ndarray, np.ndarray]]:
        """Earlier tracks' estimates carried into the current frame: {track: (xy, cov)}."""
        chain: Dict[int, Tuple[np.ndarray, np.ndarray]] = {self.frame: (np.zeros(3), np.zeros((3, 3)))}
        out = {}
        for k in sorted(tracks, key=lambda t: -self.estimates[t][0]):
            f, p, Cp = self.estimates[k]
            g = min(chain)
            while g > f:                      # T_{g-1,current} = T_{g-1,g} ⊕ T_{g,current}
                chain[g - 1] = se2.compose_cov(self.links[g - 1], self.link_covs[g - 1], *chain[g])
                g -= 1
            X, CX = chain[f]
            q = observe_point(X, p)
            if max_range is not None and float(np.hypot(*q)) > max_range:
                continue
            HX, Hp = observe_point_jacobians(X, p)
            out[k] = (q, _symm(HX @ CX @ HX.T + Hp @ Cp @ Hp.T))
        return out

    def step(self, T, C, tracks: Sequence[int], z: np.ndarray, R: np.ndarray) -> dict:
        """Merge one stop: odometry T_{i-1,i} (3,) ± C (3, 3) (ignored at the first stop, pass None),
        observations of tracks ``tracks`` (m,) stacked in z (2m,) with joint noise R (2m, 2m)."""
        first = self.frame < 0
        prior_keys, prior_y, prior_Py = [], np.zeros(0), np.zeros((0, 0))
        if not first:                  # the current stop's points, and the older ones seen again
            keys, y_all, P_all = self.prior_points(extra=tracks)
            seen_now = set(tracks)
            sel = [a for a, k in enumerate(keys) if a < len(self.keys) or k in seen_now]
            prior_keys = [keys[a] for a in sel]
            idx = np.array([[2 * a, 2 * a + 1] for a in sel], int).reshape(-1)
            prior_y, prior_Py = y_all[idx], P_all[np.ix_(idx, idx)]
        pidx = {k: a for a, k in enumerate(prior_keys)}
        new_keys: List[int] = []
        for k in tracks:
            if k not in pidx and k not in new_keys:
                new_keys.append(k)
        nT = 0 if first else 3
        nC = 2 * len(prior_keys)
        nidx = {k: a for a, k in enumerate(new_keys)}
        n = nT + nC + 2 * len(new_keys)
        x0 = np.zeros(n)
        P0 = np.zeros((n, n))
        if not first:
            x0[:3] = T
            P0[:3, :3] = C
            x0[3:3 + nC] = prior_y
            P0[3:3 + nC, 3:3 + nC] = prior_Py
        for r, k in enumerate(tracks):                       # flat prior at the first observation
            if k in nidx and not np.any(P0[nT + nC + 2 * nidx[k]]):
                a = nT + nC + 2 * nidx[k]
                x0[a:a + 2] = z[2 * r:2 * r + 2]
                P0[a:a + 2, a:a + 2] = np.eye(2) * self.s.flat_sigma ** 2
        rows = [(r, k) for r, k in enumerate(tracks)]

        def h(x):
            hx = np.zeros(2 * len(rows))
            H = np.zeros((2 * len(rows), n))
            for r, k in rows:
                if k in pidx:
                    a = nT + 2 * pidx[k]
                    hx[2 * r:2 * r + 2] = observe_point(x[:3], x[a:a + 2])
                    HX, Hp = observe_point_jacobians(x[:3], x[a:a + 2])
                    H[2 * r:2 * r + 2, :3] = HX
                    H[2 * r:2 * r + 2, a:a + 2] = Hp
                else:
                    a = nT + nC + 2 * nidx[k]
                    hx[2 * r:2 * r + 2] = x[a:a + 2]
                    H[2 * r:2 * r + 2, a:a + 2] = np.eye(2)
            return hx, H

        if rows:
            x, P, used = iekf_update(x0, P0, np.asarray(z, float), np.asarray(R, float), h,
                                     angle_idx=() if first else (2,), iterations=self.s.iterations, tol=self.s.tol)
        else:
            x, P, used = x0, P0, 0
        frame = self.frame + 1
        info = {"frame": frame, "iterations": used, "matched": sorted(set(tracks) & set(prior_keys)),
                "new": new_keys, "prior_points": len(prior_keys)}
        if not first:
            info.update(prior=(np.array(T, float), np.array(C, float)), posterior=(x[:3].copy(), P[:3, :3].copy()))
            self.links.append(x[:3].copy())
            self.link_covs.append(P[:3, :3].copy())
            for k in prior_keys:                              # estimates in the earlier frame
                a = nT + 2 * pidx[k]
                self._set_estimate(k, frame - 1, x[a:a + 2].copy(), P[a:a + 2, a:a + 2].copy())
        # carry the points seen at this stop into F_i
        seen = [k for k in prior_keys if k in set(tracks)] + new_keys
        G = np.zeros((2 * len(seen), n))
        y = np.zeros(2 * len(seen))
        for b, k in enumerate(seen):
            if k in pidx:
                a = nT + 2 * pidx[k]
                y[2 * b:2 * b + 2] = observe_point(x[:3], x[a:a + 2])
                HX, Hp = observe_point_jacobians(x[:3], x[a:a + 2])
                G[2 * b:2 * b + 2, :3] = HX
                G[2 * b:2 * b + 2, a:a + 2] = Hp
            else:
                a = nT + nC + 2 * nidx[k]
                y[2 * b:2 * b + 2] = x[a:a + 2]
                G[2 * b:2 * b + 2, a:a + 2] = np.eye(2)
        self.keys, self.y, self.Py, self.frame = seen, y, _symm(G @ P @ G.T), frame
        for b, k in enumerate(seen):
            self._set_estimate(k, frame, y[2 * b:2 * b + 2].copy(), self.Py[2 * b:2 * b + 2, 2 * b:2 * b + 2].copy())
        self.steps.append(info)
        return info

    def estimate(self) -> Estimate:
        links = np.array(self.links).reshape(-1, 3)
        covs = np.array(self.link_covs).reshape(-1, 3, 3)
        P, C = _compound_chain(links, covs)
        pts = {k: _to_map(P[f], C[f], p, Cp) for k, (f, p, Cp) in self.estimates.items()}
        return Estimate(P, C, pts, links, covs, {"steps": self.steps})


def _stop_measurements(problem: Problem, frame: int):
    ks = [k for v in problem.views_of(frame) for k in problem.views[v].obs]
    z = np.concatenate([problem.observations[k].mean for k in ks]) if ks else np.zeros(0)
    return ks, z, view_blocks(problem, ks)


def pairwise(problem: Problem, settings: MergeSettings = MergeSettings()) -> Estimate:
    """(a) over a recorded problem (the same as running :class:`PairwiseFilter` online)."""
    f = PairwiseFilter(settings)
    for i in range(problem.n_frames):
        ks, z, R = _stop_measurements(problem, i)
        T, C = (None, None) if i == 0 else (problem.links[i - 1], problem.link_covs[i - 1])
        f.step(T, C, [problem.observations[k].track for k in ks], z, R)
    return f.estimate()


# ----------------------------------------------------------------------------------------------
# (b) the full joint-state filter

def full_ekf(problem: Problem, settings: MergeSettings = MergeSettings()) -> Estimate:
    """(b) joint state [X_1..X_n, points in map], augmented by odometry and updated at every stop."""
    x = np.zeros(0)
    P = np.zeros((0, 0))
    pose_at: Dict[int, int] = {}      # frame -> offset (frame 0 = map: fixed, not in the state)
    pt_at: Dict[int, int] = {}
    iters = []
    for i in range(problem.n_frames):
        if i > 0:                      # X_i = X_{i-1} ⊕ T
            T, C = problem.links[i - 1], problem.link_covs[i - 1]
            Xp = x[pose_at[i - 1]:pose_at[i - 1] + 3] if i > 1 else np.zeros(3)
            J1, J2 = se2.compose_jacobians(Xp, T)
            n = len(x)
            xn = np.concatenate([x, se2.compose(Xp, T)])
            Pn = np.zeros((n + 3, n + 3))
            Pn[:n, :n] = P
            if i > 1:
                a = pose_at[i - 1]
                cross = J1 @ P[a:a + 3, :]                  # cov(X_i, state)
                Pn[n:, :n] = cross
                Pn[:n, n:] = cross.T
                Pn[n:, n:] = J1 @ P[a:a + 3, a:a + 3] @ J1.T + J2 @ C @ J2.T
            else:
                Pn[n:, n:] = J2 @ C @ J2.T
            pose_at[i] = n
            x, P = xn, Pn
        ks, z, R = _stop_measurements(problem, i)
        if not ks:
            continue
        Xi = x[pose_at[i]:pose_at[i] + 3] if i > 0 else np.zeros(3)
        for r, k in enumerate(ks):                           # new points: flat prior
            t = problem.observations[k].track
            if t not in pt_at:
                pt_at[t] = len(x)
                x = np.concatenate([x, transform_point(Xi, z[2 * r:2 * r + 2])])
                Pn = np.zeros((len(x), len(x)))
                Pn[:-2, :-2] = P
                Pn[-2:, -2:] = np.eye(2) * settings.flat_sigma ** 2
                P = Pn
        n = len(x)
        tr = [problem.observations[k].track for k in ks]

        def h(s, i=i, tr=tr, n=n):
            hx = np.zeros(2 * len(tr))
            H = np.zeros((2 * len(tr), n))
            X = s[pose_at[i]:pose_at[i] + 3] if i > 0 else np.zeros(3)
            for r, t in enumerate(tr):
                a = pt_at[t]
                hx[2 * r:2 * r + 2] = observe_point(X, s[a:a + 2])
                HX, Hp = observe_point_jacobians(X, s[a:a + 2])
                if i > 0:
                    H[2 * r:2 * r + 2, pose_at[i]:pose_at[i] + 3] = HX
                H[2 * r:2 * r + 2, a:a + 2] = Hp
            return hx, H

        angles = [pose_at[j] + 2 for j in pose_at]
        x, P, used = iekf_update(x, P, z, R, h, angle_idx=angles, iterations=settings.iterations, tol=settings.tol)
        iters.append(used)
    poses = np.zeros((problem.n_frames, 3))
    covs = np.zeros((problem.n_frames, 3, 3))
    for i, a in pose_at.items():
        poses[i], covs[i] = x[a:a + 3], P[a:a + 3, a:a + 3]
    pts = {t: (x[a:a + 2].copy(), P[a:a + 2, a:a + 2].copy()) for t, a in pt_at.items()}
    return Estimate(poses, covs, pts, info={"iterations": iters, "state_size": len(x)})


# ----------------------------------------------------------------------------------------------
# (c) batch least squares

def _chol_inv(C: np.ndarray) -> np.ndarray:
    """W with Wᵀ W = C⁻¹ (W = L⁻¹, C = L Lᵀ)."""
    return np.linalg.inv(np.linalg.cholesky(C))


def batch(problem: Problem, init: Optional[Estimate] = None, max_nfev: int = 200) -> Estimate:
    """(c) minimise Σ |W_i (T_odo,i ⊖ ((⊖X_{i-1}) ⊕ X_i))|² + Σ_views |W_v (z_v - h_v)|² over the
    poses X_1..X_n and every point (map), X_0 = 0; covariance (JᵀJ)⁻¹ at the optimum."""
    n = problem.n_frames
    tracks = problem.tracks()
    tkeys = sorted(tracks)
    tpos = {t: 3 * (n - 1) + 2 * a for a, t in enumerate(tkeys)}
    init = init or odometry_only(problem)
    x0 = np.concatenate([init.poses[1:].reshape(-1)] + [init.points[t][0] for t in tkeys])
    Wodo = [_chol_inv(C) for C in problem.link_covs]
    Wv = [_chol_inv(vw.cov) for vw in problem.views]
    m = 3 * (n - 1) + sum(2 * len(vw.obs) for vw in problem.views)

    def pose(x, i):
        return x[3 * (i - 1):3 * i] if i > 0 else np.zeros(3)

    def fun_jac(x, want_jac=True):
        r = np.zeros(m)
        J = np.zeros((m, len(x))) if want_jac else None
        row = 0
        for i in range(1, n):
            a, b = pose(x, i - 1), pose(x, i)
            rel = se2.compose(se2.inverse(a), b)
            e = se2.difference(rel, problem.links[i - 1])
            r[row:row + 3] = Wodo[i - 1] @ e
            if want_jac:
                Ja, Jb = se2.tail_to_tail_jacobians(a, b)
                if i > 1:
                    J[row:row + 3, 3 * (i - 2):3 * (i - 1)] = Wodo[i - 1] @ Ja
                J[row:row + 3, 3 * (i - 1):3 * i] = Wodo[i - 1] @ Jb
            row += 3
        for vw, W in zip(problem.views, Wv):
            X = pose(x, vw.frame)
            mv = len(vw.obs)
            e = np.zeros(2 * mv)
            Jl = np.zeros((2 * mv, len(x))) if want_jac else None
            for a_, k in enumerate(vw.obs):
                o = problem.observations[k]
                pa = tpos[o.track]
                e[2 * a_:2 * a_ + 2] = observe_point(X, x[pa:pa + 2]) - o.mean
                if want_jac:
                    HX, Hp = observe_point_jacobians(X, x[pa:pa + 2])
                    if vw.frame > 0:
                        Jl[2 * a_:2 * a_ + 2, 3 * (vw.frame - 1):3 * vw.frame] = HX
                    Jl[2 * a_:2 * a_ + 2, pa:pa + 2] = Hp
            r[row:row + 2 * mv] = W @ e
            if want_jac:
                J[row:row + 2 * mv] = W @ Jl
            row += 2 * mv
        return r, J

    sol = least_squares(lambda x: fun_jac(x, False)[0], x0, jac=lambda x: fun_jac(x, True)[1],
                        method="lm", xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=max_nfev)
    x = sol.x
    _, J = fun_jac(x, True)
    cov = np.linalg.inv(J.T @ J)
    poses = np.zeros((n, 3))
    covs = np.zeros((n, 3, 3))
    for i in range(1, n):
        poses[i] = x[3 * (i - 1):3 * i]
        poses[i, 2] = se2.wrap(poses[i, 2])
        covs[i] = cov[3 * (i - 1):3 * i, 3 * (i - 1):3 * i]
    pts = {t: (x[tpos[t]:tpos[t] + 2].copy(), cov[tpos[t]:tpos[t] + 2, tpos[t]:tpos[t] + 2].copy()) for t in tkeys}
    return Estimate(poses, covs, pts, info={"cost": float(sol.cost), "nfev": int(sol.nfev), "status": int(sol.status)})


# ----------------------------------------------------------------------------------------------
# fixed points

def track_misfit(problem: Problem, est: Estimate, p: float) -> Dict[int, float]:
    """Per track seen from two frames or more: Σ rᵀ R⁻¹ r over its n observations, r = z - h(X_frame,
    point) at the estimate, divided by χ²_{2n-2}(p) (above 1: not one fixed point at level p)."""
    from scipy.stats import chi2

    out: Dict[int, float] = {}
    for t, ks in sorted(problem.tracks().items()):
        if t not in est.points or len({problem.observations[k].frame for k in ks}) < 2:
            continue
        m = est.points[t][0]
        d2 = 0.0
        for k in ks:
            o = problem.observations[k]
            r = o.mean - observe_point(est.poses[o.frame], m)
            d2 += float(r @ np.linalg.solve(o.cov, r))
        out[t] = d2 / chi2.ppf(p, 2 * len(ks) - 2)
    return out


def inconsistent_tracks(problem: Problem, est: Estimate, p: float) -> List[int]:
    """Tracks seen from two frames or more whose observations are not one fixed point at level p
    (:func:`track_misfit` above 1), in track order."""
    return [t for t, v in track_misfit(problem, est, p).items() if v > 1.0]


def split_tracks(problem: Problem, tracks: Sequence[int]) -> Problem:
    """A copy of ``problem`` with every observation of ``tracks`` its own once-seen point (status
    ``moving``); the views, odometry and other observations are shared, unchanged."""
    drop = set(tracks)
    nxt = max((o.track for o in problem.observations), default=-1) + 1
    obs = []
    for o in problem.observations:
        if o.track in drop:
            o = replace(o, track=nxt, status="moving")
            nxt += 1
        obs.append(o)
    return Problem(problem.n_frames, problem.links, problem.link_covs, obs, problem.views)


def fixed_points(estimator: Callable[[Problem], Estimate], problem: Problem, p: float = 0.999,
                 passes: int = 8) -> Tuple[Estimate, Problem, List[int]]:
    """``estimator`` ((b) or (c)) on ``problem``, then again without the track that fits worst, if it
    is not one fixed point at level ``p`` (:func:`track_misfit`; 0: off), until every track fits or
    after ``passes`` passes. One track per pass: a point that slides pulls the estimate, and its
    neighbours then misfit too until it is gone (docs/worldmodel.md). Returns (estimate, the
    problem it was computed on, the tracks split off)."""
    if not (0.0 <= p < 1.0 and int(passes) >= 1):
        raise ValueError(f"fixed_points: p must be in [0, 1) and passes >= 1 (p {p}, passes {passes})")
    est = estimator(problem)
    flagged: List[int] = []
    if p <= 0:
        return est, problem, flagged
    for _ in range(int(passes)):
        misfit = track_misfit(problem, est, p)
        worst = max(misfit, key=lambda t: (misfit[t], -t), default=None)
        if worst is None or misfit[worst] <= 1.0:
            break
        flagged.append(worst)
        problem = split_tracks(problem, [worst])
        est = estimator(problem)
    est.info["not_fixed"] = list(flagged)
    return est, problem, flagged
