"""The details ``S - B`` of the free vertices: encoded in frames of B, decoded on every move on B'.

The free vertices are split into contiguous blocks, each with its own normal operator, and a move
decodes the blocks on separate threads (``parallel``): by the compiled loop of ``kernels`` where
numba is installed, else by the numpy code here (the same result, to the last bit).
"""

from functools import partial

import numpy as np

from . import frames, kernels
from .normals import VertexNormals
from .parallel import piece_bounds, run_together


class DetailBlock:
    """The details of one block of free vertices: their neighbours, coefficients and normal operator.

    vertices: ``(k,)`` int, the block's vertices (rows of the mesh); rows: the slice of them among all
    free vertices;
    smooth_t: B by axis, ``(3, n)`` float64; rest_t: S by axis, ``(3, n)``; edge_i, edge_j: the mesh's
    directed edges; lost_below: see ``frames.tangent_frames``; column_of: ``(n,)`` int, the column of
    each vertex in the ``(3, n)`` work arrays of a move, whose free columns are the free vertices in
    order (so the block's own are the columns ``rows``).
    """

    def __init__(self, triangles, vertices, rows, smooth_t, rest_t, edge_i, edge_j, lost_below, column_of):
        n_vertices = smooth_t.shape[1]
        self.rows, self.lost_below, self.vertices = rows, lost_below, vertices
        normals_b = VertexNormals(triangles, vertices, n_vertices)
        n = normals_b(smooth_t)
        neighbours = frames.longest_projected_neighbour(smooth_t, n, edge_i, edge_j, vertices)
        origins = smooth_t[:, vertices]
        x, y = frames.tangent_frames(origins, smooth_t[:, neighbours], n, lost_below)
        self.coefficients = frames.encode(rest_t[:, vertices] - origins, x, y, n)
        self.neighbours = column_of[neighbours]
        self.normals = normals_b.relabelled(column_of)
        self._kernel_inputs = None  # built on the first compiled decode

    def decode_into(self, out, smooth_work):
        """Write B' plus the details of the block into its vertices' rows of ``out``, ``(n, 3)``.

        smooth_work: B' in the columns of a move, ``(3, n)`` float64; out: any float type (the result
        is rounded to it as it is written).
        """
        decode = kernels.decoder()
        if decode is not None:
            decode(smooth_work, *self._inputs_of_kernel(), out)
            return
        origins = smooth_work[:, self.rows]  # the free columns come first, in order
        n = self.normals(smooth_work)
        x, y = frames.tangent_frames(origins, np.take(smooth_work, self.neighbours, axis=1), n, self.lost_below)
        positions = frames.decode(self.coefficients, x, y, n)
        positions += origins
        out[self.vertices] = positions.T

    def _inputs_of_kernel(self):
        """Return the arguments of ``kernels.decoder()`` after the positions, up to the output.

        Indices go as int32: the kernel is bound by memory traffic, and they halve the indices' share.
        """
        if self._kernel_inputs is None:
            *normal_inputs, face_normals = self.normals.compiled_inputs()
            index = normal_inputs[0].dtype
            frame = (self.rows.start, self.neighbours.astype(index), self.coefficients, self.lost_below)
            self._kernel_inputs = (*normal_inputs, *frame, face_normals, self.vertices.astype(index))
        return self._kernel_inputs


class Details:
    """The details of every free vertex, in blocks decoded in parallel.

    triangles: ``(m, 3)`` int; free: ``(n_f,)`` int, sorted; smooth_t, rest_t: B and S by axis,
    ``(3, n)`` float64; edge_i, edge_j, lost_below, column_of: as for ``DetailBlock``.
    """

    def __init__(self, triangles, free, smooth_t, rest_t, edge_i, edge_j, lost_below, column_of):
        bounds = piece_bounds(len(free))
        self.blocks = [
            DetailBlock(triangles, free[a:b], slice(a, b), smooth_t, rest_t, edge_i, edge_j, lost_below, column_of)
            for a, b in zip(bounds[:-1], bounds[1:], strict=True)
        ]

    def decode_into(self, out, smooth_work):
        """Write S' of the free vertices into their rows of ``out``, ``(n, 3)`` (see ``DetailBlock``)."""
        run_together([partial(block.decode_into, out, smooth_work) for block in self.blocks])
