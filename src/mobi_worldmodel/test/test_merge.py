"""Merging: IEKF one step == batch on a linear problem, the Joseph form keeps P SPD, the three
estimators agree and are consistent (NEES by Monte Carlo on synthetic problems), the plain EKF
is overconfident where the heading error reaches several degrees while the IEKF is not."""
import numpy as np
import pytest
from scipy.stats import chi2

from mobi_common import se2
from mobi_worldmodel.merge import MergeSettings, batch, full_ekf, iekf_update, odometry_only, pairwise
from mobi_worldmodel.synthetic import make_problem


def test_iekf_one_step_equals_batch_on_a_linear_problem():
    rng = np.random.default_rng(0)
    n, m = 5, 8
    A = rng.normal(size=(n, n))
    P0 = A @ A.T + np.eye(n)
    x0 = rng.normal(size=n)
    H = rng.normal(size=(m, n))
    B = rng.normal(size=(m, m))
    R = B @ B.T + 0.1 * np.eye(m)
    z = rng.normal(size=m)
    x1, P1, used = iekf_update(x0, P0, z, R, lambda x: (H @ x, H), iterations=1)
    # batch: minimise (x - x0)ᵀ P0⁻¹ (x - x0) + (z - Hx)ᵀ R⁻¹ (z - Hx)
    I = np.linalg.inv(P0) + H.T @ np.linalg.solve(R, H)
    xb = np.linalg.solve(I, np.linalg.solve(P0, x0) + H.T @ np.linalg.solve(R, z))
    np.testing.assert_allclose(x1, xb, atol=1e-10)
    np.testing.assert_allclose(P1, np.linalg.inv(I), atol=1e-10)
    # iterating changes nothing on a linear model
    x10, P10, used10 = iekf_update(x0, P0, z, R, lambda x: (H @ x, H), iterations=10)
    np.testing.assert_allclose(x10, xb, atol=1e-10)
    assert used10 <= 3


def test_joseph_form_keeps_P_symmetric_positive_definite():
    """Many precise scalar updates of a badly scaled P: the Joseph form stays SPD; the short form
    P - K H P is compared on the same sequence (it loses symmetry)."""
    rng = np.random.default_rng(1)
    n = 6
    P = np.diag([1e4, 1e2, 1.0, 1e-2, 1e-4, 1e-6])
    x = np.zeros(n)
    Ps = P.copy()
    worst_short = 0.0
    for k in range(300):
        H = rng.normal(size=(1, n))
        R = np.array([[1e-8]])
        x, P, _ = iekf_update(x, P, rng.normal(size=1), R, lambda s, H=H: (H @ s, H), iterations=1)
        assert np.allclose(P, P.T, atol=0)
        assert np.linalg.eigvalsh(P).min() > 0
        K = Ps @ H.T / (H @ Ps @ H.T + R)
        Ps = Ps - K @ H @ Ps
        worst_short = max(worst_short, np.abs(Ps - Ps.T).max() / np.abs(Ps).max())
    assert worst_short > 0          # the short form is not exactly symmetric


def test_estimators_agree_with_each_other_and_beat_odometry():
    prob, poses, pts = make_problem(3)
    est = {"odometry": odometry_only(prob), "pairwise": pairwise(prob), "full": full_ekf(prob), "batch": batch(prob)}
    err = {k: np.hypot(*(e.poses[-1][:2] - poses[-1][:2])) for k, e in est.items()}
    assert err["pairwise"] < 0.3 * err["odometry"] or err["odometry"] < 0.02
    # the full filter is close to the batch optimum: within half a sigma of it at every stop
    b = est["batch"]
    for i in range(1, prob.n_frames):
        d = se2.difference(est["full"].poses[i], b.poses[i])
        assert np.all(np.abs(d) <= 0.5 * np.sqrt(np.diag(b.pose_covs[i]))), (i, d)
    for t, (p, C) in est["batch"].points.items():
        assert np.hypot(*(p - pts[t])) < 0.1


def nees(est, truth):
    e = se2.difference(est.poses[-1], truth[-1])
    return float(e @ np.linalg.solve(est.pose_covs[-1], e))


