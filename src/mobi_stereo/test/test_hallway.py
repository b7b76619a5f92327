"""Stereo on rendered frames of the default hallway (mobi_sim): recall of the truth verticals,
false matches, and the consistency (NEES) of the published covariances; the paper's Fig 9.

50 seeded views: poses along corridor_1 looking either way (+-0.5 rad), pan +-0.6 rad, every second
view tilted +-0.15 rad; the head angles given to the stereo carry the encoder noise angle_sigma
(one draw per pair, as the simulator's pan_tilt/state does).

* found: a truth vertical (sim truth: visible in both cameras with a grey step >= 4) within 6 m
  of the robot counts as found when a published edge has both its columns within 1 px of its.
* false: a published edge whose columns are not within 2 px of any real vertical of the view
  (truth without the contrast threshold: every unoccluded vertical both cameras see).
* NEES: (p - p_true)^T Sigma^-1 (p - p_true) of published edges that are real verticals. The head's
  pan error is one draw per view, common to all its edges (and dominant across the line of sight),
  so the N = 50 band is applied to one edge per view (chosen at random, seeded): 50 independent
  samples. The image part of the model (true head angles, no head sigma) is checked over every edge
  against the band for its own N.
"""
import numpy as np
import pytest
from scipy.stats import chi2

from mobi_common.description import load_robot
from mobi_sim.camera_model import RenderSettings, Rig, Scene, map_to_base, render_pair, truth_verticals
from mobi_sim.world import default_world_path, load_world
from mobi_stereo.figures import fig9
from mobi_stereo.pipeline import CameraModel, StereoSettings, process_pair

N_VIEWS = 50
SEED = 2026
NEES_BAND_50 = (1.48, 2.59)      # 2-dof, 95 %, N = 50 (SCIENCE.md section 9)


@pytest.fixture(scope="module")
def setup():
    world = load_world(default_world_path())
    rig = Rig.from_description(load_robot())
    cam = CameraModel(rig.f, rig.cx, rig.cy, rig.width, rig.height, rig.baseline)
    return world, Scene.from_world(world), rig, cam


def view(k: int, seed: int = SEED):
    rng = np.random.default_rng([seed, k])
    pose = np.array([rng.uniform(1.0, 18.0), rng.uniform(-0.6, 0.6), rng.choice([0.0, np.pi]) + rng.uniform(-0.5, 0.5)])
    pan = rng.uniform(-0.6, 0.6)
    tilt = rng.uniform(-0.15, 0.15) if k % 2 else 0.0
    return rng, pose, pan, tilt


def evaluate(setup, seed: int = SEED, n_views: int = N_VIEWS) -> dict:
    world, scene, rig, cam = setup
    st, st_all = RenderSettings(), RenderSettings(truth_min_contrast=0.0)
    settings = StereoSettings()
    image_only = StereoSettings(sigma_pan=0.0, sigma_tilt=0.0)
    n_truth = n_found = n_pub = n_false = 0
    nees_all, nees_one, nees_img = [], [], []
    for k in range(n_views):
        rng, pose, pan, tilt = view(k, seed)
        left, right = render_pair(scene, pose, pan, tilt, rig, st, rng)
        truth = truth_verticals(scene, pose, pan, tilt, rig, st)
        real = truth_verticals(scene, pose, pan, tilt, rig, st_all)
        pan_m = pan + rng.normal(0.0, rig.angle_sigma)
        tilt_m = tilt + rng.normal(0.0, rig.angle_sigma)
        res = process_pair(left, right, cam, pan_m, tilt_m, settings, rig.angle_sigma, rig.head_height)
        cols = np.column_stack([res.column_left, res.column_right])
        T = np.array([[t.column_left, t.column_right] for t in truth]).reshape(-1, 2)
        A = np.array([[t.column_left, t.column_right] for t in real]).reshape(-1, 2)
        for t, c in zip(truth, T):
            if np.hypot(*t.base_xy) <= 6.0:
                n_truth += 1
                n_found += bool(len(cols)) and bool(np.any(np.abs(cols - c).max(axis=1) <= 1.0))
        view_nees = []
        for i in range(len(res)):
            n_pub += 1
            d = np.abs(A - cols[i]).max(axis=1) if len(A) else np.array([np.inf])
            j = int(np.argmin(d))
            if d[j] > 2.0:
                n_false += 1
                continue
            e = res.xy[i] - np.array(real[j].base_xy)
            view_nees.append(float(e @ np.linalg.solve(res.cov[i], e)))
        nees_all += view_nees
        if view_nees:   # one edge per view: independent samples (the head's pan error is common to a view)
            nees_one.append(view_nees[int(np.random.default_rng([seed, k, 1]).integers(len(view_nees)))])
        # the image part alone: true head angles, no head sigma
        r0 = process_pair(left, right, cam, pan, tilt, image_only, 0.0, rig.head_height)
        c0 = np.column_stack([r0.column_left, r0.column_right])
        for i in range(len(r0)):
            d = np.abs(A - c0[i]).max(axis=1) if len(A) else np.array([np.inf])
            j = int(np.argmin(d))
            if d[j] <= 2.0:
                e = r0.xy[i] - np.array(real[j].base_xy)
                nees_img.append(float(e @ np.linalg.solve(r0.cov[i], e)))
    return dict(recall=n_found / n_truth, false_rate=n_false / n_pub, n_truth=n_truth, n_pub=n_pub,
                n_false=n_false, nees_one=np.array(nees_one), nees_all=np.array(nees_all),
                nees_img=np.array(nees_img))


