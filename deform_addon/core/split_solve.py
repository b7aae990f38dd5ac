"""A Cholesky factor's two triangular solves split over subtrees of its elimination tree, on two cores.

CHOLMOD's supernodal solve of the rigid steps' three columns runs on one core, and it is most of a
large mesh's Rigid move (37 of 70 ms at 160k vertices). The columns of L that descend from a column
form its subtree in the elimination tree, and two disjoint subtrees neither read nor write each
other's rows in ``L y = b``: they only add into the rows of their common ancestors. So the tree is
cut near its root into subtrees of about equal work (the columns above them, "the top", are a few
percent of L), the subtrees are dealt to two threads, and what each adds into the top goes into a
buffer of its own. The top is then solved on one thread, and ``L^T x = y`` goes the other way: the
top first, then the subtrees side by side, each reading the top's rows.

The factor is CHOLMOD's own, taken over by column (``nogil_solve.take_lower_factor``); the loops
are compiled (``kernels.split_solves``) and release the interpreter lock. Every row gets the same
sums in the same order on one thread or two, so a move inside ``parallel.on_one_core`` (a live
path's worker) gives the same result to the last bit.
"""

import heapq
from functools import partial

import numpy as np
import scipy.sparse as sp

from . import kernels, nogil_solve
from .parallel import in_pieces, piece_bounds, run_together

#: A split is kept where neither thread's subtrees hold more than this share of the subtrees' work.
BALANCE = 0.55

#: The tree is cut no further where the top would hold more than this share of L's entries.
MOST_TOP = 0.2


