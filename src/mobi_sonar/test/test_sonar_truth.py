"""The sonar interpreter on seeded scans of the simulator's echo physics (mobi_sim.sonar_model, the
same model the sim node runs) in three worlds, scored against the simulator's truth labels (which
the interpreter never reads). A small seeded subset of ``mobi experiment sonar_features`` (50 seeds,
docs/sonar.md); the floors below are what the interpreter achieves, the experiment records how far
that is from the issue's targets."""
import math

import numpy as np
import pytest

from mobi_common.description import load_robot
from mobi_sim.world import load_world
from mobi_sonar.evaluation import evaluate, simulate_scan, _majority
from mobi_sonar.features import InterpretSettings, Ring, interpret, resolve_two_views

ROBOT = load_robot()
RING = Ring.from_robot(ROBOT)


@pytest.fixture(scope="module")
def metrics():
    return evaluate(list(range(6)), robot=ROBOT)


def test_wall_lines_match_the_true_walls(metrics):
    ln = metrics["lines"]
    assert ln["matched"] >= 20
    assert ln["angle_err_deg_median_over_scans"] <= 1.0            # issue 11: <= 1 deg
    assert ln["offset_err_m_median_over_scans"] <= 0.02            # issue 11: <= 2 cm
    assert ln["unmatched"] <= 0.1 * ln["matched"]
    # the covariance: the median NEES of 2 dof is ln 4 = 1.39 for a consistent estimator
    assert 0.9 <= ln["nees_median"] <= 2.2


def test_corners_are_rarely_invented(metrics):
    c = metrics["corners"]
    assert c["certain"] >= 10
    assert c["precision"] >= 0.75          # 50 seeds: 0.91 (docs/sonar.md)
    assert c["recall_within_3m"] >= 0.3
    assert c["position_err_m_median"] <= 0.08


def test_specular_flags_and_free_space(metrics):
    sp = metrics["specular"]
    assert sp["precision"] >= 0.8 and sp["recall"] >= 0.5
    # no true wall inside the free-space polygon by more than 5 cm, in any scan
    assert metrics["free_space"]["max_intrusion_m"] <= 0.05


def _hypotheses(world, pose, seed):
    """(line, corner, truth mechanism) of every one-beam region of a scan at ``pose`` (map), in map."""
    from mobi_sonar.features import bearing_groups, fit_corner, fit_plane, regions

    sim = simulate_scan(world, pose, ROBOT, seed, pose_cov_end=np.zeros((3, 3)))
    s = InterpretSettings()
    regs = regions(bearing_groups(sim.data, s), sim.data, RING, s)
    out = []
    for r in regs:
        if abs(r.width - 2 * RING.half_angle) > s.beam_width_slack:
            continue
        ln, co = fit_plane(sim.data, r, RING, s), fit_corner(sim.data, r, RING, s)
        if ln is None or co is None:
            continue
        mech, owner, frac = _majority(sim.truth, [int(sim.data.index[i]) for i in r.readings])
        if frac >= 0.9 and mech in ("plane", "dihedral"):
            out.append((ln, co, mech, owner))
    return out


def test_two_viewpoints_resolve_one_beam_segments_of_the_hallway():
    """From a stop in the default hallway and three others 1 m or so away, the one-beam segments seen
    from both (wall echoes and door-corner echoes alike) are resolved into the class the truth says,
    or left ambiguous; never the wrong one. The motion between the stops is known exactly here."""
    from mobi_common import se2

    world = load_world()
    A = np.array([2.0, 0.0, 0.0])
    ha = _hypotheses(world, A, 11)
    resolved = {"plane": 0, "corner": 0}
    for k, B in enumerate(([3.0, -0.2, 0.3], [1.0, 0.2, 0.3], [1.2, -0.3, 0.0])):
        B = np.array(B)
        hb = _hypotheses(world, B, 12 + k)
        T_ab = se2.compose(se2.inverse(A), B)
        for la, ca, mech, owner in ha:
            for lb, cb, mech_b, owner_b in hb:
                if owner_b != owner or mech_b != mech:
                    continue
                kind, _, _ = resolve_two_views(la, ca, lb, cb, T_ab, np.diag([1e-6, 1e-6, 1e-8]))
                want = "corner" if mech == "dihedral" else "plane"
                assert kind in (want, "ambiguous"), (B, owner, mech, kind)
                resolved[want] += kind == want
    assert resolved["corner"] >= 2 and resolved["plane"] >= 2, resolved


