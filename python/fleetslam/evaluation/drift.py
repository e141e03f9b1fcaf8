"""Short-interval drift: how far an estimate's pose change over a short interval is
from a reference's (the paper's Fig. 9 compares odometry and lodometry against the
SLAM result this way)."""

from __future__ import annotations

import numpy as np

from ..geometry import relative_poses


def interval_errors(stamps_secs: np.ndarray, reference: np.ndarray, estimate: np.ndarray, interval_secs: float = 2.0) -> np.ndarray:
    """``(K, 3)`` errors ``Δref⁻¹ ⊕ Δest`` (x, y in metres, theta in radians) of the
    pose change from each scan to the first scan at least `interval_secs` later.

    All three arrays are per scan and in the same order; stamps need not be sorted
    (Intel's are not), they are sorted here."""
    order = np.argsort(stamps_secs, kind="stable")
    t = np.asarray(stamps_secs, dtype=np.float64)[order]
    ref = np.asarray(reference, dtype=np.float64)[order]
    est = np.asarray(estimate, dtype=np.float64)[order]
    later = np.searchsorted(t, t + interval_secs)
    ok = later < len(t)
    i, j = np.nonzero(ok)[0], later[ok]
    d_ref = relative_poses(ref[i], ref[j])
    d_est = relative_poses(est[i], est[j])
    return relative_poses(d_ref, d_est)
