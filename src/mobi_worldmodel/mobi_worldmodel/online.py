"""The world model online, stop after stop (pure: numpy, no rclpy): the loop the ``worldmodel``
node runs at each stop-and-sense and :func:`mobi_worldmodel.fig11.build_problem` runs offline.

Per stop: correspondence (two passes, :func:`mobi_worldmodel.fig11.coarse_motion`) against the
pairwise filter's prediction of the previous stop's points and against the earlier views of the same
stop -- then, for the edges left without a candidate, against the older points the filter carries
into this frame (reacquisition) -- then the pairwise IEKF step. The map file (``MAP_FORMAT``) replays the stops.
"""
from __future__ import annotations

from typing import Dict, List, Optional, Tuple

import numpy as np

from .correspond import Edge, correspond_tiers
from .fig11 import Fig11Settings, coarse_motion, prediction_tiers, settings_json
from .merge import PairwiseFilter, view_blocks
from .problem import Observation, Problem, View

__all__ = ["WorldModelCore", "MAP_FORMAT"]

MAP_FORMAT = "mobi_worldmodel_map/1"


class WorldModelCore:
    """The stop sequence online: per stop, correspondence (two passes, fig11.coarse_motion) against
    the pairwise filter's prediction of the previous stop's points and against the earlier views
    of the same stop, then the pairwise IEKF step. :func:`mobi_worldmodel.fig11.build_problem` is this
    loop over a recorded run."""

    def __init__(self, settings: Fig11Settings = Fig11Settings()):
        self.s = settings
        self.prob = Problem(0, np.zeros((0, 3)), np.zeros((0, 3, 3)))
        self.filt = PairwiseFilter(settings.merge)
        self.next_track = 0
        self.counts: List[dict] = []
        self.stops: List[dict] = []          # raw input of every stop (save/load replays it)

    @property
    def n_frames(self) -> int:
        return self.prob.n_frames

    def add_stop(self, T, C, views: List[dict]) -> dict:
        """Add frame i: odometry T_{i-1,i} (3,) ± C (3, 3) (None at the first stop) and its views
        (dicts as :func:`view_from_edges` returns). Returns {frame, prior, posterior, points_new,
        points_merged, counts}."""
        s, prob, filt = self.s, self.prob, self.filt
        i = prob.n_frames
        if i > 0:
            T = np.asarray(T, float).reshape(3)
            C = np.asarray(C, float).reshape(3, 3)
            prob.links = np.vstack([prob.links, T[None]])
            prob.link_covs = np.concatenate([prob.link_covs, C[None]])
        prob.n_frames = i + 1
        self.stops.append({"T": None if i == 0 else T, "C": None if i == 0 else C, "views": views})
        last_obs: Dict[int, Observation] = {}
        for o in prob.observations:
            last_obs[o.track] = o
        pred = []
        if i > 0:
            pred = filt.predict(T, C)
            if s.coarse_gate_scale > 1:
                T_c, C_c = coarse_motion(filt, pred, last_obs, views, T, C, s)
                pred = filt.predict(T_c, C_c)
        here: Dict[int, Observation] = {}
        stop_tracks, stop_z = [], []
        cnt = dict(matched=0, new=0, rejected=0, views=len(views), edges=0)
        for vw in views:
            m = len(vw["xy"])
            cnt["edges"] += m
            tiers = prediction_tiers(filt, pred, last_obs, exclude=here)
            tiers[0] += [Edge(o.mean, o.cov, o.polarity, o.grey_left, o.grey_right, o.contrast, key)
                         for key, o in here.items()]
            obs_e = [Edge(vw["xy"][a], vw["cov"][a], int(vw["polarity"][a]), float(vw["grey_left"][a]),
                          float(vw["grey_right"][a]), float(vw["contrast"][a])) for a in range(m)]
            cr = correspond_tiers(tiers, obs_e, s.correspond)
            ids = []
            for a in range(m):
                if cr.assign[a] is None:
                    t = self.next_track
                    self.next_track += 1
                else:
                    t = cr.assign[a]
                o = Observation(frame=i, view=len(prob.views), mean=np.array(vw["xy"][a]), cov=np.array(vw["cov"][a]),
                                track=t, polarity=int(vw["polarity"][a]), grey_left=float(vw["grey_left"][a]),
                                grey_right=float(vw["grey_right"][a]), contrast=float(vw["contrast"][a]),
                                status=cr.status[a], truth=vw.get("truth", [None] * m)[a])
                prob.observations.append(o)
                ids.append(len(prob.observations) - 1)
                here.setdefault(t, o)
                stop_tracks.append(t)
                stop_z.append(o.mean)
                cnt[cr.status[a]] += 1
            prob.views.append(View(frame=i, pan=vw["pan"], obs=ids, cov=vw["R"]))
        ks = [k for v in prob.views_of(i) for k in prob.views[v].obs]
        z = np.concatenate(stop_z) if stop_z else np.zeros(0)
        info = filt.step(None if i == 0 else T, None if i == 0 else C, stop_tracks, z, view_blocks(prob, ks))
        cnt["iterations"] = info["iterations"]
        self.counts.append(cnt)
        if i == 0:
            prior = post = (np.zeros(3), np.zeros((3, 3)))
        else:
            prior, post = info["prior"], info["posterior"]
        return {"frame": i, "prior": prior, "posterior": post, "points_new": len(info["new"]),
                "points_merged": len(info["matched"]), "counts": cnt}

    def estimate(self):
        """The pairwise estimate: poses (n, 3) and covariances in map, points {track: (xy, cov)} in map."""
        return self.filt.estimate()

    def point_stats(self) -> Dict[int, Tuple[int, int, Observation]]:
        """track -> (observations, frames seen, latest observation)."""
        out = {}
        for t, ks in self.prob.tracks().items():
            out[t] = (len(ks), len({self.prob.observations[k].frame for k in ks}), self.prob.observations[ks[-1]])
        return out

    # ---- files
    def to_json(self, names: List[str], odom_poses: List[Optional[list]]) -> dict:
        def view_json(v):
            d = {k: (np.asarray(v[k]).tolist() if k != "pan" else v[k])
                 for k in ("pan", "xy", "cov", "R", "polarity", "grey_left", "grey_right", "contrast")}
            d["tilt"] = float(v.get("tilt", 0.0))     # the experiment's views have no measured tilt
            return d
        stops = [{"name": names[i], "odometry": None if st["T"] is None else
                  {"mean": np.asarray(st["T"]).tolist(), "cov": np.asarray(st["C"]).tolist()},
                  "odom_pose": odom_poses[i], "views": [view_json(v) for v in st["views"]]}
                 for i, st in enumerate(self.stops)]
        return {"format": MAP_FORMAT, "frames": list(names), "stops": stops, "problem": self.prob.to_json(),
                "settings": settings_json(self.s)}

    @classmethod
    def from_json(cls, d: dict, settings: Fig11Settings = Fig11Settings()):
        """(core, names, odom poses) replayed from :meth:`to_json`'s data. Raises ValueError."""
        if not isinstance(d, dict) or d.get("format") != MAP_FORMAT:
            raise ValueError(f"not a {MAP_FORMAT} file")
        core = cls(settings)
        names, odo = [], []
        def finite(where: str, a):
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{where}: a value is NaN or infinite")
            return a
        try:
            for k, st in enumerate(d["stops"]):
                views = []
                name = st["name"]
                if not isinstance(name, str) or not name or name in names:
                    raise ValueError(f"stops[{k}].name: {name!r} is not a new frame name")
                for j, v in enumerate(st["views"]):
                    for key in ("pan", "tilt", "xy", "cov", "R", "grey_left", "grey_right", "contrast"):
                        if key in v:
                            finite(f"stops[{k}].views[{j}].{key}", np.asarray(v[key], float))
                    m = len(v["xy"])
                    views.append(dict(pan=float(v["pan"]), tilt=float(v.get("tilt", 0.0)),
                                      xy=np.asarray(v["xy"], float).reshape(m, 2),
                                      cov=np.asarray(v["cov"], float).reshape(m, 2, 2),
                                      R=np.asarray(v["R"], float).reshape(2 * m, 2 * m),
                                      polarity=np.asarray(v["polarity"], int).reshape(m),
                                      grey_left=np.asarray(v["grey_left"], float).reshape(m),
                                      grey_right=np.asarray(v["grey_right"], float).reshape(m),
                                      contrast=np.asarray(v["contrast"], float).reshape(m), truth=[None] * m))
                od = st["odometry"]
                T, C = (None, None) if od is None else (finite(f"stops[{k}].odometry.mean", np.asarray(od["mean"], float)),
                                                        finite(f"stops[{k}].odometry.cov", np.asarray(od["cov"], float)))
                if (T is None) != (core.n_frames == 0):
                    raise ValueError("only the first stop has no odometry")
                core.add_stop(T, C, views)
                names.append(str(st["name"]))
                odo.append(st.get("odom_pose"))
        except (KeyError, TypeError, IndexError) as e:
            raise ValueError(f"malformed map file: {type(e).__name__}: {e}") from None
        except ValueError as e:
            text = str(e)
            raise ValueError(text if text.startswith("stops[") else f"stops[{len(names)}]: {text}") from None
        est = core.estimate() if core.n_frames else None
        if est is not None and not (all(np.all(np.isfinite(p)) for p in est.poses)
                                    and all(np.all(np.isfinite(p)) and np.all(np.isfinite(C)) for p, C in est.points.values())):
            raise ValueError("the replayed map is not finite (a covariance that is not positive definite?)")
        return core, names, odo
