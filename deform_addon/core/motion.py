"""The rigid motion that best maps one set of points onto another (the fit of a region).

A handle added on a posed mesh takes the motion that carries its region's rest onto where the region
shows, so the next update neither snaps the region back to rest nor leaves the Empty away from it.
"""

import numpy as np


def fit_rigid_motion(source, target):
    """Return the ``(4, 4)`` rotation and translation that best map ``(k, 3)`` source onto target points.

    Least squares (Kabsch): the rotation of the SVD of the points' cross-covariance about their means,
    never a reflection (a mirrored target gets the nearest rotation), then the translation of the means.
    """
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    source_mean, target_mean = source.mean(axis=0), target.mean(axis=0)
    u, _s, vt = np.linalg.svd((source - source_mean).T @ (target - target_mean))
    flip = np.diag([1.0, 1.0, np.sign(np.linalg.det(vt.T @ u.T)) or 1.0])
    motion = np.eye(4)
    motion[:3, :3] = vt.T @ flip @ u.T
    motion[:3, 3] = target_mean - motion[:3, :3] @ source_mean
    return motion
