"""The head's pan and tilt at an image pair's stamp, from the pan/tilt encoder states around it
(pure: numpy only). The stereo node uses it for every pair it processes, and the offboard replay
(mobi_bag.replay_offboard) uses it to choose the recorded states that give the angles a live pair
was processed with."""
from __future__ import annotations

from typing import Optional, Sequence, Tuple

import numpy as np

__all__ = ["KEEP", "head_at"]

#: the states the stereo node keeps (the latest by stamp)
KEEP = 200


def head_at(states: Sequence[Tuple[int, float, float]], t: int, tol_s: float) -> Optional[Tuple[float, float]]:
    """(pan, tilt) at stamp ``t`` [ns] from ``states`` [(stamp ns, pan, tilt)] sorted by stamp:
    linear between the two states around t when they are at most 2 ``tol_s`` apart, else the
    nearest state within ``tol_s``; None when no state is that near."""
    if not states:
        return None
    tol = tol_s * 1e9
    ts = np.array([s[0] for s in states])
    i = int(np.searchsorted(ts, t))
    if 0 < i < len(states) and states[i][0] - states[i - 1][0] <= 2 * tol:
        (t0, p0, q0), (t1, p1, q1) = states[i - 1], states[i]
        a = 0.0 if t1 == t0 else (t - t0) / (t1 - t0)
        return p0 + a * (p1 - p0), q0 + a * (q1 - q0)
    j = int(np.argmin(np.abs(ts - t)))
    return (states[j][1], states[j][2]) if abs(states[j][0] - t) <= tol else None