def test_the_experiment_command_writes_metrics_and_figures(tmp_path):
    import json
    import subprocess
    import sys

    out = tmp_path / "exp"
    run = subprocess.run([sys.executable, "-m", "mobi_launch.cli", "experiment", "sonar_features", "--seeds", "3",
                          "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    m = json.loads((out / "metrics.json").read_text())
    assert m["scans"] == 3 and m["lines"]["matched"] > 0
    for name in ("sonar_features.png", "fig7_default_hallway.png", "fig7_t_junction.png", "fig7_room_posts.png"):
        assert (out / name).stat().st_size > 10_000, name
    assert "[experiment] walls:" in run.stdout and "scan 3/3" in run.stdout


def test_a_second_viewpoint_keeps_corners_real_and_finds_more_mirrors(metrics):
    """Each scan interpreted with the walls of one 1 m away (as known walls: mirrors and corner
    hosts) and combined with it (combine_views; odometry with 2 cm / 1 deg noise): corners stay real
    and placed within a few cm, and more of the multipath readings are recognised than from one scan."""
    two = evaluate(list(range(6)), robot=ROBOT, two_views=True)
    c2 = two["corners"]
    assert c2["precision"] >= 0.8 and c2["recall_within_3m"] >= 0.3
    assert c2["position_err_m_median"] <= 0.06
    assert two["specular"]["recall"] > two["alone"]["specular"]["recall"]      # the same scans alone
    assert two["specular"]["precision"] >= 0.75


@pytest.mark.parametrize("world_name, seed", [("default_hallway", 42), ("default_hallway", 84), ("room_posts", 91)])
def test_a_mixture_of_faces_is_never_a_wall(world_name, seed):
    """Scans of the experiment where one region's echoes come from two faces at nearly one range:
    a jamb and the wall beside it (diffuse, seeds 42 and 84), a jamb's edge diffracting beside a
    wall's echo (seed 91). Fitted as one plane, its readings' reduced chi2 is 1.8-2.7 where every
    single face of seeds 1-100 stays at or below 1.6, and the line is off its wall by many sigma.
    With the misfit gate it is no wall; every wall left matches its face within its covariance.
    (Without the gate, and without the refit to a wall's plane echoes, which by itself makes seed
    42's region a clean wall: its jamb's diffuse echoes lie outside the cone of the wall's normal.)"""
    from mobi_sonar.evaluation import CASES, random_stop, run_scan, world_path

    world = load_world(world_path(world_name))
    stop = random_stop(world, CASES[world_name], np.random.default_rng(10_000 + seed))
    gate = InterpretSettings().misfit_chi2r
    _, f_off, sc_off = run_scan(world, stop, ROBOT, seed, settings=InterpretSettings(misfit_chi2r=1e9,
                                                                                     cone_trim=False))
    assert any(ln.chi2r > gate for ln in f_off.lines if not ln.may_be_corner)
    _, f_on, sc_on = run_scan(world, stop, ROBOT, seed)
    assert not any(ln.chi2r > gate for ln in f_on.lines if not ln.may_be_corner)
    assert max((e[2] for e in sc_on.line_err), default=0.0) < max((e[2] for e in sc_off.line_err), default=0.0)
    assert max((e[2] for e in sc_on.line_err), default=0.0) < 20.0


def test_a_wall_is_fitted_to_its_plane_echoes_only():
    """default_hallway seed 85: a wall 0.71 m away and a door jamb's edge beside it echo at nearly
    one range, and one region holds 356 plane echoes of the wall and 108 of the edge, whose
    reduced chi2 (1.33) passes the misfit gate. Fitted to all of them the wall is 2.2 deg off, at
    NEES 61. A plane echoes only while its normal lies inside the cone, and the edge's echoes come
    from bearings more than h off the fitted normal: refitted to the rest, the wall keeps only its
    own plane echoes and matches its face."""
    from mobi_sonar.evaluation import CASES, _nearest_face, random_stop, run_scan, true_line, world_path

    world = load_world(world_path("default_hallway"))
    stop = random_stop(world, CASES["default_hallway"], np.random.default_rng(10_000 + 85))

    def the_wall(settings):
        """The nearest certain wall (0.71 m), its readings' true mechanisms, (d_rho, d_alpha, NEES)."""
        sim, f, _ = run_scan(world, stop, ROBOT, 85, settings=settings)
        ln = min((w for w in f.lines if not w.may_be_corner), key=lambda w: w.rho)
        mech = [sim.truth[i].mechanism for i in ln.readings]
        face = _nearest_face(world, stop, [sim.truth[i].hit for i in ln.readings if sim.truth[i].mechanism == "plane"])
        rho, alpha = true_line(world.segments[face], stop)
        d = np.array([ln.rho - rho, math.remainder(ln.alpha - alpha, 2 * math.pi)])
        return ln, mech, (d[0], d[1], float(d @ np.linalg.solve(ln.cov, d)))

    before, mech_b, err_b = the_wall(InterpretSettings(cone_trim=False))
    after, mech_a, err_a = the_wall(InterpretSettings())
    assert before.rho == pytest.approx(0.71, abs=0.02) and after.rho == pytest.approx(0.71, abs=0.02)
    assert mech_b.count("edge") > 100 and err_b[2] > 30.0
    assert set(mech_a) == {"plane"} and len(mech_a) >= 0.95 * mech_b.count("plane")
    assert err_a[2] < 10.0 and abs(err_a[1]) < abs(err_b[1])


def test_free_space_stops_short_of_a_wall_merged_with_the_panel_behind_it():
    """t_junction seed 73: at 7 m a wall's face and the door panel recessed 20 cm behind it echo
    within one reading's range noise (7 cm) and make one line at the panel's depth, with a rho
    sigma of 4 mm. Pulling the line's feet in by that sigma left the wall beside the door 8.2 cm
    inside the free-space polygon; pulled in by their readings' own noise they stop short of it."""
    from mobi_sonar.evaluation import CASES, random_stop, run_scan, world_path

    world = load_world(world_path("t_junction"))
    stop = random_stop(world, CASES["t_junction"], np.random.default_rng(10_000 + 73))
    _, feats, sc = run_scan(world, stop, ROBOT, 73)
    far = [ln for ln in feats.lines if not ln.may_be_corner and ln.rho > 6.5]
    assert far and math.sqrt(far[0].cov[0, 0]) < 0.01        # the merged line, known to < 1 cm in rho
    assert sc.free_intrusion <= 0.05


@pytest.mark.parametrize("world_name,seed", [("default_hallway", 9), ("room_posts", 21)])
def test_a_corner_where_another_face_meets_a_certain_wall_is_certain(world_name, seed):
    """A one-beam region 2-4 m away whose vertex the scan places on a certain wall's line (to a
    few cm across it): a convex edge diffracts too weakly to fill a beam there, so the vertex is a
    concave corner of that wall. Without the rule (``edge_reach`` 0) it stays an ambiguous
    candidate; with it, it is a certain corner at the true vertex."""
    import dataclasses

    from mobi_sonar.evaluation import CASES, _to_frame, random_stop, run_scan, world_path

    world = load_world(world_path(world_name))
    stop = random_stop(world, CASES[world_name], np.random.default_rng(10_000 + seed))
    V = _to_frame(stop, world.concave)

    def certain_near(feats):
        """The true vertices 2-4 m away that a certain corner lies within 5 cm of."""
        return {int(np.argmin(np.hypot(*(V - c.point).T))) for c in feats.corners
                if not c.ambiguous and 2.0 < np.hypot(*c.point) < 4.0 and np.min(np.hypot(*(V - c.point).T)) < 0.05}

    s = InterpretSettings()
    _, f_on, sc_on = run_scan(world, stop, ROBOT, seed, settings=s)
    _, f_off, sc_off = run_scan(world, stop, ROBOT, seed, settings=dataclasses.replace(s, edge_reach=0.0))
    assert certain_near(f_on) > certain_near(f_off)
    assert sc_on.corners_found > sc_off.corners_found and sc_on.corners_false == sc_off.corners_false


@pytest.mark.parametrize("world_name, seed", [("default_hallway", 14), ("t_junction", 37)])
def test_a_vertex_on_a_known_walls_line_is_no_mirror_image(world_name, seed):
    """Second stops of the two-view experiment, interpreted with the first stop's walls: a one-beam
    region whose vertex lies on or just behind a known wall's line, seen nearly along it (a far
    corner of the hall, a door's recess), lies far past the wall along its axis but not across it.
    Only a vertex more than ``recess_max`` behind the wall across it is taken for a mirror image;
    the along-axis test alone had taken the whole region as specular (208 and 356 dihedral first
    echoes flagged). The true double bounces flagged are the same 745 and 1136 as before."""
    from mobi_sonar.evaluation import CASES, random_stop, run_pair, second_stop, world_path

    world = load_world(world_path(world_name))
    rng = np.random.default_rng(10_000 + seed)
    stop = random_stop(world, CASES[world_name], rng)
    stop_b = second_stop(world, CASES[world_name], stop, rng)
    sim, feats, score, *_ = run_pair(world, stop, stop_b, ROBOT, seed)
    mech = [sim.truth[i].mechanism for i in feats.specular]
    assert mech.count("multipath") > 500 and mech.count("dihedral") == 0
