"""The live policy that Live Edit and Follow Empties share: Rigid while a handle moves, and the exact
Rigid result once it rests, computed beside Blender's main thread.

With Rigid rotations the full result takes as-rigid-as-possible steps after the linear solve, too
slow to compute on every tick of a drag. So a live path posts the handles' transforms to the
binding's ``RigidWorker`` (``core.rigid_worker``) and shows what it has finished: while a handle
moves, one warm step from the last pose's state (a Rigid result that keeps up with the hand); once no
handle has moved for ``SETTLE_SECONDS``, the full result, equal to Update's. Until the worker's first
step of a drag is ready, the linear result shows, which the worker computes too: the main thread only
writes. With Linear rotations, or a stage other than the
result, every write is final and made on the spot. A binding that must be rebuilt first (after a file
was opened) is rebuilt beside the main thread too, and the mesh keeps its shape until it is ready.
"""

import logging

import numpy as np

from . import cache, enums
from .binding import ensure_binding
from .core.rigid_worker import RigidWorker
from .poses import handle_transforms
from .update import handles_moved, show_result, update

log = logging.getLogger(__name__)

#: With Rigid rotations, Live Edit and Follow Empties show the exact result once no handle has moved
#: for this long (seconds); before, a drag's warm steps.
SETTLE_SECONDS = 0.25

#: What the mesh shows as its rotations while a drag's warm step is up (``Binding.shown``).
PREVIEW = "rigid preview"


class Settling:
    """When the handles a live path watches last moved, and so what it writes now.

    Live Edit keeps one per session; Follow Empties one for all the objects that follow their Empties.
    Times are seconds on the caller's clock (``time.monotonic``, or a test's).
    """

    def __init__(self):
        self.moved_at = None

    def write(self, ob, now, depsgraph=None):
        """Write what ob should show at time ``now``; return True if anything was written.

        depsgraph: where to read the matrices (``update``). Raises ``ValueError`` as ``update`` does.
        """
        settings = ob.detail_deform
        if enums.rotations(settings) != "rigid" or enums.stage(settings) != "result":
            return self._write_on_the_spot(ob, now, depsgraph)
        binding = ensure_binding(ob, wait=False)
        if binding is None:  # rebuilt beside the main thread (a file just opened): the mesh shows what it did
            return False
        worker = _worker(binding)
        transforms = handle_transforms(ob, depsgraph)  # read once a tick: the worker gets these too
        shown = binding.shown is not None and np.array_equal(binding.shown[1], transforms)
        moved = not shown and not _posted_last(binding, transforms)
        if worker.error is not None:  # a pose the worker could not compute: the result on the spot
            log.warning("The rigid worker of %s failed (%s); updating on the main thread.", ob.name, worker.error)
            worker.error = None
            return update(ob, depsgraph=depsgraph)
        result = worker.take()  # what finished before this tick: a pose posted now is answered at a later one
        if moved:
            self.moved_at = now
            # a drag's first pose: the worker's Linear result shows until its first warm step is up
            first = result is None and (binding.shown is None or binding.shown[2] not in (PREVIEW, "linear"))
            worker.post(transforms, linear_first=first)
            binding.posted = transforms
            binding.final_posted = False
        resting = self.seconds_to_rest(now) == 0
        if resting and not binding.final_posted:
            worker.post(transforms, final=True)
            binding.final_posted = True
        # The full result of these transforms shows (written on the spot, a switch back): a result of
        # an older pose would step back.
        if shown and binding.shown[0] == "result" and binding.shown[2] == "rigid":
            return False
        if result is not None and (result.final or not resting):
            shown_as = "linear" if result.linear else "rigid" if result.final else PREVIEW
            show_result(ob, result.transforms, result.positions, shown_as)
            return True
        return False

    def pending(self, ob):
        """Return True while ob still waits for its binding to be rebuilt, or for its worker's full
        result (a timer should look again)."""
        if cache.preparation(ob) is not None:
            return True
        binding = cache.get(ob)
        if binding is None or binding.rigid_worker is None:
            return False
        return binding.rigid_worker.busy() or (binding.shown is not None and binding.shown[2] == PREVIEW)

    def seconds_to_rest(self, now):
        """Return how much longer the handles must rest before the exact result is due (0: it is)."""
        if self.moved_at is None:
            return 0.0
        return max(0.0, SETTLE_SECONDS - (now - self.moved_at))

    def _write_on_the_spot(self, ob, now, depsgraph):
        """Linear rotations, or another stage: the linear result while a handle moves, the final one at rest."""
        if enums.rotations(ob.detail_deform) != "rigid":
            return update(ob, only_if_changed=True, depsgraph=depsgraph, wait=False)
        if handles_moved(ob, depsgraph):
            self.moved_at = now
            return update(ob, only_if_changed=True, depsgraph=depsgraph, rotations="linear", wait=False)
        if self.seconds_to_rest(now) > 0:
            return False
        return update(ob, only_if_changed=True, depsgraph=depsgraph, wait=False)


def _worker(binding):
    """Return the binding's ``RigidWorker``, made on first use (it lives as long as the binding)."""
    if binding.rigid_worker is None:
        binding.rigid_worker = RigidWorker(binding.deformer)
    return binding.rigid_worker


def _posted_last(binding, transforms):
    """True if ``transforms`` are what this binding's worker was last asked for."""
    return binding.posted is not None and np.array_equal(binding.posted, transforms)
