"""The run's end-of-mission numbers, computed one way for `mobi demo` (live) and `mobi report` (from
the bag). Pure module (numpy, mobi_common.se2; the world and plan loaders imported when asked).

* :func:`pose_of` — (x, y, yaw) of a nav_msgs/Odometry or geometry_msgs/PoseWithCovariance(Stamped);
* :func:`at_rest` — have the last poses of a series stopped changing (the end of a run is taken at rest,
  so the live numbers and the bag's last messages agree);
* :func:`in_start_frame` — a world-frame pose in the frame of the robot's start (= map = odom at the
  start, as the world model's F_0);
* :func:`final_errors` — truth, odometry alone and the filtered pose at the end, each pose error to
  the truth [cm, deg] (what the demo prints as ``error to truth``);
* :func:`map_counts` — frames, merges, points, points seen from more than one stop, walls, halls,
  doors of a ``mobi_interfaces/WorldModel``;
* :func:`goal_pose_error` — the final true pose against the room's goal pose from the world file
  (truth: offline reporting only, never read by a robot node).
"""
from __future__ import annotations

import math

import numpy as np

from mobi_common import se2

__all__ = ["pose_of", "at_rest", "in_start_frame", "pose_error", "final_errors", "map_counts", "true_goal_pose",
           "goal_pose_error", "format_error"]


def pose_of(msg) -> np.ndarray:
    """(x, y, yaw) [m, m, rad] of an Odometry, PoseWithCovarianceStamped or PoseWithCovariance."""
    p = msg
    for attr in ("pose", "pose"):
        if hasattr(p, attr) and not hasattr(p, "position"):
            p = getattr(p, attr)
    yaw = 2.0 * math.atan2(p.orientation.z, p.orientation.w)
    return np.array([p.position.x, p.position.y, math.atan2(math.sin(yaw), math.cos(yaw))])


#: the last REST_COUNT poses within REST_TOL [m, rad] of each other: the robot is at rest (the base's
#: odometry stops exactly; the simulator's truth settles to ~1e-6 after the last turn)
REST_COUNT, REST_TOL = 25, 1e-5


def at_rest(poses, count: int = REST_COUNT, tol: float = REST_TOL) -> bool:
    """True when there are ``count`` poses or more and the last ``count`` span at most ``tol``
    in x, y and heading."""
    p = np.asarray(poses, float).reshape(-1, 3)
    if len(p) < count:
        return False
    q = p[-count:]
    span = np.ptp(q[:, :2], axis=0).max()
    dth = np.abs(np.arctan2(np.sin(q[:, 2] - q[-1, 2]), np.cos(q[:, 2] - q[-1, 2]))).max()
    return bool(span <= tol and dth <= tol)


def in_start_frame(start_world: np.ndarray, pose_world: np.ndarray) -> np.ndarray:
    """``pose_world`` expressed in the frame of ``start_world`` (both in the world's frame)."""
    return se2.compose(se2.inverse(start_world), pose_world)


def pose_error(est: np.ndarray, truth: np.ndarray) -> dict:
    """Position error [cm] and heading error [deg] of ``est`` to ``truth`` (est - truth)."""
    d = se2.difference(est, truth)
    return {"pos_cm": 100.0 * math.hypot(d[0], d[1]), "heading_deg": math.degrees(d[2])}


def frame_error(est, cov, truth) -> dict:
    """A frame's pose ``est`` ± ``cov`` (3, 3) against ``truth`` (both in map): position [cm], heading
    [deg] and the NEES (est ⊖ truth)ᵀ cov⁻¹ (est ⊖ truth), None when cov is not positive definite (F_0)."""
    d = se2.difference(np.asarray(est, float), np.asarray(truth, float))
    C = 0.5 * (np.asarray(cov, float) + np.asarray(cov, float).T)
    nees = None
    if np.all(np.isfinite(C)) and np.linalg.eigvalsh(C).min() > 0:
        nees = float(d @ np.linalg.solve(C, d))
    return {"position_cm": float(100 * math.hypot(d[0], d[1])), "heading_deg": float(math.degrees(d[2])),
            "nees": nees}


