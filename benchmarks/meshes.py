"""Benchmark meshes: bumpy grids of any size and a handle layout of 2 or more handles on them."""

import numpy as np


def bumpy_grid(n_vertices, bumps=12):
    """Return ``(V (n, 3), F (m, 3))``: a square grid of about n_vertices with bumps on it.

    The grid spans [0, 100]^2 like the course's bumpy plane; bump height 3, a few edges across.
    """
    side = max(int(round(np.sqrt(n_vertices))), 3)
    u, v = np.meshgrid(np.linspace(0.0, 100.0, side), np.linspace(0.0, 100.0, side))
    height = 3.0 * np.maximum(0.0, np.sin(u * bumps * np.pi / 100.0) * np.sin(v * bumps * np.pi / 100.0)) ** 2
    vertices = np.stack([u.ravel(), v.ravel(), height.ravel()], axis=1)
    index = np.arange(side * side).reshape(side, side)
    a, b = index[:-1, :-1].ravel(), index[:-1, 1:].ravel()
    c, d = index[1:, :-1].ravel(), index[1:, 1:].ravel()
    triangles = np.concatenate([np.stack([a, b, d], axis=1), np.stack([a, d, c], axis=1)])
    return vertices, triangles


def strip_handles(vertices, n_handles):
    """Return ``(n,)`` handle ids: handle 0 a fixed strip at x < 10, the others patches to move.

    With 2 handles, handle 1 is the strip x > 90 (a bend); with more, square patches spread over the
    rest of the plane. About 10 to 30% of the vertices are constrained, as in the course's scenarios.
    """
    x, y = vertices[:, 0], vertices[:, 1]
    ids = np.full(len(vertices), -1, dtype=np.int64)
    ids[x < 10.0] = 0
    if n_handles == 2:
        ids[x > 90.0] = 1
        return ids
    per_row = int(np.ceil(np.sqrt(n_handles - 1)))
    for h in range(1, n_handles):
        row, col = divmod(h - 1, per_row)
        cx = 20.0 + (col + 0.5) * 80.0 / per_row
        cy = (row + 0.5) * 100.0 / per_row
        ids[(np.abs(x - cx) < 6.0) & (np.abs(y - cy) < 6.0)] = h
    return ids


def lift_transforms(n_handles, height=20.0, angle=0.4):
    """Return ``(H, 4, 4)``: handle 0 fixed, the others lifted and tilted about the y axis."""
    transforms = np.repeat(np.eye(4)[None], n_handles, axis=0)
    c, s = np.cos(angle), np.sin(angle)
    for h in range(1, n_handles):
        transforms[h, :3, :3] = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
        transforms[h, 2, 3] = height * h / n_handles
    return transforms
