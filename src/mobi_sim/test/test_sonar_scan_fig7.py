"""The paper's Fig 7 in the default hallway: a rotational scan at 5 deg steps with 5 readings per
step shows phenomena a-f, asserted on the truth labels (and their closed forms), saved as a PNG."""
import math

import numpy as np
import pytest

from mobi_common.description import load_robot
from mobi_sim.sonar_model import (SonarModel, SonarModelSettings, SonarRing, SonarScene, plot_rotational_scan,
                                  rotational_scan, scan_phenomena, wall_of)
from mobi_sim.world import load_world

# In corridor_1 (y in [-1, 1]) between the closed doors 101/102 (x ~ 3.5-4.5) and 103 (x ~ 8).
POSITION = (5.0, 0.0)
SETTINGS = SonarModelSettings()
SIDE_WALLS = {"corridor_north", "corridor_south"}


@pytest.fixture(scope="module")
def scan():
    world = load_world()
    model = SonarModel(SonarScene.from_world(world), SonarRing.from_robot(load_robot()), SETTINGS)
    # the ring turns in place by 5 deg six times: 12 sensors x 6 steps = 72 bearings, 5 readings each
    rows = rotational_scan(model, POSITION, 0.0, 6, math.radians(5), 5, np.random.default_rng(11))
    return world, rows, scan_phenomena(rows, world, SETTINGS.noise_rel)


def _segs_of(world, owner):
    return [s for s, o in zip(world.segments, world.seg_owner) if o == owner]


def _perp(S, seg):
    a, b = seg[:2], seg[2:]
    d = (b - a) / np.hypot(*(b - a))
    return abs((S - a)[0] * d[1] - (S - a)[1] * d[0])


def _mirror(S, seg):
    a, b = seg[:2], seg[2:]
    d = (b - a) / np.hypot(*(b - a))
    n = np.array([-d[1], d[0]])
    return S - 2 * float((S - a) @ n) * n


def _first_face_along(world, S, axis):
    """Distance along the axis to the first face it crosses (a plain ray cast)."""
    u = np.array([math.cos(axis), math.sin(axis)])
    best = math.inf
    for s in world.segments:
        a, d = s[:2], s[2:] - s[:2]
        den = u[0] * d[1] - u[1] * d[0]
        if abs(den) < 1e-12:
            continue
        q = a - S
        t = (q[0] * d[1] - q[1] * d[0]) / den
        v = (q[0] * u[1] - q[1] * u[0]) / den
        if t > 1e-9 and 0 <= v <= 1:
            best = min(best, t)
    return best


def test_scan_shape(scan):
    world, rows, ph = scan
    assert len(rows) == 72 * 5 and len(ph["groups"]) == 72
    bearings = np.sort([math.degrees(g["bearing"]) % 360 for g in ph["groups"]])
    np.testing.assert_allclose(np.diff(bearings), 5.0, atol=1e-9)


def test_a_small_noise_near_normal_incidence(scan):
    world, rows, ph = scan
    G = ph["groups"]
    side = [i for i in ph["a"] if G[i]["label"][1] in SIDE_WALLS]
    assert {G[i]["label"][1] for i in side} == SIDE_WALLS
    for i in side:
        g = G[i]
        r_true = np.array([x.true_range for x in g["readings"]])
        perp = [min(_perp(x.origin, s) for s in _segs_of(world, x.owner)) for x in g["readings"]]
        np.testing.assert_allclose(r_true, perp, atol=1e-9)
        # a tight Gaussian: ~1 % of the reading, mean on the truth
        assert g["ranges"].std() <= 0.025 * r_true.mean()
        assert abs(g["ranges"].mean() - r_true.mean()) <= 0.03 * r_true.mean()