class SplitFactor:
    """The solves of a ``solver.SparseCholesky`` of cvxopt's, split over two threads (see the module).

    Made by ``split_factor``, which takes the factor's values over (the ``SparseCholesky`` cannot
    solve afterwards). ``size``: n; ``solve`` as ``SparseCholesky.solve`` for dense right sides.
    """

    backend = "split"

    def __init__(self, lower, compiled, plan):
        self._lower, self._compiled = lower, compiled  # lower owns the memory of the arrays
        self.size = len(lower.order)
        (self._factor, self._ranges, self._top, self._top_index, self._split) = plan
        self._pieces = piece_bounds(self.size, most=2)

    def solve(self, right_sides):
        """Return ``X`` with ``A X = right_sides`` for ``(n, k)`` (or ``(n,)``) float64 right sides, as
        an ``(n, k)`` array in column order (each column contiguous, as CHOLMOD gives it)."""
        b = np.asarray(right_sides, dtype=np.float64)
        columns = b.reshape(self.size, -1)
        if columns.shape[1] == 3:  # the rigid steps' three coordinates, which the loops are written for
            return self._solve_three(columns).reshape(b.shape)
        padded = np.zeros((self.size, -(-columns.shape[1] // 3) * 3))
        padded[:, : columns.shape[1]] = columns
        solved = [self._solve_three(padded[:, c : c + 3]) for c in range(0, padded.shape[1], 3)]
        return np.asfortranarray(np.hstack(solved)[:, : columns.shape[1]]).reshape(b.shape)

    def _solve_three(self, columns):
        """Return the ``(n, 3)`` solution (in column order) for ``(n, 3)`` right sides."""
        lower, compiled, factor = self._lower, self._compiled, self._factor
        y = np.empty(columns.shape)
        in_pieces(compiled.gather, self._pieces, (np.ascontiguousarray(columns), lower.order), (y,))
        spills = [np.zeros((len(self._top), 3)) for _ in self._ranges]
        run_together(
            [
                partial(compiled.forward, *factor, self._split, self._top_index, *ranges, y, spill)
                for ranges, spill in zip(self._ranges, spills, strict=True)
            ]
        )
        compiled.top(*factor, self._top, *spills, y)
        run_together([partial(compiled.backward, *factor, *ranges, y) for ranges in self._ranges])
        solution = np.empty((3, self.size)).T
        in_pieces(compiled.scatter, self._pieces, (y, lower.order), (solution,))
        return solution

    def release(self):
        """Let the factor's memory go (with this object, as any array's)."""
        self._lower = self._factor = None


def split_factor(factor):
    """Return a ``SplitFactor`` taking over a ``SparseCholesky``'s factor, or None (the factor left as it
    was) where it cannot: the factor is not cvxopt's, or ``nogil_solve`` or numba is not available.
    Where CHOLMOD's factor is not laid out as expected (a postordered tree, sorted rows), a sorted
    copy is all solved in order on one thread."""
    compiled = kernels.split_solves()
    if compiled is None or factor.backend != "cvxopt" or not nogil_solve.available():
        return None
    lower = nogil_solve.take_lower_factor(factor._factor)
    if lower is None:
        return None
    factor.release()  # what is left of it: the symbolic analysis
    return SplitFactor(lower, compiled, _plan(lower, compiled))


def _plan(lower, compiled):
    """Return how the solves go: L's ``(start, row, value)`` arrays, for each of two threads the
    ``(first, stop)`` column ranges of its subtrees (two ``(s,)`` int64 arrays), the ``(t,)`` top
    columns ascending, ``(n,)`` each column's row in the spills (-1 outside the top), and ``(n,)``
    where each subtree column's rows leave it."""
    n = len(lower.order)
    factor = (lower.start, lower.row, lower.value)
    parent, work, first = (np.empty(n, dtype=np.int64) for _ in range(3))
    split = np.array(lower.start[1:])  # where each column's entries leave its subtree: at its end by default
    empty = np.zeros(0, dtype=np.int64)
    if not compiled.tree(*factor[:2], parent, work, first):
        # Not laid out as CHOLMOD documents (rows sorted, the diagonal first, the tree postordered):
        # a sorted copy, all of it solved in order on one thread.
        copy = sp.csc_matrix((lower.value, lower.row, lower.start), shape=(n, n)).sorted_indices()
        every = np.arange(n, dtype=np.int64)
        sorted_factor = (copy.indptr.astype(np.int64), copy.indices.astype(np.int64), copy.data)
        return sorted_factor, [(empty, empty), (empty, empty)], every, every, split
    subtrees, top = _cut(parent, work)
    if subtrees is None:  # the whole tree on one thread
        subtrees, top = [np.flatnonzero(parent < 0), []], []
    ranges = []
    for roots in subtrees:
        roots = np.sort(np.asarray(roots, dtype=np.int64))
        ranges.append((np.ascontiguousarray(first[roots]), roots + 1))
    for range_first, range_stop in ranges:
        compiled.split_points(*factor[:2], range_first, range_stop, split)
    top = np.asarray(sorted(top), dtype=np.int64)
    top_index = np.full(n, -1, dtype=np.int64)
    top_index[top] = np.arange(len(top))
    return factor, ranges, top, top_index, split


def _cut(parent, work):
    """Return the roots of two lists of disjoint subtrees of about equal work, and the columns above
    them (the top), cutting the largest subtree at its root until the two balance; None, None where
    they would not before the top grew past ``MOST_TOP`` of the work (``(n,)`` parent and work of
    ``kernels._elimination_tree``)."""
    n = len(parent)
    has_parent = np.flatnonzero(parent >= 0)
    children = has_parent[np.argsort(parent[has_parent], kind="stable")]
    child_start = np.concatenate([[0], np.cumsum(np.bincount(parent[has_parent], minlength=n))])
    roots = np.flatnonzero(parent < 0)
    total = float(work[roots].sum())
    frontier = [(-float(work[r]), int(r)) for r in roots]
    heapq.heapify(frontier)
    top, top_work, frontier_work = [], 0.0, total
    while frontier:
        largest = -frontier[0][0]
        if largest <= frontier_work / 2:
            bins = _deal(frontier)
            if max(bins[0][0], bins[1][0]) <= BALANCE * frontier_work:
                return [roots for _, roots in bins], top
        _, root = heapq.heappop(frontier)
        own = float(work[root]) - float(work[children[child_start[root] : child_start[root + 1]]].sum())
        top_work += own
        frontier_work -= own
        if top_work > MOST_TOP * total:
            break
        top.append(root)
        for child in children[child_start[root] : child_start[root + 1]]:
            heapq.heappush(frontier, (-float(work[child]), int(child)))
    return None, None


def _deal(frontier):
    """Deal the subtrees of the frontier (``(-work, root)`` pairs) to two threads, largest first, each
    to the one with less so far; return the two ``(work, roots)``."""
    bins = [[0.0, []], [0.0, []]]
    for negative_work, root in sorted(frontier):
        lighter = bins[0] if bins[0][0] <= bins[1][0] else bins[1]
        lighter[0] -= negative_work
        lighter[1].append(root)
    return bins
