"""Each sonar echo mechanism against its closed form, on small hand-built scenes (and one compiled
world with a recessed door)."""
import math
import subprocess
import sys

import numpy as np
import pytest

from mobi_common.description import load_robot
from mobi_sim.sonar_model import (SonarModel, SonarModelSettings, SonarRing, SonarScene, beam_gain,
                                  post_max_off_axis)
from mobi_sim.world import parse_world

H = math.radians(15.0)
EXACT = SonarModelSettings(fading_sigma=0.0, noise_rel=0.0)   # deterministic: reading == true range


def ring():
    return SonarRing.from_robot(load_robot())


def scene(segments, specular=None, owners=None, concave=(), concave_owner=(), convex=(), convex_owner=(),
          posts=(), post_owner=()):
    segments = np.asarray(segments, float).reshape(-1, 4)
    n = len(segments)
    return SonarScene(segments=segments,
                      seg_specular=np.ones(n, bool) if specular is None else np.asarray(specular, bool),
                      seg_owner=owners or [f"s{i}" for i in range(n)],
                      concave=np.asarray(concave, float).reshape(-1, 2), concave_owner=list(concave_owner),
                      convex=np.asarray(convex, float).reshape(-1, 2), convex_owner=list(convex_owner),
                      posts=np.asarray(posts, float).reshape(-1, 3), post_owner=list(post_owner))


def fire1(model, S, theta, seed=0):
    return model.fire_at(np.array([S], float), np.array([theta]), np.random.default_rng(seed))[0]