def test_hallway_recall_false_matches_and_nees(setup):
    r = evaluate(setup)
    n_img = len(r["nees_img"])
    band_img = (chi2.ppf(0.025, 2 * n_img) / n_img, chi2.ppf(0.975, 2 * n_img) / n_img)
    print(f"found {r['recall']:.3f} of {r['n_truth']}, false {r['n_false']}/{r['n_pub']} = {r['false_rate']:.4f}, "
          f"NEES one edge per view {r['nees_one'].mean():.2f} (N = {len(r['nees_one'])}), all edges "
          f"{r['nees_all'].mean():.2f} (N = {len(r['nees_all'])}), image part {r['nees_img'].mean():.2f} "
          f"(N = {n_img}, band {band_img[0]:.2f}..{band_img[1]:.2f})")
    assert r["n_truth"] >= 100 and r["n_pub"] >= 200
    assert r["recall"] >= 0.90
    assert r["false_rate"] <= 0.02
    assert len(r["nees_one"]) >= N_VIEWS - 5       # a view facing a bare wall close by has no edge
    assert NEES_BAND_50[0] <= r["nees_one"].mean() <= NEES_BAND_50[1]
    # the image-noise part of the model over every edge (independent across edges)
    assert band_img[0] <= r["nees_img"].mean() <= band_img[1]


def test_fig9_one_view_down_the_hallway(setup, tmp_path):
    world, scene, rig, cam = setup
    pose = np.array(world.robot_start, dtype=float)          # the west end, looking east
    rng = np.random.default_rng(9)
    left, right = render_pair(scene, pose, 0.0, 0.0, rig, RenderSettings(), rng)
    res = process_pair(left, right, cam, 0.0, 0.0, StereoSettings(), rig.angle_sigma, rig.head_height)
    truth = truth_verticals(scene, pose, 0.0, 0.0, rig, RenderSettings())
    T = np.array([t.base_xy for t in truth])
    assert len(res) >= 10
    # the ellipses are long and narrow along the line of sight, and grow with the range squared
    w = np.array([np.linalg.eigvalsh(C) for C in res.cov])
    r = np.hypot(res.xy[:, 0], res.xy[:, 1])
    far, near = r > 6.0, r < 3.0
    assert far.sum() >= 4 and near.sum() >= 2
    assert np.all(w[far, 1] > 3.0 * w[far, 0])
    assert np.sqrt(w[far, 1]).min() > np.sqrt(w[near, 1]).max()
    for p, C in zip(res.xy, res.cov):
        v = np.linalg.eigh(C)[1][:, 1]
        if np.hypot(*p) > 6.0:
            assert abs(v @ p) / np.hypot(*p) > 0.95               # major axis along the ray
    segs = world.segments
    walls = np.column_stack([map_to_base(segs[:, :2], pose), map_to_base(segs[:, 2:], pose)])
    keep = (np.maximum(walls[:, 0], walls[:, 2]) > -0.5) & (np.minimum(walls[:, 0], walls[:, 2]) < 16.0)
    out = tmp_path / "fig9_stereo_ellipses.png"
    fig9(out, res.xy, res.cov, T, walls[keep], title="one stereo view down the hallway (Fig 9)")
    assert out.stat().st_size > 10_000
