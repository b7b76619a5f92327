"""The Fig 11 experiment through the real stereo pipeline (rendered frames, OpenCV), a seeded
subset: correspondence precision / recall against the truth edge ids, the pairwise filter against
odometry and the batch optimum, NEES not wildly off; the experiment command writes its outputs."""
import json

import numpy as np
import pytest

from mobi_sim.world import load_world
from mobi_worldmodel import fig11
from mobi_worldmodel.problem import Problem

SEEDS = (1, 2, 3)


@pytest.fixture(scope="module")
def runs():
    w = load_world()
    return [fig11.run_seed(w, s, variants=False) for s in SEEDS]


def test_correspondence_precision_and_recall(runs):
    tm = sum(r["correspondence"]["true_matches"] for r in runs)
    mm = sum(r["correspondence"]["matches"] for r in runs)
    rm = sum(r["correspondence"]["reobservations_matched"] for r in runs)
    ro = sum(r["correspondence"]["reobservations"] for r in runs)
    print(f"precision {tm}/{mm}, recall {rm}/{ro}")
    assert mm >= 200 and tm / mm >= 0.95
    assert rm / ro >= 0.80
    for r in runs:                      # counts per view add up
        for c in r["counts"]:
            assert c["matched"] + c["new"] + c["rejected"] == c["edges"]


def test_pairwise_reduces_the_drift_and_stays_near_the_batch_optimum(runs):
    odo = np.mean([r["scores"]["odometry"]["final_pos_err_m"] for r in runs])
    pw = np.mean([r["scores"]["pairwise"]["final_pos_err_m"] for r in runs])
    bt = np.mean([r["scores"]["batch"]["final_pos_err_m"] for r in runs])
    full = np.mean([r["scores"]["full"]["final_pos_err_m"] for r in runs])
    print(f"final position error: odometry {odo:.4f}, pairwise {pw:.4f}, full {full:.4f}, batch {bt:.4f} m")
    assert pw <= 0.15 * odo
    assert pw <= 1.5 * bt and full <= 1.25 * bt          # 3 seeds: looser than the 50-seed must-show
    for r in runs:
        for k in ("pairwise", "full", "batch"):
            assert r["scores"][k]["nees"] < 30.0               # a gross inconsistency would show here
        assert r["scores"]["pairwise"]["points_rms_m"] < 0.05


def test_problem_json_round_trip(runs):
    r = runs[0]
    d = fig11.seed_json(r)
    d2 = json.loads(json.dumps(d))
    p = Problem.from_json(d2)
    assert p.n_frames == r["problem"].n_frames == 8
    assert len(p.observations) == len(r["problem"].observations)
    from mobi_worldmodel.merge import batch, fixed_points
    b, _, flagged = fixed_points(batch, p)
    np.testing.assert_allclose(b.poses, r["estimates"]["batch"].poses, atol=1e-9)
    assert flagged == d["estimates"]["batch"]["not_fixed"]


