"""Camera rendering (mobi_sim.camera_model): projection, disparity, tilt, shading, truth, head joints."""
import math
import subprocess
import sys

import numpy as np
import pytest

from mobi_common.description import load_robot
from mobi_sim.camera_model import (RenderSettings, Rig, Scene, add_noise, camera_centres, render_camera,
                                   render_pair, tilt_rotation, truth_verticals)
from mobi_sim.camera_device import PanTilt

RIG = Rig.from_description(load_robot())
ST = RenderSettings()


def rot(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def step_scene(X, Z, yaw=0.0, grey=(170.0, 95.0)):
    """A wall facing the head at depth Z with a grey step at head-frame X (X right, Z forward).

    The head looks along map direction ``yaw``; head (X, Z) is map R(yaw) (Z, -X).
    """
    R = rot(yaw)
    pts = [R @ np.array([Z, -X + 10.0]), R @ np.array([Z, -X]), R @ np.array([Z, -X - 10.0])]
    segs = [[*pts[0], *pts[1]], [*pts[1], *pts[2]]]
    # head left (+y) = image left: the first segment (left of the edge) gets grey[0]
    return Scene(segments=segs, seg_grey=list(grey), ceiling=2.6, verticals=[pts[1]])


def edge_column(row: np.ndarray, guess: float) -> float:
    """Sub-pixel column of a grey step near ``guess`` in an area-sampled row: with a, b the greys
    either side, pixel c holds a + (b - a) * (c + 0.5 - p) across the step, so
    p = c1 + 0.5 - sum_{c0..c1} (I(c) - a) / (b - a) over a window [c0, c1] around it."""
    g = int(round(guess))
    a = row[g - 9: g - 4].mean()
    b = row[g + 5: g + 10].mean()
    c0, c1 = g - 4, g + 4
    return c1 + 0.5 - float(np.sum((row[c0: c1 + 1] - a) / (b - a)))


@pytest.mark.parametrize("X,Z,yaw,pan", [(0.0, 2.0, 0.0, 0.0), (0.7, 3.3, 0.0, 0.0), (-1.1, 5.5, 0.4, 0.0),
                                         (0.35, 8.0, 0.0, 0.3), (-0.2, 1.2, -2.0, 0.5)])
def test_vertical_edge_projects_to_f_x_over_z_and_disparity(X, Z, yaw, pan):
    scene = step_scene(X, Z, yaw + pan)
    pose = np.array([0.0, 0.0, yaw])
    d, f = RIG.d, RIG.f
    expect = {"left": f * (X + d) / Z + RIG.cx, "right": f * (X - d) / Z + RIG.cx}
    rng = np.random.default_rng(7)
    found = {}
    for which in ("left", "right"):
        img = render_camera(scene, pose, pan, 0.0, which, RIG, ST)
        col = edge_column(img[int(RIG.cy)], expect[which])
        assert abs(col - expect[which]) < 0.15, (which, col, expect[which])   # 1/(2*supersample) + margin
        # with the sensor noise, the mean over the rows the wall covers is within 0.5 px
        noisy = add_noise(img, RIG.pixel_noise, rng).astype(float)
        rows = noisy[int(RIG.cy) - 40: int(RIG.cy) + 40].mean(axis=0)
        found[which] = edge_column(rows, expect[which])
        assert abs(found[which] - expect[which]) < 0.5
    assert abs((found["left"] - found["right"]) - 2 * d * f / Z) < 0.5


def test_wall_rows_follow_depth():
    Z = 4.0
    img = render_camera(step_scene(0.5, Z), np.zeros(3), 0.0, 0.0, "left", RIG, ST)
    col = img[:, 100]
    top = RIG.cy - RIG.f * (2.6 - RIG.head_height) / Z
    bottom = RIG.cy + RIG.f * RIG.head_height / Z
    wall = col[int(RIG.cy)]
    inside = np.nonzero(np.abs(col - wall) < 1e-3)[0]
    assert abs(inside[0] - 0.5 - top) < 1.0 and abs(inside[-1] + 0.5 - bottom) < 1.0
    assert abs(col[0] - ST.ceiling_grey) < 1e-3 and abs(col[-1] - ST.floor_grey) < 1e-3


@pytest.mark.parametrize("tilt", [0.2, -0.15])
def test_tilted_image_is_the_rotated_view(tilt):
    X, Z = 0.4, 3.0
    img = render_camera(step_scene(X, Z), np.zeros(3), 0.0, tilt, "left", RIG, ST)
    Rt = tilt_rotation(tilt)
    z = np.linspace(0.05, 2.55, 2000)
    P = np.column_stack([np.full_like(z, X + RIG.d), RIG.head_height - z, np.full_like(z, Z)]) @ Rt  # tilted coords
    u = RIG.f * P[:, 0] / P[:, 2] + RIG.cx
    v = RIG.f * P[:, 1] / P[:, 2] + RIG.cy
    checked = 0
    for r in range(20, RIG.height - 20, 37):
        if not (v.min() + 2 < r < v.max() - 2):
            continue
        uc = float(np.interp(r, v if v[0] < v[-1] else v[::-1], u if v[0] < v[-1] else u[::-1]))
        col = edge_column(img[r], uc)
        assert abs(col - uc) < 0.5, (r, col, uc)
        checked += 1
    assert checked >= 5


def test_coplanar_equal_grey_walls_make_no_edge_but_corners_do():
    flat = Scene(segments=[[3, 5, 3, 0.2], [3, 0.2, 3, -5]], seg_grey=[150, 150], ceiling=2.6)
    row = render_camera(flat, np.zeros(3), 0.0, 0.0, "left", RIG, ST)[int(RIG.cy)]
    assert np.ptp(row) < 1e-3
    corner = Scene(segments=[[3, 5, 3, 0.2], [3, 0.2, 6, 0.2]], seg_grey=[150, 150], ceiling=2.6)
    img = render_camera(corner, np.array([0.0, -0.5, 0.0]), 0.0, 0.0, "left", RIG, ST)
    assert np.ptp(img[int(RIG.cy)]) > 5.0


def test_round_post_renders_between_its_silhouettes_and_truth_lists_them():
    scene = Scene(segments=[[6, 5, 6, -5]], seg_grey=[170], ceiling=2.6, posts=[[3.0, 0.2, 0.15]], post_grey=[100],
                  post_owner=("pillar",))
    tv = {t.owner: t for t in truth_verticals(scene, np.zeros(3), 0.0, 0.0, RIG, ST)}
    assert set(tv) == {"pillar.silhouette_left", "pillar.silhouette_right"}
    img = render_camera(scene, np.zeros(3), 0.0, 0.0, "left", RIG, ST)
    row = img[int(RIG.cy)]
    l, r = tv["pillar.silhouette_left"].column_left, tv["pillar.silhouette_right"].column_left
    assert row[int(l) + 2: int(r) - 1].max() < 110 and row[int(l) - 2] > 120 and row[int(r) + 2] > 120
    # each silhouette's truth point lies just outside the circle, where the two tangent rays meet
    for t in tv.values():
        dist = math.hypot(t.map_xy[0] - 3.0, t.map_xy[1] - 0.2)
        assert 0.15 <= dist < 0.16


def test_truth_verticals_visibility_and_frames():
    # a room corner in front, a wall end hidden behind a nearer wall, a vertex behind the robot
    segs = [[4, 2, 4, -1.2], [4, -1.2, 1, -1.2], [2, 0.5, 2, 3.0], [-3, 1, -3, -1]]
    scene = Scene(segments=segs, seg_grey=[170, 120, 95, 170], ceiling=2.6,
                  verticals=[[4, -1.2], [4, 2], [2, 0.5], [-3, 1]], vertical_owner=("corner", "hidden", "end", "behind"))
    pose = np.array([0.5, 0.2, 0.1])
    tv = {t.owner: t for t in truth_verticals(scene, pose, 0.0, 0.0, RIG, ST)}
    assert "behind" not in tv and "hidden" not in tv
    assert "corner" in tv and "end" in tv
    t = tv["corner"]
    c, s = math.cos(0.1), math.sin(0.1)
    dx, dy = 4 - 0.5, -1.2 - 0.2
    assert t.base_xy == pytest.approx((c * dx + s * dy, -s * dx + c * dy), abs=1e-9)
    Xh, Zh = -t.base_xy[1], t.base_xy[0]
    assert t.column_left == pytest.approx(RIG.f * (Xh + RIG.d) / Zh + RIG.cx, abs=1e-9)
    assert t.column_left - t.column_right == pytest.approx(2 * RIG.d * RIG.f / Zh, abs=1e-9)
    cl, cr = camera_centres(pose, 0.0, RIG)
    assert np.linalg.norm(cl - cr) == pytest.approx(RIG.baseline)


def test_pair_shares_noise_model_and_is_seeded():
    scene = step_scene(0.3, 3.0)
    a = render_pair(scene, np.zeros(3), 0.0, 0.0, RIG, ST, np.random.default_rng(3))
    b = render_pair(scene, np.zeros(3), 0.0, 0.0, RIG, ST, np.random.default_rng(3))
    assert all(np.array_equal(x, y) for x, y in zip(a, b)) and a[0].dtype == np.uint8
    clean = np.clip(np.rint(render_camera(scene, np.zeros(3), 0.0, 0.0, "left", RIG, ST)), 0, 255)
    resid = a[0].astype(float) - clean
    assert resid.std() == pytest.approx(RIG.pixel_noise, rel=0.05)


def test_bad_scene_is_refused():
    with pytest.raises(ValueError, match="zero-length"):
        Scene(segments=[[1, 1, 1, 1]], seg_grey=[100], ceiling=2.6)
    with pytest.raises(ValueError, match="ceiling"):
        Scene(segments=[[1, 1, 2, 1]], seg_grey=[100], ceiling=0.0)
    with pytest.raises(ValueError):
        RenderSettings(supersample=0)


def test_pan_tilt_joint_limits_and_speed():
    head = PanTilt(RIG)
    assert head.command(0, 1.0) and not head.command(1, 2.0)       # tilt clamped to +30 deg
    assert head.target[1] == pytest.approx(RIG.tilt_limits[1])
    for _ in range(10):
        head.step(0.1)
    assert head.q[0] == pytest.approx(1.0) and head.q[1] == pytest.approx(RIG.tilt_limits[1])
    head.command(0, -1.0)
    head.step(0.5)
    assert head.q[0] == pytest.approx(1.0 - RIG.max_speed * 0.5)


def test_core_modules_do_not_import_rclpy():
    code = "import sys, mobi_sim.camera_model; assert 'rclpy' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)
