"""Rigid results computed beside the caller: warm steps while the handles move, the full result once
they rest.

A live path (Blender's Live Edit, Follow Empties in the viewport) posts the handles' transforms on
every tick and takes whatever the worker has finished, without waiting for it:

- a *moving* pose is answered by as-rigid-as-possible steps from the last pose's state
  (``Deformer.rigid_steps``, retargeted): one, and more until a newer pose comes, so the artist sees
  a Rigid result while dragging; where the full result takes ``FULL_PER_MOVE_SECONDS`` or less
  (on the benchmark's machine, every scene of its Live Edit benchmark up to 160k vertices), by the
  full result itself, finished even when newer poses come meanwhile (the shown pose then lags a move
  or a few instead of folding behind a twist);
- a *resting* pose (``final=True``) is answered by the full result, the same steps from the same
  start as ``Deformer.deform`` and so equal to it to the last bit. A newer pose posted meanwhile
  cancels it between two steps;
- the first pose of a drag can ask for the Linear result first (``linear_first``), which the worker
  finishes before its rigid steps: the mesh follows the hand at once, and the caller's thread never
  computes a move itself (a Linear move of a 1M-vertex mesh takes about a tenth of a second). Right
  after a Rigid bind, while the Linear result's stages are still to be computed
  (``Deformer.prepare_stages``, started here where that releases the interpreter lock), the rigid
  steps answer first instead of waiting for them.

The work runs on a thread of its own, started when a pose is posted and ended when nothing is left
to do, on one core (its passes do not split over the cores as a move's do). The core's compiled
loops release the interpreter lock, and so do the solves of cvxopt's factors (``nogil_solve``) and,
where those cannot release it (cvxopt's Windows wheel), of SuperLU's, which a large mesh's rigid
steps take there (``deformer.LOCK_FREE_SOLVES_ABOVE``). Below that size they take cholespy's, whose
solves hold the lock: the caller's thread can then wait for up to one of those at a time.
"""

import threading
import time
from dataclasses import dataclass

import numpy as np

from .parallel import on_one_core

#: A moving pose is answered by the full result itself (a twist dragged fast then never folds more
#: than at rest) where a warm step times the full result's steps takes at most this long (seconds).
#: Warm steps go on from one start, and behind a far turn they fold where the full result's two
#: starts do not: through the worker, a 14k bunny bent 150 degrees showed 30 triangles folded
#: beyond the full result (at 0.1 s, which sent it to warm steps; a drag through the angles, timed
#: beside the benchmark); at 0.4 s none, its pose a few ticks behind the hand. On the benchmark's
#: machine the million-vertex grid takes warm steps, its 160k grid the full result.
FULL_PER_MOVE_SECONDS = 0.4


@dataclass(frozen=True)
class RigidResult:
    """What the worker finished: positions ``(n, 3)`` float64 for ``(H, 4, 4)`` transforms; final: the
    full Rigid result (as ``Deformer.deform`` gives it) or a warm step of a drag; linear: the Linear
    result a drag's first pose asked for first (``RigidWorker.post``)."""

    transforms: np.ndarray
    positions: np.ndarray
    final: bool
    linear: bool = False


