"""A pass over the mesh in a few contiguous pieces at once, on the process's worker threads.

numpy and scipy release the interpreter lock in their array loops, so the pieces of a pass run on
several cores at once.
"""

import os
import threading
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from functools import partial

import numpy as np

#: Below this many vertices a pass runs in one piece (threads would cost more than they save).
VERTICES_PER_THREAD = 15_000

_pool = []
_this_thread = threading.local()


def _threads():
    """Return the process-wide pool of worker threads, started on first use."""
    if not _pool:
        helpers = max(1, (os.cpu_count() or 1) - 1)  # the calling thread takes a piece itself
        _pool.append(ThreadPoolExecutor(max_workers=helpers, thread_name_prefix="detail_deform"))
    return _pool[0]


def piece_bounds(count, most=None):
    """Return the ``(p + 1,)`` int bounds of p contiguous pieces of ``range(count)``, about equal.

    p is one per core, at most ``most``, and fewer where a piece would have under
    ``VERTICES_PER_THREAD`` items (at least one piece).
    """
    pieces = max(1, min(os.cpu_count() or 1, most or count, count // VERTICES_PER_THREAD))
    return np.linspace(0, count, pieces + 1).astype(int)


@contextmanager
def on_one_core():
    """Within it, this thread's passes run their pieces one after the other, on this thread: a worker
    computing beside Blender leaves the other core to Blender's main thread."""
    _this_thread.one_core = True
    try:
        yield
    finally:
        _this_thread.one_core = False


def run_together(calls):
    """Run every call of ``calls`` (callables without arguments): the first here, the rest on workers
    (or all here, one after the other, inside ``on_one_core``).

    Returns once all have finished; an exception in any of them is raised here.
    """
    if getattr(_this_thread, "one_core", False):
        for call in calls:
            call()
        return
    first, *others = calls
    jobs = [_threads().submit(call) for call in others]
    try:
        first()
    finally:
        for job in jobs:
            job.result()


class Beside:
    """One call run on a thread of its own while the caller goes on; ``result`` waits for it.

    The call must release the interpreter lock for most of its time to run beside the caller (a
    factorisation through ``nogil_solve`` does); one that holds it just runs before the caller goes on.
    daemon: False for a call that may outlive its caller's wait, so that the process waits for it.
    """

    def __init__(self, call, daemon=True):
        self._outcome = None
        one_core = getattr(_this_thread, "one_core", False)  # the caller's ``on_one_core`` holds there too
        self._thread = threading.Thread(
            target=self._run, args=(call, one_core), name="detail_deform_beside", daemon=daemon
        )
        self._thread.start()

    def _run(self, call, one_core):
        _this_thread.one_core = one_core
        try:
            self._outcome = (call(), None)
        except BaseException as error:  # raised again in the caller's thread by result()
            self._outcome = (None, error)

    def done(self):
        """Return True once the call has returned or raised."""
        return not self._thread.is_alive()

    def wait(self):
        """Wait for the call, whatever it returns or raises."""
        self._thread.join()

    def result(self):
        """Wait for the call; return what it returned, or raise what it raised."""
        self.wait()
        value, error = self._outcome
        if error is not None:
            raise error
        return value


def in_pieces(kernel, bounds, inputs, outputs):
    """Run ``kernel(*inputs, first, stop, *outputs)`` for the pieces between the ``(p + 1,)`` bounds
    together (``run_together``): a compiled loop over ``range(first, stop)`` that releases the lock."""
    run_together([partial(kernel, *inputs, a, b, *outputs) for a, b in zip(bounds[:-1], bounds[1:], strict=True)])