def test_b_straight_line_runs_off_walls(scan):
    world, rows, ph = scan
    G = ph["groups"]
    runs = {G[r[0]]["label"][1]: r for r in ph["b"]}
    assert SIDE_WALLS <= set(runs)
    for wall in SIDE_WALLS:
        run = runs[wall]
        # a plane echoes while its normal is inside the 30 deg cone: 30/5 + 1 bearings
        assert 6 <= len(run) <= 7
        for i in run:
            for x in G[i]["readings"]:
                assert x.mechanism == "plane" and x.owner == wall
                # regions of constant depth: the perpendicular distance from the sensor to the wall
                assert x.true_range == pytest.approx(min(_perp(x.origin, s) for s in _segs_of(world, wall)), abs=1e-9)
                assert abs(x.range - x.true_range) <= 5 * SETTINGS.noise_rel * 2 * x.true_range


def test_c_specular_and_multipath_long_readings_at_grazing_angles(scan):
    world, rows, ph = scan
    G = ph["groups"]
    assert len(ph["c"]) >= 3
    for i in ph["c"]:
        for x in G[i]["readings"]:
            if x.mechanism != "multipath":
                continue
            # image source: half the round trip = |S' - hit|, S' the sensor mirrored in the via face
            assert x.true_range == pytest.approx(
                min(np.hypot(*(_mirror(x.origin, s) - x.hit)) for s in _segs_of(world, x.via)), abs=1e-6)
            # longer than the distance to the first face along the axis: the near wall was a mirror
            assert x.true_range > _first_face_along(world, x.origin, x.axis) + 0.3
    # no plane echo arrives from a face whose normal is outside the half-beam
    for g in G:
        for x in g["readings"]:
            if x.mechanism == "plane":
                u = np.array([math.cos(x.axis), math.sin(x.axis)])
                v = (x.hit - x.origin) / np.hypot(*(x.hit - x.origin))
                assert math.acos(min(1.0, float(u @ v))) <= math.radians(15) + 1e-9


def test_d_reflections_involving_both_walls(scan):
    world, rows, ph = scan
    G = ph["groups"]
    both = [i for i in ph["d"] if wall_of(world, G[i]["label"][2]) | wall_of(world, G[i]["label"][1]) >= SIDE_WALLS]
    assert both, "no multipath off one side wall returned by the other"


def test_e_larger_variation_down_the_hall(scan):
    world, rows, ph = scan
    G = ph["groups"]

    def spread(i):
        r = G[i]["ranges"][np.isfinite(G[i]["ranges"])]
        return r.std() if len(r) > 1 else 0.0
    down = np.median([spread(i) for i in ph["e"]])
    across = np.median([spread(i) for i in ph["a"] if G[i]["label"][1] in SIDE_WALLS])
    assert len(ph["e"]) >= 10
    assert down > 3 * across
    # and the readings down the hall are long
    assert np.median([np.median(G[i]["ranges"]) for i in ph["e"]]) > 3.0


def test_f_recessed_door_corner_returns_over_about_a_beam_width(scan):
    world, rows, ph = scan
    G = ph["groups"]
    assert ph["f"]
    run = max(ph["f"], key=len)
    span = 5.0 * (len(run) - 1)
    assert 20.0 <= span <= 35.0            # about the 30 deg beam width
    owner = G[run[0]]["label"][1]
    V = world.concave[world.concave_owner.index(owner)]
    assert world.doors[[d["id"] for d in world.doors].index(owner.split(".")[0])]["state"] == "closed"
    fi = 0
    for i in run:
        for x in G[i]["readings"]:
            assert x.mechanism == "dihedral" and x.owner == owner
            np.testing.assert_allclose(x.hit, V, atol=1e-12)
            assert x.true_range == pytest.approx(np.hypot(*(V - x.origin)), abs=1e-12)
            assert abs(x.range - x.true_range) <= 5 * SETTINGS.noise_rel * 2 * x.true_range
        # f_i: along the axis the chirp first meets a smooth face (wall or door), which mirrors it away
        fi += _first_face_along(world, G[i]["origin"], G[i]["axis"]) < G[i]["readings"][0].true_range - 0.05
    assert fi >= 1


def test_fig7_png(scan, tmp_path):
    world, rows, ph = scan
    out = tmp_path / "fig7_sonar_scan.png"
    plot_rotational_scan(rows, world, out, ph)
    assert out.stat().st_size > 20000
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
