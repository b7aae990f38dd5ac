"""Rigid results computed beside the caller: warm steps while the handles move, the full result once
they rest.

A live path (Blender's Live Edit, Follow Empties in the viewport) posts the handles' transforms on
every tick and takes whatever the worker has finished, without waiting for it:

- a *moving* pose is answered by as-rigid-as-possible steps from the last pose's state
  (``Deformer.rigid_steps``, retargeted): one, and more until a newer pose comes, so the artist sees
  a Rigid result while dragging; on a small mesh, where the full result takes a tick or less, by the
  full result itself;
- a *resting* pose (``final=True``) is answered by the full result, the same steps from the same
  start as ``Deformer.deform`` and so equal to it to the last bit. A newer pose posted meanwhile
  cancels it between two steps.

The work runs on a thread of its own, started when a pose is posted and ended when nothing is left
to do, on one core (its passes do not split over the cores as a move's do). The core's compiled
loops release the interpreter lock; the sparse solves do not, so the
caller's thread can still wait for up to one solve at a time.
"""

import threading
import time
from dataclasses import dataclass

import numpy as np

from .parallel import on_one_core

#: A moving pose is answered by the full result itself (a twist dragged fast then never folds more
#: than at rest) where a warm step times the full result's steps takes at most this long (seconds).
FULL_PER_MOVE_SECONDS = 0.05


@dataclass(frozen=True)
class RigidResult:
    """What the worker finished: positions ``(n, 3)`` float64 for ``(H, 4, 4)`` transforms; final: the
    full Rigid result (as ``Deformer.deform`` gives it) or a warm step of a drag."""

    transforms: np.ndarray
    positions: np.ndarray
    final: bool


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
        self.error = None  # what the last computation raised, if it failed

    def post(self, transforms, final=False):
        """Ask for the result at ``(H, 4, 4)`` transforms (the full one if ``final``); return at once."""
        request = (np.array(transforms, dtype=np.float64), bool(final))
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
                (transforms, final), self._request = self._request, None
            try:
                with on_one_core():  # the other core stays Blender's
                    result = self._full(transforms) if final else self._step(transforms)
            except Exception as error:  # a live path must never lose its worker to one bad pose
                self.error = error
                result = None
            if result is not None:
                with self._condition:
                    self._result = result

    def _step(self, transforms):
        """The drag's answer at ``transforms``: the full result itself where it takes at most
        ``FULL_PER_MOVE_SECONDS``, else warm steps: one, and more until a newer pose is posted (at
        most as many as the full result takes)."""
        if self._step_seconds is not None and self._step_seconds * self._full_steps <= FULL_PER_MOVE_SECONDS:
            full = self._full(transforms)
            if full is not None:
                self._drag = None  # a later warm step starts afresh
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

    def _full(self, transforms):
        """The full Rigid result at ``transforms``, or None if a newer pose arrived on the way."""
        steps = self._deformer.rigid_steps(transforms)
        for _ in range(steps.full_steps):
            if self._newer_posted():
                return None
            steps.step()
        return RigidResult(transforms, steps.result(), final=True)
