"""Vertical edge detection: sub-pixel column, its sigma, characteristics, rejections."""
import cv2
import numpy as np
import pytest

from mobi_common.description import load_robot
from mobi_sim.camera_model import RenderSettings, Rig, Scene, add_noise, render_camera
from mobi_stereo.edges import EdgeSettings, detect_edges, estimate_noise
from mobi_stereo.pipeline import CameraModel, level_window

RIG = Rig.from_description(load_robot())
CAM = CameraModel(RIG.f, RIG.cx, RIG.cy, RIG.width, RIG.height, RIG.baseline)


def step_image(p, a, b, H=480, W=640, sigma=0.0, rng=None):
    """Area-sampled vertical step at column p (pixel c covers [c - .5, c + .5]) from grey a to b."""
    c = np.arange(W)
    frac = np.clip(c + 0.5 - p, 0.0, 1.0)
    img = np.tile(a + (b - a) * frac, (H, 1))
    if sigma > 0:
        img = img + rng.normal(0, sigma, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def test_step_edge_column_polarity_contrast_and_extent():
    rng = np.random.default_rng(1)
    for p in (100.0, 250.3, 401.75, 555.5):
        img = step_image(p, 90, 160, sigma=2.0, rng=rng)
        img[:60] = 200          # a ceiling band and a floor band: the edge runs rows 60..399
        img[400:] = 50
        E = detect_edges(img)
        i = int(np.argmin(np.abs(E.column - p)))
        assert abs(E.column[i] - p) < 0.06
        assert E.polarity[i] == 1 and E.contrast[i] == pytest.approx(70, abs=2)
        assert E.grey_left[i] == pytest.approx(90, abs=1.5) and E.grey_right[i] == pytest.approx(160, abs=1.5)
        assert abs(E.row_top[i] - 60) <= 4 and abs(E.row_bottom[i] - 399) <= 4
        assert not E.crowded[i]
    E = detect_edges(step_image(300.2, 160, 90, sigma=2.0, rng=rng))
    assert len(E) == 1 and E.polarity[0] == -1 and E.contrast[0] == pytest.approx(-70, abs=2)


def test_no_edges_in_noise_or_a_smooth_shading_ramp():
    rng = np.random.default_rng(2)
    flat = np.clip(np.rint(120 + 2.0 * rng.standard_normal((480, 640))), 0, 255).astype(np.uint8)
    assert len(detect_edges(flat)) == 0
    ramp = np.tile(80 + 60 * (np.arange(640) / 640) ** 2, (480, 1))   # up to 0.19 grey/px
    ramp = np.clip(np.rint(ramp + 2.0 * rng.standard_normal(ramp.shape)), 0, 255).astype(np.uint8)
    assert len(detect_edges(ramp)) == 0


def test_short_runs_are_not_edges():
    img = np.full((480, 640), 100, np.uint8)
    img[200:208, 320:] = 180          # 8 rows: below min_run even with the Sobel's spread (+-4 rows)
    assert len(detect_edges(img)) == 0
    img[200:240, 320:] = 180          # 40 rows
    assert len(detect_edges(img)) == 1


def test_close_edges_are_crowded_and_get_a_larger_sigma():
    img = np.full((480, 640), 100, np.uint8)
    img[:, 300:302] = 60              # a 2-px dark strip: two edges 2 px apart
    img[:, 400:] = 170
    E = detect_edges(img)
    near = np.abs(E.column - 300) < 3
    assert near.sum() == 2 and E.crowded[near].all() and not E.crowded[np.abs(E.column - 399.5) < 1].any()
    assert (E.sigma[near] > 0.5).all()


def test_noise_estimate():
    rng = np.random.default_rng(3)
    img = step_image(320.4, 90, 160, sigma=3.0, rng=rng)
    assert estimate_noise(img) == pytest.approx(3.0, rel=0.1)


def test_sigma_model_on_a_calibration_target_of_the_simulated_camera():
    """Isolated step edges rendered by the simulator (random depth, column, greys and tilt): the
    column errors normalised by each edge's own sigma have unit spread."""
    rng = np.random.default_rng(4)
    st = RenderSettings()
    z = []
    for k in range(40):
        Z = rng.uniform(1.5, 8.0)
        X = rng.uniform(-0.3, 0.3) * Z
        g1, g2 = rng.uniform(60, 200, 2)
        if abs(g1 - g2) < 12:
            continue
        tilt = rng.uniform(-0.2, 0.2) if k % 2 else 0.0
        scene = Scene(segments=[[Z, 5, Z, -X], [Z, -X, Z, -5]], seg_grey=[g1, g2], ceiling=2.6)
        img = add_noise(render_camera(scene, np.zeros(3), 0.0, tilt, "left", RIG, st), RIG.pixel_noise, rng)
        truth = RIG.f * (X + RIG.d) / Z + RIG.cx
        valid, off = None, 0.0
        if tilt:
            mx, my, x0, _ = level_window(CAM, tilt)
            valid = cv2.remap(np.ones_like(img), mx, my, cv2.INTER_NEAREST, borderValue=0) > 0
            img = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            off = x0 + RIG.cx
        E = detect_edges(img, EdgeSettings(), valid)
        i = int(np.argmin(np.abs(E.column + off - truth)))
        err = E.column[i] + off - truth
        assert abs(err) < 0.3
        z.append(err / E.sigma[i])
    z = np.array(z)
    assert len(z) >= 30
    assert 0.75 < z.std() < 1.3 and abs(z.mean()) < 0.45


def test_fixed_sigma_parameter_replaces_the_estimate():
    img = step_image(320.3, 90, 160)
    assert detect_edges(img, EdgeSettings(fixed_sigma=0.4)).sigma == pytest.approx([0.4])
    assert detect_edges(img).sigma[0] == pytest.approx(0.072, abs=0.01)     # noiseless: the floor alone


def test_bad_settings_are_refused():
    for bad in (dict(smooth_rows=4), dict(min_run=2), dict(min_contrast=0.0), dict(row_bin=0), dict(sigma_floor=-1.0)):
        with pytest.raises(ValueError):
            EdgeSettings(**bad)
