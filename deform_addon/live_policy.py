"""The live policy that Live Edit and Follow Empties share: Linear while a handle moves, Rigid once it rests.

With Rigid rotations a result takes as-rigid-as-possible steps after the linear solve, too slow to
follow a dragged Empty at the viewport's pace; the linear result is one product. So a live path
shows the linear result while the handles move, and the rigid one once no handle has moved for
``SETTLE_SECONDS``. With Linear rotations there is nothing to wait for: every write is final.
"""

from . import enums
from .update import handles_moved, update

#: With Rigid rotations, Live Edit and Follow Empties show the linear result while a handle moves,
#: and the rigid one once no handle has moved for this long (seconds).
SETTLE_SECONDS = 0.25


class Settling:
    """When the handles a live path watches last moved, and so what it writes now.

    Live Edit keeps one per session; Follow Empties one for all the objects that follow their Empties.
    Times are seconds on the caller's clock (``time.monotonic``, or a test's).
    """

    def __init__(self):
        self.moved_at = None

    def write(self, ob, now, depsgraph=None):
        """Write what ob should show at time ``now``; return True if anything was written.

        The linear result if a handle moved since the last write (Rigid rotations), nothing while the
        handles have not rested ``SETTLE_SECONDS`` yet, else the object's own rotations. depsgraph:
        where to read the matrices (``update``). Raises ``ValueError`` as ``update`` does.
        """
        if enums.rotations(ob.detail_deform) != "rigid":
            return update(ob, only_if_changed=True, depsgraph=depsgraph)
        if handles_moved(ob, depsgraph):
            self.moved_at = now
            return update(ob, only_if_changed=True, depsgraph=depsgraph, rotations="linear")
        if self.seconds_to_rest(now) > 0:
            return False
        return update(ob, only_if_changed=True, depsgraph=depsgraph)

    def seconds_to_rest(self, now):
        """Return how much longer the handles must rest before the rigid result is due (0: it is)."""
        if self.moved_at is None:
            return 0.0
        return max(0.0, SETTLE_SECONDS - (now - self.moved_at))