def test_core_module_is_pure():
    code = ("import sys; import mobi_sim.sonar_model, mobi_sim.bumper_model; "
            "assert 'rclpy' not in sys.modules, 'rclpy imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_ring_geometry_from_robot_yaml():
    r = ring()
    assert r.count == 12
    assert r.half_angle == pytest.approx(H, abs=1e-12)
    S, th = r.sensor_poses((1.0, 2.0, math.pi / 2), [0, 3])
    np.testing.assert_allclose(S[0], [1.0, 2.325], atol=1e-12)         # sensor 0 faces the yaw
    np.testing.assert_allclose(S[1], [1.0 - 0.325, 2.0], atol=1e-12)   # sensor 3 at +90 deg more
    np.testing.assert_allclose(th, [math.pi / 2, math.pi], atol=1e-12)


def test_plane_echo_is_the_perpendicular_distance_inside_the_half_beam():
    m = SonarModel(scene([[-20, 2.0, 20, 2.0]], owners=["wall"]), ring(), EXACT)
    for off in np.radians(np.linspace(-14.9, 14.9, 31)):
        rd = fire1(m, (0.3, 0.0), math.pi / 2 + off)
        assert rd.mechanism == "plane" and rd.owner == "wall"
        assert rd.range == pytest.approx(2.0, abs=1e-12)
        np.testing.assert_allclose(rd.hit, [0.3, 2.0], atol=1e-12)


def test_no_echo_from_a_specular_plane_beyond_the_half_beam():
    m = SonarModel(scene([[-20, 2.0, 20, 2.0]]), ring(), EXACT)
    for off in np.radians([15.2, 16, 20, 30, 45, 60, 80, -15.2, -40, -80]):
        rd = fire1(m, (0.0, 0.0), math.pi / 2 + off)
        assert rd.mechanism == "none" and rd.range == math.inf and rd.true_range == math.inf


def test_plane_echo_needs_its_foot_on_the_segment():
    m = SonarModel(scene([[0.5, 2.0, 5.0, 2.0]]), ring(), EXACT)      # foot of (0, 0) is (0, 2): off it
    assert fire1(m, (0.0, 0.0), math.pi / 2 + 0.2).mechanism == "none"
    assert fire1(m, (0.6, 0.0), math.pi / 2 + 0.2).range == pytest.approx(2.0, abs=1e-12)


def test_dihedral_returns_its_vertex_range_across_the_whole_cone():
    # room corner V = (3, 2): walls y = 2 (x <= 3) and x = 3 (y <= 2); the sensor sees the concave side
    sc = scene([[-5, 2, 3, 2], [3, 2, 3, -5]], owners=["north", "east"], concave=[[3, 2]],
               concave_owner=["north+east"])
    m = SonarModel(sc, ring(), EXACT)
    S = np.array([0.0, 0.0])
    bearing = math.atan2(2, 3)
    for off in np.radians(np.linspace(-14.9, 14.9, 30)):
        rd = fire1(m, S, bearing + off)
        assert rd.mechanism == "dihedral" and rd.owner == "north+east"
        assert rd.range == pytest.approx(math.hypot(3, 2), abs=1e-12)
    for off in np.radians([15.5, -15.5]):
        assert fire1(m, S, bearing + off).mechanism == "none"
    # behind the corner (outside its free-space wedge) there is no retro-reflection
    rd = fire1(m, (4.0, 3.0), math.atan2(-1, -1))
    assert rd.mechanism != "dihedral"


def _door_world():
    return parse_world({
        "format": "mobi_world/1", "name": "door_test",
        "materials": {"plaster": {"grey": 170, "specular": True}, "wood": {"grey": 95, "specular": True}},
        "walls": [{"id": "north", "points": [[-10, 1.0], [10, 1.0]], "material": "plaster"},
                  {"id": "south", "points": [[-10, -1.0], [10, -1.0]], "material": "plaster"}],
        "doors": [{"id": "door_a", "wall": "north", "center": 12.0, "width": 0.9, "recess": 0.07,
                   "recess_side": "left", "state": "closed", "material": "wood", "leads_to": "room_a"}],
        "rooms": [{"id": "room_a", "polygon": [[1.5, 1.0], [2.5, 1.0], [2.5, 3.0], [1.5, 3.0]]}],
        "halls": [{"id": "hall", "polygon": [[-10, -1], [10, -1], [10, 1], [-10, 1]]}],
        "robot_start": [0, 0, 0]}, "door_test")


def test_recessed_door_corner_returns_its_vertex_across_the_whole_cone():
    w = _door_world()
    m = SonarModel(SonarScene.from_world(w), ring(), EXACT)
    k = [i for i, o in enumerate(w.concave_owner) if "door_a" in o and w.concave[i][0] > 2.4][0]
    V = w.concave[k]                                   # far panel-jamb corner (2.45, 1.07)
    S = np.array([0.6, -0.2])
    bearing = math.atan2(*(V - S)[::-1])
    ranges = []
    for off in np.radians(np.linspace(-14.9, 14.9, 21)):
        rd = fire1(m, S, bearing + off)
        assert rd.mechanism == "dihedral", (math.degrees(off), rd)
        assert "door_a" in rd.owner
        ranges.append(rd.range)
    np.testing.assert_allclose(ranges, np.hypot(*(V - S)), atol=1e-12)


def test_multipath_range_is_half_the_round_trip_path():
    # mirror y = 1; oblique far face x - y = 4 with normal-incidence foot F = (3, -1) from S' = (0, 2)
    sc = scene([[-5, 1, 5, 1], [2.5, -1.5, 4.5, 0.5]], owners=["mirror", "far"])
    m = SonarModel(sc, ring(), EXACT)
    S = np.array([0.0, 0.0])
    Q, F = np.array([1.0, 1.0]), np.array([3.0, -1.0])
    half_path = np.hypot(*(Q - S)) + np.hypot(*(F - Q))              # = |S' - F| = 3 sqrt(2)
    for off in np.radians(np.linspace(-14.5, 14.5, 15)):
        rd = fire1(m, S, math.pi / 4 + off)
        assert rd.mechanism == "multipath" and rd.owner == "far" and rd.via == "mirror"
        assert rd.range == pytest.approx(half_path, abs=1e-12)
        assert half_path == pytest.approx(3 * math.sqrt(2), abs=1e-12)
        np.testing.assert_allclose(rd.hit, F, atol=1e-12)
    assert fire1(m, S, math.pi / 4 + math.radians(16)).mechanism == "none"
    # a smooth-wall double bounce only: make the mirror rough and the path disappears
    m2 = SonarModel(scene(sc.segments, specular=[False, True], owners=["mirror", "far"]), ring(),
                    SonarModelSettings(fading_sigma=0.0, noise_rel=0.0, rho_diffuse=0.0))
    assert fire1(m2, S, math.pi / 4).mechanism == "none"


def test_multipath_through_a_dihedral():
    # mirror y = 1, corner V = (4, -1) of faces y = -1 (x <= 4) and x = 4 (y >= -1): S' = (0, 2)
    sc = scene([[-5, 1, 3.8, 1], [-5, -1, 4, -1], [4, -1, 4, 0.8]], owners=["mirror", "south", "end"],
               concave=[[4, -1]], concave_owner=["south+end"])
    m = SonarModel(sc, ring(), EXACT)
    Sp, V = np.array([0.0, 2.0]), np.array([4.0, -1.0])
    Q = Sp + (1.0 / 3.0) * (V - Sp)                    # where S'V crosses y = 1
    rd = fire1(m, (0.0, 0.0), math.atan2(Q[1], Q[0]))
    assert rd.mechanism == "multipath" and rd.owner == "south+end" and rd.via == "mirror"
    assert rd.range == pytest.approx(np.hypot(*(V - Sp)), abs=1e-12)


def test_post_echo_only_within_the_sensitivity_threshold():
    s = EXACT
    for r_true, radius in [(1.0, 0.12), (2.9, 0.1), (4.0, 0.12), (6.0, 0.2)]:
        m = SonarModel(scene(np.zeros((0, 4)), posts=[[r_true + radius, 0.0, radius]], post_owner=["p"]),
                       ring(), s)
        a_max = post_max_off_axis(r_true, radius, H, s)
        assert 0 < a_max <= H
        inside = np.linspace(0, a_max - 1e-3, 6)
        for a in inside:
            rd = fire1(m, (0.0, 0.0), a)
            assert rd.mechanism == "post" and rd.owner == "p"
            assert rd.range == pytest.approx(r_true, abs=1e-12)
        if a_max < H - 2e-3:   # beyond the threshold angle (still inside the cone): silent
            for a in np.linspace(a_max + 1e-3, H - 1e-3, 4):
                assert fire1(m, (0.0, 0.0), a).mechanism == "none"
    # strength closed form at the threshold angle
    r_true, radius = 2.9, 0.1
    a_max = post_max_off_axis(r_true, radius, H, s)
    amp = s.rho_post * beam_gain(a_max, H, s.beam_falloff) * math.sqrt(radius / (2 * r_true)) / r_true
    assert amp == pytest.approx(s.threshold, rel=1e-9)
    assert post_max_off_axis(20.0, 0.05, H, s) == -1.0                # too far: never detected


def test_convex_edge_is_weak():
    s = EXACT
    m = SonarModel(scene(np.zeros((0, 4)), convex=[[1.0, 0.0]], convex_owner=["e"]), ring(), s)
    r_axis = s.ref_range * math.sqrt(s.rho_edge / s.threshold)       # on-axis detection limit
    m_far = SonarModel(scene(np.zeros((0, 4)), convex=[[r_axis + 0.05, 0.0]], convex_owner=["e"]), ring(), s)
    m_near = SonarModel(scene(np.zeros((0, 4)), convex=[[r_axis - 0.05, 0.0]], convex_owner=["e"]), ring(), s)
    assert fire1(m_near, (0, 0), 0.0).mechanism == "edge"
    assert fire1(m_far, (0, 0), 0.0).mechanism == "none"
    rd = fire1(m, (0, 0), 0.05)
    assert rd.mechanism == "edge" and rd.range == pytest.approx(1.0, abs=1e-12)


def test_rough_wall_returns_at_oblique_incidence_and_a_smooth_one_does_not():
    seg = [[-20, 1.5, 20, 1.5]]
    s = EXACT
    smooth = SonarModel(scene(seg, specular=[True]), ring(), s)
    rough = SonarModel(scene(seg, specular=[False]), ring(), s)
    th = math.pi / 2 - math.radians(40)     # 40 deg off normal incidence
    assert fire1(smooth, (0, 0), th).mechanism == "none"
    rd = fire1(rough, (0, 0), th)
    assert rd.mechanism == "diffuse"
    # first arrival: the nearest face point whose Lambertian echo clears the threshold, closed form
    # strength(psi) = rho_diffuse cos(psi) g(psi - 40 deg) / r(psi)^2 with r = 1.5 / cos(psi), psi the
    # angle off the normal; the model samples the face every ~30/11 deg, so it may be one sample late
    psi = np.radians(np.linspace(25, 55, 30001))
    r = 1.5 / np.cos(psi)
    amp = s.rho_diffuse * np.cos(psi) * beam_gain(np.abs(psi - math.radians(40)), H, s.beam_falloff) / r ** 2
    r_first = r[np.argmax(amp >= s.threshold)]
    assert r_first > 1.5 / math.cos(math.radians(25)) + 0.01       # the cone edge itself is too weak here
    assert r_first - 1e-6 <= rd.range <= 1.5 / np.cos(psi[np.argmax(amp >= s.threshold)] + math.radians(3))
    assert rd.strength >= s.threshold
    # normal incidence on a rough face still gives the plane echo
    assert fire1(rough, (0, 0), math.pi / 2).range == pytest.approx(1.5, abs=1e-12)


def test_occlusion_and_first_echo_wins():
    # a post at 1.5 m in front of a wall at 3 m: the post wins; a short wall between hides the corner
    m = SonarModel(scene([[-5, 3, 5, 3]], posts=[[0, 1.6, 0.1]], post_owner=["p"]), ring(), EXACT)
    rd = fire1(m, (0, 0), math.pi / 2)
    assert rd.mechanism == "post" and rd.range == pytest.approx(1.5, abs=1e-12)
    m2 = SonarModel(scene([[-5, 3, 5, 3]], posts=[[0.0, 3.5, 0.1]], post_owner=["p"]), ring(), EXACT)
    assert fire1(m2, (0, 0), math.pi / 2).mechanism == "plane"            # the post behind the wall is hidden
    sc = scene([[-5, 2, 3, 2], [3, 2, 3, -5], [1.0, 0.3, 1.0, 1.2]], concave=[[3, 2]], concave_owner=["c"])
    rd = fire1(SonarModel(sc, ring(), EXACT), (0, 0), math.atan2(2, 3))
    assert rd.mechanism != "dihedral"


def test_rep117_limits():
    r = ring()
    near = SonarModel(scene([[-5, 0.1, 5, 0.1]]), r, EXACT)
    assert fire1(near, (0, 0), math.pi / 2).range == -math.inf
    far = SonarModel(scene([[-50, 11.0, 50, 11.0]]), r, EXACT)
    rd = fire1(far, (0, 0), math.pi / 2)
    assert rd.range == math.inf and rd.mechanism == "none"
    assert fire1(SonarModel(scene(np.zeros((0, 4))), r, EXACT), (0, 0), 0.0).range == math.inf


def test_noise_is_about_one_percent_of_the_reading():
    s = SonarModelSettings(fading_sigma=0.0)
    m = SonarModel(scene([[-20, 3.0, 20, 3.0]]), ring(), s)
    n = 3000
    S = np.zeros((n, 2))
    th = np.full(n, math.pi / 2)
    reads = m.fire_at(S, th, np.random.default_rng(7))
    r = np.array([x.range for x in reads])
    amp = s.rho_specular_plane / 3.0
    sigma = s.noise_rel * (1 + s.threshold / amp) * 3.0
    assert abs(r.mean() - 3.0) < 4 * sigma / math.sqrt(n)
    assert r.std() == pytest.approx(sigma, rel=0.06)
    assert 0.009 * 3.0 < sigma < 0.0115 * 3.0


def test_crosstalk_between_sensors_fired_together():
    # sensors at (+-0.5, 0) with axes 70 / 110 deg: no direct plane echo (normal 20 deg off), but the
    # chirp of one mirrored by the wall y = 2 enters the other's cone
    m = SonarModel(scene([[-10, 2, 10, 2]], owners=["wall"]), ring(), EXACT)
    S = np.array([[-0.5, 0.0], [0.5, 0.0]])
    th = np.radians([70.0, 110.0])
    alone = m.fire_at(S, th, np.random.default_rng(0), group=None)
    assert [x.mechanism for x in alone] == ["none", "none"]
    together = m.fire_at(S, th, np.random.default_rng(0), group=[0, 0], sensor_ids=[4, 5])
    assert [x.mechanism for x in together] == ["crosstalk", "crosstalk"]
    assert together[1].via == "sonar_4" and together[0].via == "sonar_5"
    for x in together:
        assert x.range == pytest.approx(0.5 * math.hypot(1.0, 4.0), abs=1e-12)


def test_bad_settings_and_scene_are_refused():
    with pytest.raises(ValueError, match="threshold"):
        SonarModelSettings(threshold=0.0)
    with pytest.raises(ValueError, match="noise_rel"):
        SonarModelSettings(noise_rel=-0.1)
    with pytest.raises(ValueError, match="diffuse_samples"):
        SonarModelSettings(diffuse_samples=1)
    with pytest.raises(ValueError, match="zero-length"):
        scene([[1, 1, 1, 1]])
    with pytest.raises(ValueError, match="seg_owner"):
        SonarScene(segments=[[0, 0, 1, 0]], seg_specular=[True], seg_owner=[], concave=[], concave_owner=[],
                   convex=[], convex_owner=[], posts=[], post_owner=[])


def test_vectorized_model_agrees_with_the_plain_python_reference():
    # the default world, sensors anywhere in corridor_1 at any heading: same first echo (range and
    # mechanism) from SonarModel and from reference_first_echo (one face at a time), no fading/noise
    from mobi_sim.sonar_model import reference_first_echo
    from mobi_sim.world import load_world

    w = load_world()
    sc, r = SonarScene.from_world(w), ring()
    m = SonarModel(sc, r, EXACT)
    rng = np.random.default_rng(5)
    mechs = set()
    poses = [(5.0, 0.0, 0.1), (rng.uniform(1.0, 19.0), rng.uniform(-0.6, 0.6), rng.uniform(-math.pi, math.pi))]
    for pose in poses:
        S, th = r.sensor_poses(pose)
        vec = m.fire_at(S, th, rng)
        for k in range(r.count):
            r_ref, m_ref = reference_first_echo(sc, r, EXACT, S[k], th[k])
            assert vec[k].mechanism == m_ref, (pose, k)
            if math.isinf(r_ref):
                assert math.isinf(vec[k].true_range)
            else:
                assert vec[k].true_range == pytest.approx(r_ref, abs=5e-3 if m_ref == "diffuse" else 1e-9)
            mechs.add(m_ref)
    assert {"plane", "dihedral", "multipath"} <= mechs
