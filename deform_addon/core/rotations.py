"""Rotations as unit quaternions (w, x, y, z): fitting, blending, composing, and their matrices."""

import numpy as np


def blended_rotations(transforms, weights):
    """Return ``(4, k)`` unit quaternions: the handles' rotations blended with ``(H, k)`` weights.

    transforms: ``(H, 4, 4)``; the rotation of each is the orthogonal factor of its 3x3 part (a scale
    or shear is left out). Each quaternion is taken on the hemisphere of the first handle's, so two
    handles half a turn apart blend through the quarter turn.
    """
    quaternions = np.empty((len(transforms), 4))
    for h, T in enumerate(transforms):
        u, _, vt = np.linalg.svd(T[:3, :3])
        rotation = u @ vt
        if np.linalg.det(rotation) < 0:
            rotation = u @ np.diag([1.0, 1.0, -1.0]) @ vt
        quaternions[h] = quaternion(rotation)
    return blend_quaternions(quaternions.T, weights)


def blend_quaternions(quaternions, weights):
    """Return ``(4, k)`` unit quaternions: ``(4, H)`` unit quaternions blended with ``(H, k)`` weights,
    each taken on the hemisphere of the first (the identity where a blend cancels out)."""
    quaternions = np.array(quaternions, dtype=np.float64).T  # (H, 4)
    quaternions[quaternions @ quaternions[0] < 0] *= -1
    blended = quaternions.T @ weights
    length = np.sqrt((blended * blended).sum(axis=0))
    blended[:, length < 1e-12] = np.array([1.0, 0.0, 0.0, 0.0])[:, None]
    length[length < 1e-12] = 1.0
    return blended / length


def twist_about(quaternions, axes):
    """Return ``(4, H)``: the twist of each of ``(4, H)`` unit quaternions about its ``(3, H)`` unit
    axis, the turn about the axis in the swing-twist split ``q = swing twist`` (the swing turns the
    axis itself). A zero axis keeps the whole rotation; half a turn about an axis across the given
    one has no twist (the identity).
    """
    quaternions = np.asarray(quaternions, dtype=np.float64)
    axes = np.asarray(axes, dtype=np.float64)
    along = (quaternions[1:] * axes).sum(axis=0)
    twist = np.vstack([quaternions[0], along * axes])
    length = np.sqrt(quaternions[0] ** 2 + along**2)
    none = length < 1e-12
    twist[:, none] = np.array([1.0, 0.0, 0.0, 0.0])[:, None]
    length[none] = 1.0
    twist /= length
    whole = (axes * axes).sum(axis=0) == 0
    twist[:, whole] = quaternions[:, whole]
    return twist


def fit_quaternions(covariance, start, steps):
    """Return the ``(4, n)`` unit quaternions of the rotations best fitting ``(3, 3, n)`` covariances.

    ``C[a, b] = sum e_a d_b`` over rest edges e and deformed ones d (see ``horn_matrix``); start: the
    ``(4, n)`` quaternions to start the power iterations from (the identity where None); steps: how
    many. The shift by ``sqrt(3) |C|`` makes the dominant eigenvalue the largest in magnitude.
    """
    n = covariance.shape[2]
    horn = horn_matrix(covariance)
    if start is None:
        q = np.zeros((4, n))
        q[0] = 1.0
    else:
        q = np.array(start, dtype=np.float64)
    shift = np.sqrt(np.einsum("abn,abn->n", covariance, covariance)) * np.sqrt(3.0)  # faster than a sum
    for _ in range(steps):
        q = np.einsum("abn,bn->an", horn, q) + shift * q
        q /= np.sqrt((q * q).sum(axis=0))
    return q


def quaternion(rotation):
    """Return the unit quaternion (w, x, y, z) of a 3x3 rotation matrix (Horn's matrix of it)."""
    eigenvalues, vectors = np.linalg.eigh(horn_matrix(rotation.T[:, :, None])[:, :, 0])
    return vectors[:, np.argmax(eigenvalues)]


def horn_matrix(c):
    """Return Horn's ``(4, 4, n)`` symmetric matrices of ``(3, 3, n)`` covariances ``C[a, b] = sum e_a d_b``.

    Its dominant eigenvector is the unit quaternion of the rotation R maximising ``sum d . R e``.
    """
    sxx, sxy, sxz = c[0, 0], c[0, 1], c[0, 2]
    syx, syy, syz = c[1, 0], c[1, 1], c[1, 2]
    szx, szy, szz = c[2, 0], c[2, 1], c[2, 2]
    horn = np.empty((4, 4, *sxx.shape))
    horn[0, 0] = sxx + syy + szz
    horn[1, 1] = sxx - syy - szz
    horn[2, 2] = -sxx + syy - szz
    horn[3, 3] = -sxx - syy + szz
    for a, b, u, v, combine in (
        (0, 1, syz, szy, np.subtract),
        (0, 2, szx, sxz, np.subtract),
        (0, 3, sxy, syx, np.subtract),
        (1, 2, sxy, syx, np.add),
        (1, 3, szx, sxz, np.add),
        (2, 3, syz, szy, np.add),
    ):  # each entry off the diagonal once, then mirrored
        combine(u, v, out=horn[a, b])
        horn[b, a] = horn[a, b]
    return horn


def quaternion_product(a, b):
    """Return the ``(4, n)`` products ``a b`` of ``(4, n)`` quaternions (w, x, y, z): b, then a."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def rotation_matrices(q):
    """Return the ``(3, 3, n)`` rotation matrices of ``(4, n)`` unit quaternions (w, x, y, z)."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