class RigidWorker:
    """Rigid results of one deformer for the poses a live path posts, computed on a worker thread."""

    def __init__(self, deformer):
        self._deformer = deformer
        self._condition = threading.Condition()
        self._request = None  # (transforms, final), the newest posted and not yet started
        self._result = None  # the newest finished RigidResult not yet taken
        self._thread = None
        self._drag = None  # the RigidSteps a drag continues from, on the worker thread only
        self._step_seconds = self._full_steps = None  # how long a drag's warm step took, and of how many
        self._full_seconds = None  # how long the last full result took, once one was computed
        self.error = None  # what the last computation raised, if it failed

    def post(self, transforms, final=False, linear_first=False):
        """Ask for the result at ``(H, 4, 4)`` transforms (the full one if ``final``); return at once.

        linear_first: finish the Linear result at these transforms first (a drag's first pose).
        """
        request = (np.array(transforms, dtype=np.float64), bool(final), bool(linear_first))
        with self._condition:
            self._request = request  # an older pose not started yet is dropped: only the newest matters
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._run, name="detail_deform_rigid", daemon=True)
                self._thread.start()

    def take(self):
        """Return the newest finished ``RigidResult`` not taken yet, or None (never waits)."""
        with self._condition:
            result, self._result = self._result, None
        return result

    def busy(self):
        """Return True while a posted pose is waiting or being computed."""
        with self._condition:
            return self._request is not None or (self._thread is not None and self._thread.is_alive())

    def wait(self, timeout=None):
        """Wait until the worker has nothing left to do (for scripts and tests); return True if so."""
        thread = self._thread
        if thread is not None:
            thread.join(timeout)
        return not self.busy()

    # ----------------------------------------------------------------- worker thread
    def _newer_posted(self):
        with self._condition:
            return self._request is not None

    def _run(self):
        while True:
            with self._condition:
                if self._request is None:
                    self._thread = None
                    return
                (transforms, final, linear_first), self._request = self._request, None
            try:
                with on_one_core():  # the other core stays Blender's
                    if linear_first and self._deformer.stages_ready():
                        self._publish(self._linear(transforms))
                    elif linear_first:  # its stages are not in yet: the rigid steps answer first
                        self._deformer.prepare_stages()
                    result = self._full(transforms) if final else self._step(transforms)
            except Exception as error:  # a live path must never lose its worker to one bad pose
                self.error = error
                self.take()  # nor show a preview of the pose that failed, after the failure
                result = None
            self._publish(result)

    def _publish(self, result):
        """Make ``result`` (a ``RigidResult`` or None) the one ``take`` returns next."""
        if result is not None:
            with self._condition:
                self._result = result

    def _linear(self, transforms):
        """The Linear result at ``transforms``."""
        positions = self._deformer.deform(transforms, rotations="linear")
        return RigidResult(transforms, positions, final=False, linear=True)

    def _step(self, transforms):
        """The drag's answer at ``transforms``: the full result itself where it takes at most
        ``FULL_PER_MOVE_SECONDS``, else warm steps: one, and more until a newer pose is posted (at
        most as many as the full result takes)."""
        if self._full_per_move():
            # Not cancelled by a newer pose: where the full result takes longer than the time between
            # two moves (a slow or busy machine), cancelling it left a single step from the start to
            # show, which folds behind a twist. Finished, the shown pose lags a move or a few instead.
            self._drag = None  # a later warm step starts afresh
            full = self._full(transforms, cancellable=False)
            return RigidResult(transforms, full.positions, final=False)
        started = time.perf_counter()
        if self._drag is None:
            self._drag = self._deformer.rigid_steps(transforms)
        else:
            self._drag.retarget(transforms)
        self._drag.step()
        self._step_seconds, self._full_steps = time.perf_counter() - started, self._drag.full_steps
        while self._drag.steps_since_retarget < self._drag.full_steps and not self._newer_posted():
            self._drag.step()
        return RigidResult(transforms, self._drag.result(), final=False)

    def _full_per_move(self):
        """Return True if a moving pose gets the full result: it took at most ``FULL_PER_MOVE_SECONDS``
        the last time one was computed (timed again at each: where the machine has slowed, the next
        move goes back to warm steps), or before any, a warm step times the full result's steps did.

        A large mesh's warm step is a restart from the last pose's coarse state, shorter than the full
        result's (six coarse steps of its twelve, and no check of its folds where none fired), so only
        the full result's own time tells there.
        """
        if self._full_seconds is not None:
            return self._full_seconds <= FULL_PER_MOVE_SECONDS
        return self._step_seconds is not None and self._step_seconds * self._full_steps <= FULL_PER_MOVE_SECONDS

    def _full(self, transforms, cancellable=True):
        """The full Rigid result at ``transforms``, or None if a newer pose arrived on the way (and
        ``cancellable``)."""
        started = time.perf_counter()
        steps = self._deformer.rigid_steps(transforms)
        for _ in range(steps.full_steps):
            if cancellable and self._newer_posted():
                return None
            steps.step()
        result = RigidResult(transforms, steps.result(), final=True)
        self._full_seconds = time.perf_counter() - started
        return result
