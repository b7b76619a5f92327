"""The estimation problem of a stop-and-sense run, as plain data (and its JSON, docs/worldmodel.md).

Frames 0..n-1 (F_0 = map); ``links[i-1]`` = odometry T_{i-1,i} (3,) with ``link_covs[i-1]`` (3, 3).
Views: one stereo pair at one head pan, in one frame; its observations' noise is jointly Gaussian
with covariance ``View.cov`` (2m, 2m) over the stacked (x, y) of its m observations (base_link of
that frame): the per-edge 2x2 blocks of the stereo plus the cross terms of the view's common head
pan / tilt error. Observation ``k``: frame, view, mean (2,), cov (2, 2), the track (the point it was
decided to be; same track = correspondence), edge characteristics, and the truth id (scoring only).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Dict, List, Optional

import numpy as np

__all__ = ["Observation", "View", "Problem", "FORMAT"]

FORMAT = "mobi_worldmodel_problem/1"


@dataclass
class Observation:
    frame: int
    view: int
    mean: np.ndarray
    cov: np.ndarray
    track: int = -1
    polarity: int = 0
    grey_left: float = 0.0
    grey_right: float = 0.0
    contrast: float = 0.0
    status: str = ""             # correspondence decision: matched | new | rejected
    truth: Optional[str] = None  # scoring only


@dataclass
class View:
    frame: int
    pan: float
    obs: List[int]
    cov: np.ndarray              # (2m, 2m)


@dataclass
class Problem:
    n_frames: int
    links: np.ndarray            # (n-1, 3)
    link_covs: np.ndarray        # (n-1, 3, 3)
    observations: List[Observation] = field(default_factory=list)
    views: List[View] = field(default_factory=list)

    def tracks(self) -> Dict[int, List[int]]:
        """track -> observation indices (in order)."""
        out: Dict[int, List[int]] = {}
        for k, o in enumerate(self.observations):
            out.setdefault(o.track, []).append(k)
        return out

    def views_of(self, frame: int) -> List[int]:
        return [v for v, vw in enumerate(self.views) if vw.frame == frame]

    def to_json(self) -> dict:
        return {
            "format": FORMAT,
            "frames": [f"F_{i}" for i in range(self.n_frames)],
            "odometry": [{"parent": i, "child": i + 1, "mean": self.links[i].tolist(),
                          "cov": self.link_covs[i].tolist()} for i in range(self.n_frames - 1)],
            "views": [{"id": v, "frame": vw.frame, "pan": vw.pan, "observations": list(vw.obs),
                       "cov": np.asarray(vw.cov).tolist()} for v, vw in enumerate(self.views)],
            "observations": [{"id": k, "frame": o.frame, "view": o.view, "mean": np.asarray(o.mean).tolist(),
                              "cov": np.asarray(o.cov).tolist(), "track": o.track, "status": o.status,
                              "polarity": int(o.polarity), "grey_left": o.grey_left, "grey_right": o.grey_right,
                              "contrast": o.contrast} for k, o in enumerate(self.observations)],
            "correspondences": [{"track": t, "observations": ks} for t, ks in sorted(self.tracks().items())],
        }

    @classmethod
    def from_json(cls, d: dict) -> "Problem":
        if d.get("format") != FORMAT:
            raise ValueError(f"not a {FORMAT} document (format {d.get('format')!r})")
        n = len(d["frames"])
        links = np.array([o["mean"] for o in d["odometry"]], dtype=float).reshape(-1, 3)
        covs = np.array([o["cov"] for o in d["odometry"]], dtype=float).reshape(-1, 3, 3)
        obs = [Observation(frame=o["frame"], view=o["view"], mean=np.array(o["mean"], float),
                           cov=np.array(o["cov"], float), track=o["track"], polarity=o["polarity"],
                           grey_left=o["grey_left"], grey_right=o["grey_right"], contrast=o["contrast"],
                           status=o.get("status", "")) for o in d["observations"]]
        for t in d.get("truth", {}).get("observations", []):
            obs[t["id"]].truth = t["truth"]
        views = [View(frame=v["frame"], pan=v["pan"], obs=list(v["observations"]),
                      cov=np.array(v["cov"], float).reshape(2 * len(v["observations"]), 2 * len(v["observations"])))
                 for v in d["views"]]
        return cls(n, links, covs, obs, views)

    @classmethod
    def load(cls, path) -> "Problem":
        with open(path) as f:
            return cls.from_json(json.load(f))