def nees_band(dof: int, n: int, p: float = 0.95):
    """The two-sided ``p`` band of the mean of ``n`` NEES values of ``dof`` degrees of freedom."""
    from scipy.stats import chi2
    a = (1.0 - p) / 2.0
    return chi2.ppf(a, dof * n) / n, chi2.ppf(1.0 - a, dof * n) / n


def format_error(e: dict) -> str:
    """The demo's text of a :func:`pose_error`."""
    return f"{e['pos_cm']:5.1f} cm, {e['heading_deg']:5.2f} deg"


def _pose_dict(p: np.ndarray) -> dict:
    return {"x": float(p[0]), "y": float(p[1]), "theta_deg": math.degrees(float(p[2]))}


def final_errors(truth0_world: np.ndarray, truth_end_world: np.ndarray, odom_end: np.ndarray,
                 filtered_end: np.ndarray | None) -> dict:
    """The end of a run: truth in map (the start frame), odometry alone (odom starts where map does)
    and the filtered pose (None: no map yet), each with its error to the truth."""
    true_now = in_start_frame(np.asarray(truth0_world, float), np.asarray(truth_end_world, float))
    out = {"truth": _pose_dict(true_now),
           "odometry": {**_pose_dict(odom_end), "error": pose_error(odom_end, true_now)},
           "filtered": None}
    if filtered_end is not None:
        out["filtered"] = {**_pose_dict(filtered_end), "error": pose_error(filtered_end, true_now)}
    return out


def map_counts(wm) -> dict:
    """Counts of a WorldModel message: what the demo prints as 'stops sensed and merged'."""
    kinds = [o.kind for o in wm.objects]
    return {"frames": len(wm.frames), "merges": max(0, len(wm.frames) - 1), "points": len(wm.points),
            "merged_points": sum(p.observations > 1 for p in wm.points),
            "walls": sum(k == 2 for k in kinds), "halls": sum(k == 5 for k in kinds),
            "doors": sum(k == 3 for k in kinds)}       # WorldObject.KIND_WALL, KIND_HALL, KIND_DOOR


def true_goal_pose(world, door_id: str, depth: float) -> np.ndarray:
    """The room's goal pose in the world's frame: ``depth`` in through the door's centre on its
    axis, facing in (the side of the door that is inside its room)."""
    from mobi_sim.world import point_in_polygon

    d = next(d for d in world.doors if d["id"] == door_id)
    c = np.asarray(d["center"], float)
    n = np.asarray(d["normal"], float)
    room = world.rooms.get(d["leads_to"])
    if room is not None and not point_in_polygon(c + 0.5 * n, np.asarray(room)):
        n = -n
    p = c + depth * n
    return np.array([p[0], p[1], math.atan2(n[1], n[0])])


def goal_pose_error(world_path, plan_path, goal: str, truth0_world: np.ndarray, true_now_map: np.ndarray,
                    hint: str = "") -> dict | None:
    """The final true pose (in map) to the goal room's goal pose ``goal_depth`` in through its door
    (the door named in ``hint``, e.g. the mission's result message, else the room's first). None
    when the plan has no such room. Raises what the world and plan loaders raise."""
    from mobi_planner.plan import load_plan
    from mobi_sim.world import load_world

    world = load_world(world_path)
    plan = load_plan(plan_path)
    room = plan.rooms.get(goal)
    if room is None or not room.doors:
        return None
    door = next((d for d in room.doors if d in hint), room.doors[0])
    g_map = in_start_frame(np.asarray(truth0_world, float), true_goal_pose(world, door, room.goal_depth))
    e = pose_error(np.asarray(true_now_map, float), g_map)
    return {"goal": goal, "door": door, "depth": float(room.goal_depth), **e,
            "goal_pose": _pose_dict(g_map)}