@pytest.fixture(scope="module")
def monte_carlo():
    N = 100
    out = {"pairwise": [], "full": [], "batch": [], "ekf_x4": [], "iekf_x4": [], "head_err_x4": [],
           "full_ekf_x4": [], "full_iekf_x4": []}
    for seed in range(N):
        prob, poses, _ = make_problem(100 + seed, n_points=30)
        out["pairwise"].append(nees(pairwise(prob), poses))
        out["full"].append(nees(full_ekf(prob), poses))
        out["batch"].append(nees(batch(prob), poses))
        prob4, poses4, _ = make_problem(100 + seed, n_points=30, heading_scale=4.0)
        out["head_err_x4"].append(np.degrees(np.abs(se2.wrap(prob4.links[:, 2] - 0.0)).max()))
        out["ekf_x4"].append(nees(pairwise(prob4, MergeSettings(iterations=1)), poses4))
        out["iekf_x4"].append(nees(pairwise(prob4), poses4))
        out["full_ekf_x4"].append(nees(full_ekf(prob4, MergeSettings(iterations=1)), poses4))
        out["full_iekf_x4"].append(nees(full_ekf(prob4), poses4))
    return {k: np.array(v) for k, v in out.items()}


def test_nees_of_full_and_batch_inside_the_band_pairwise_not_overconfident(monte_carlo):
    N = len(monte_carlo["full"])
    lo, hi = chi2.ppf([0.025, 0.975], 3 * N) / N             # N = 100: [2.54, 3.50]
    print({k: round(float(v.mean()), 2) for k, v in monte_carlo.items()})
    assert lo <= monte_carlo["full"].mean() <= hi
    assert lo <= monte_carlo["batch"].mean() <= hi
    # chained pairwise drops the correlation of successive links: it may read conservative
    assert 1.0 <= monte_carlo["pairwise"].mean() <= hi


def test_single_step_ekf_overconfident_with_4x_heading_noise_iekf_inside(monte_carlo):
    N = len(monte_carlo["full"])
    lo, hi = chi2.ppf([0.025, 0.975], 3 * N) / N
    assert np.median(monte_carlo["head_err_x4"]) > 4.0          # several degrees per leg
    assert monte_carlo["ekf_x4"].mean() > hi
    assert monte_carlo["iekf_x4"].mean() <= hi
    # the joint-state filter (b), consistent at the nominal noise: the same contrast, IEKF inside the band
    assert monte_carlo["full_ekf_x4"].mean() > hi
    assert lo <= monte_carlo["full_iekf_x4"].mean() <= hi


def _moving(prob, track, step, frames):
    """The observations of ``track`` moved by ``step`` (map, per frame index) -- a point that slides
    as the robot moves (a round post's silhouette)."""
    from mobi_common import se2
    for o in prob.observations:
        if o.track == track:
            X = frames[o.frame]
            c, s = np.cos(X[2]), np.sin(X[2])
            d = np.asarray(step) * o.frame
            o.mean = o.mean + np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
    return prob


def test_a_point_that_slides_is_split_off_and_the_estimate_recovers():
    from mobi_worldmodel.merge import fixed_points, inconsistent_tracks
    prob, poses, pts = make_problem(3, n_points=40)
    seen = {t: {prob.observations[k].frame for k in ks} for t, ks in prob.tracks().items()}
    track = max(seen, key=lambda t: (len(seen[t]), -t))
    assert len(seen[track]) >= 3
    _moving(prob, track, (0.0, 0.03), poses)          # 3 cm per stop across the wall
    plain = batch(prob)
    assert track in inconsistent_tracks(prob, plain, 0.999)
    est, cleaned, flagged = fixed_points(batch, prob)
    assert flagged[0] == track and len(flagged) <= 2          # the slider first: it fits worst
    assert all(cleaned.observations[k].status == "moving" for k in prob.tracks()[track])
    assert track not in cleaned.tracks()
    err = lambda e: float(np.hypot(*(e.poses[-1][:2] - poses[-1][:2])))
    assert err(est) < err(plain)
    # the same problem without the slide: nothing is split off
    clean, poses2, _ = make_problem(3, n_points=40)
    assert fixed_points(batch, clean)[2] == []
    with pytest.raises(ValueError):
        fixed_points(batch, clean, p=1.0)


def test_fixed_point_test_rarely_splits_a_fixed_point():
    from mobi_worldmodel.merge import fixed_points
    split = total = 0
    for seed in range(20):
        prob, _, _ = make_problem(100 + seed, n_points=40)
        total += sum(1 for ks in prob.tracks().values() if len({prob.observations[k].frame for k in ks}) > 1)
        split += len(fixed_points(full_ekf, prob)[2])
    print(f"fixed points split off: {split} of {total}")
    assert split <= 0.01 * total                      # 0.1 % expected at p = 0.999