def test_experiment_command_writes_metrics_and_figures(tmp_path, capsys):
    from mobi_launch.experiment import main
    assert main(["fig11", "--seeds", "4", "--out", str(tmp_path)]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["seeds"] == 1 and m["world"] == "default_hallway"
    for k in ("odometry", "pairwise", "full", "batch"):
        assert set(m["estimators"][k]) >= {"final_pos_err_m", "final_yaw_err_rad", "nees"}
        assert k in m["points_rms_m"]
    assert "heading_noise_x4" in m
    for f in ("seed4.json", "fig11.png", "fig10.png", "fig4.png"):
        assert (tmp_path / f).stat().st_size > 5000
    assert "[fig11] 1/1 seed 4" in capsys.readouterr().out


@pytest.mark.parametrize("scale", [9.0, 25.0, 49.0])
def test_a_leg_far_off_in_heading_still_links_its_stops(runs, scale):
    """One leg 4 sigma off in heading and another 3.5 sigma the other way (the demo's failure: a 5.7 deg
    leg merged nothing with the 5-sigma gate, every re-observation ambiguous): the hypothesis search
    links every stop, whatever the pass-1 inflation, and keeps the matches true."""
    from mobi_common import se2
    r = runs[0]
    rd = r["run"]
    s = fig11.Fig11Settings(coarse_gate_scale=scale)
    true = [se2.compose(se2.inverse(rd["poses"][i - 1]), rd["poses"][i]) for i in range(1, len(rd["poses"]))]
    _, covs = fig11.odometry_legs(rd["poses"], 1, s)
    links = np.array(true, float)
    links[2, 2] += 4.0 * np.sqrt(covs[2][2, 2])
    links[5, 2] -= 3.5 * np.sqrt(covs[5][2, 2])
    prob, filt, counts = fig11.build_problem(rd, links, covs, s)
    linked = [c["matched"] for c in counts[1:]]
    print(f"scale {scale}: matched per stop {linked}")
    assert min(linked) >= 2
    for i in (2, 5):
        err = se2.wrap(filt.links[i][2] - true[i][2])
        assert abs(err) < 3.0 * np.sqrt(filt.link_covs[i][2, 2]) + 1e-3, (i, np.degrees(err))
    cs = fig11.correspondence_score(prob)
    assert cs["precision"] >= 0.95, cs


@pytest.mark.parametrize("scale", [9.0, 25.0])
def test_the_demo_stop_that_merged_nothing_links(scale):
    """The world model's own snapshot of a demo run beside a loaded machine (test/data): leg F_3->F_4
    came out ~5.7 deg (3.4 sigma) off in heading, and with the 5-sigma pass-1 gate every
    re-observation at F_4 was ambiguous, so F_4 merged nothing, the map beyond it was 28 cm off and the
    mission failed at the door. Replayed, F_4 merges, and its heading moves by that much."""
    import math
    from pathlib import Path
    from mobi_worldmodel.online import WorldModelCore
    d = json.loads((Path(__file__).parent / "data" / "demo_loaded_stops.json").read_text())
    core, names, _ = WorldModelCore.from_json(d, fig11.Fig11Settings(coarse_gate_scale=scale))
    assert names[-1] == "F_4"
    merged = [c["matched"] for c in core.counts]
    print(f"scale {scale}: matched per stop {merged}")
    assert min(merged[1:]) >= 3
    odo = d["stops"][4]["odometry"]["mean"][2]
    moved = math.degrees(core.filt.links[3][2] - odo)
    assert -7.0 < moved < -4.5, moved


def test_a_stop_that_sees_one_point_of_the_last_links_through_older_ones():
    """A default demo's snapshot from a stress run (test/data): after a leg 4.9 deg and 18 cm off,
    F_4 saw again only one of F_3's points, so with the previous stop's points alone it merged
    nothing and the demo ended 29 cm from its goal. Four of its edges are points seen from F_1 and
    F_2, which the relational map carries into F_3 through the merged links: offered those, F_4
    merges and its link lands on the truth (from the bag's sim/ground_truth)."""
    import math
    from pathlib import Path
    from mobi_common import se2
    from mobi_worldmodel.merge import MergeSettings
    from mobi_worldmodel.online import WorldModelCore
    d = json.loads((Path(__file__).parent / "data" / "demo_stop_seeing_older_points.json").read_text())
    truth = np.array([2.304, -0.858, math.radians(-30.82)])
    only_last, _, _ = WorldModelCore.from_json(d, fig11.Fig11Settings(merge=MergeSettings(reacquire_frames=0),
                                                                      lone_match=False))
    assert only_last.counts[4]["matched"] == 0          # the failure, kept as it was
    core, names, _ = WorldModelCore.from_json(d)
    assert names[4] == "F_4"
    merged = [c["matched"] for c in core.counts]
    print(f"matched per stop {merged}; F_4 link {core.filt.links[3]}")
    assert merged[4] >= 3 and min(merged[1:]) >= 3
    older = [k for k in core.filt.steps[4]["matched"] if k not in set(core.filt.steps[3]["new"])
             and not any(o.frame == 3 and o.track == k for o in core.prob.observations)]
    assert older, "F_4's matches should include points F_3 did not see"
    err = core.filt.links[3] - truth
    err[2] = se2.wrap(err[2])
    assert np.hypot(err[0], err[1]) < 0.03 and abs(math.degrees(err[2])) < 0.5, err
    d2 = float(err @ np.linalg.solve(core.filt.link_covs[3], err))
    assert d2 < 16.27, d2                                # chi2_3 99.9 %: the link's covariance owns its error


def _pose_errors(core, names, truth) -> dict:
    """name -> (position error [cm], heading error [deg], NEES) of each stop's estimate against
    ``truth`` (name -> pose in F_0)."""
    import math
    from mobi_common import se2
    est = core.estimate()
    out = {}
    for n, X, C in zip(names, est.poses, est.pose_covs):
        e = se2.difference(X, truth[n])
        out[n] = (100 * math.hypot(e[0], e[1]), math.degrees(e[2]),
                  float(e @ np.linalg.solve(C, e)) if n != "F_0" else 0.0)
    return out


def test_a_stop_whose_one_candidate_is_one_point_links_through_it():
    """A two_doors lab mission's snapshot (seed 13, test/data, truth from the bag's
    sim/ground_truth): in the branch, F_6 saw two edges, and one of them was the junction corner
    F_5 had seen. The leg F_5 -> F_6 came out 5.9 deg off in heading (3.7 sigma), so the corner fell
    outside the gate; one candidate makes no two-match hypothesis, so F_6 merged nothing, and the
    pose stayed 9 cm off through the branch (the mission ended 26 cm from its goal). The stop's only
    candidate pair, one point and one edge, is taken (``lone_match``): F_6 lands on the truth."""
    from pathlib import Path
    from mobi_worldmodel.online import WorldModelCore
    d = json.loads((Path(__file__).parent / "data" / "lab_branch_one_point.json").read_text())
    truth = {k: np.array(v) for k, v in d["_truth"].items()}

    old, names, _ = WorldModelCore.from_json(d, fig11.Fig11Settings(coarse_gate_scale=25.0, lone_match=False))
    assert old.counts[6]["matched"] == 0 and _pose_errors(old, names, truth)["F_6"][0] > 8.0     # the failure, kept
    core, names, _ = WorldModelCore.from_json(d, fig11.Fig11Settings(coarse_gate_scale=25.0))
    merged = [c["matched"] for c in core.counts]
    err = _pose_errors(core, names, truth)
    print(f"matched per stop {merged}; errors (cm, deg, NEES) {err}")
    assert merged[6] == 1 and merged[7] >= 1
    for n in ("F_6", "F_7"):
        cm, deg, nees = err[n]
        assert cm < 3.0 and abs(deg) < 1.0 and nees < 16.27, (n, err[n])   # chi2_3 99.9 %


def test_a_stop_whose_one_point_hypotheses_support_only_themselves_links_through_a_pair():
    """A default demo's snapshot from a stress run (test/data, truth from the bag's
    sim/ground_truth): the leg F_3 -> F_4 came out 18.9 cm and 5.3 deg (3.1 sigma) off. F_4 had
    three candidates: a point F_3 saw 1.3 m away, one F_1 saw 3.1 m away, and a round pillar's edge
    seen from its other side. Each one-point hypothesis was supported by itself alone, so F_4
    merged nothing and the demo ended 29.7 cm from its goal (the same happened on the idle machine:
    24 cm). Two points fix a planar motion: the true pair links F_4 on the truth, and no pair with
    the pillar's edge passes."""
    import dataclasses
    from pathlib import Path
    from mobi_worldmodel.online import WorldModelCore
    d = json.loads((Path(__file__).parent / "data" / "demo_f4_two_points.json").read_text())
    truth = {k: np.array(v) for k, v in d["_truth"].items()}
    s = fig11.settings_from_json(d["settings"])

    old, names, _ = WorldModelCore.from_json(d, dataclasses.replace(s, pair_hypotheses=False))
    assert old.counts[4]["matched"] == 0 and _pose_errors(old, names, truth)["F_6"][0] > 15.0      # the failure, kept
    core, names, _ = WorldModelCore.from_json(d, s)
    merged = [c["matched"] for c in core.counts]
    err = _pose_errors(core, names, truth)
    print(f"matched per stop {merged}; errors (cm, deg, NEES) {err}")
    assert merged[4] >= 2 and min(merged[1:]) >= 2
    for n in names[1:]:
        cm, deg, nees = err[n]
        assert cm < 3.0 and abs(deg) < 1.0 and nees < 16.27, (n, err[n])   # chi2_3 99.9 %
