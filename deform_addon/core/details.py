"""The details ``S - B`` of the free vertices: encoded in frames of B, decoded on every move on B'.

The free vertices are split into contiguous blocks, each with its own normal operator, and a move
decodes the blocks on separate threads: numpy and scipy release the interpreter lock in their array
loops, so on a 2-core machine two blocks take about 60% of the time of one.
"""

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from . import frames
from .normals import VertexNormals

#: Below this many free vertices a move decodes in one block (threads would cost more than they save).
VERTICES_PER_THREAD = 15_000

_pool = []


def _threads():
    """Return the process-wide pool of decode threads, started on first use."""
    if not _pool:
        helpers = max(1, (os.cpu_count() or 1) - 1)  # the calling thread decodes a block itself
        _pool.append(ThreadPoolExecutor(max_workers=helpers, thread_name_prefix="detail_deform"))
    return _pool[0]


class DetailBlock:
    """The details of one block of free vertices: their neighbours, coefficients and normal operator.

    vertices: ``(k,)`` int, the block's vertices; rows: the slice of them among all free vertices;
    smooth_t: B by axis, ``(3, n)`` float64; rest_t: S by axis, ``(3, n)``; edge_i, edge_j: the mesh's
    directed edges; lost_below: see ``frames.tangent_frames``; column_of: ``(n,)`` int, the column of
    each vertex in the ``(3, n)`` work arrays of a move, whose free columns are the free vertices in
    order (so the block's own are the columns ``rows``).
    """

    def __init__(self, triangles, vertices, rows, smooth_t, rest_t, edge_i, edge_j, lost_below, column_of):
        n_vertices = smooth_t.shape[1]
        self.rows, self.lost_below = rows, lost_below
        normals_b = VertexNormals(triangles, vertices, n_vertices)
        n = normals_b(smooth_t)
        neighbours = frames.longest_projected_neighbour(smooth_t, n, edge_i, edge_j, vertices)
        origins = smooth_t[:, vertices]
        x, y = frames.tangent_frames(origins, smooth_t[:, neighbours], n, lost_below)
        self.coefficients = frames.encode(rest_t[:, vertices] - origins, x, y, n)
        self.neighbours = column_of[neighbours]
        self.normals = normals_b.relabelled(column_of)

    def decode_into(self, result_work, smooth_work, smooth_free):
        """Write B' plus the details of the block into its columns ``rows`` of ``result_work``.

        smooth_work: B' in the columns of a move, ``(3, n)``; smooth_free: its free columns, ``(3, n_f)``.
        """
        origins = smooth_free[:, self.rows]
        n = self.normals(smooth_work)
        x, y = frames.tangent_frames(origins, np.take(smooth_work, self.neighbours, axis=1), n, self.lost_below)
        positions = frames.decode(self.coefficients, x, y, n)
        np.add(positions, origins, out=result_work[:, self.rows])


class Details:
    """The details of every free vertex, in blocks decoded in parallel.

    triangles: ``(m, 3)`` int; free: ``(n_f,)`` int, sorted; smooth_t, rest_t: B and S by axis,
    ``(3, n)`` float64; edge_i, edge_j, lost_below, column_of: as for ``DetailBlock``.
    """

    def __init__(self, triangles, free, smooth_t, rest_t, edge_i, edge_j, lost_below, column_of):
        n_blocks = max(1, min(os.cpu_count() or 1, len(free) // VERTICES_PER_THREAD))
        bounds = np.linspace(0, len(free), n_blocks + 1).astype(int)
        self.blocks = [
            DetailBlock(triangles, free[a:b], slice(a, b), smooth_t, rest_t, edge_i, edge_j, lost_below, column_of)
            for a, b in zip(bounds[:-1], bounds[1:], strict=True)
        ]

    def decode_into(self, result_work, smooth_work, smooth_free):
        """Write S' of the free vertices into their columns of ``result_work`` (see ``DetailBlock``)."""
        if len(self.blocks) == 1:
            self.blocks[0].decode_into(result_work, smooth_work, smooth_free)
            return
        first, *others = self.blocks
        work = [_threads().submit(block.decode_into, result_work, smooth_work, smooth_free) for block in others]
        first.decode_into(result_work, smooth_work, smooth_free)  # the calling thread takes a block too
        for job in work:
            job.result()
