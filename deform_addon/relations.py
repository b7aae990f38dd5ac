"""Making Blender evaluate every handle's target, hidden or not, as it does for a Hook modifier's.

Blender evaluates only what a view layer shows and what something shown depends on: an Empty hidden
with the monitor icon, in an excluded collection or in a collection disabled in viewports keeps its
matrix of the frame it was hidden on, and so would every handle it moves. A bound mesh object
therefore carries one driver on its ``detail_deform.target_watch`` whose variables read each target
(an object, or an Armature's bone), so the depsgraph evaluates them (animation, parents, constraints)
in the viewport, on every frame, in bakes and in renders. The driven value is never read.
"""

import logging

from .targets import bone_of, target_object

log = logging.getLogger(__name__)

#: The property the driver drives, relative to the object.
WATCH_PATH = "detail_deform.target_watch"


def evaluate_targets(context):
    """Let Blender evaluate every target at the current frame now (a driver was just made or changed).

    A hidden target holds the matrix of the frame it was hidden on until its animation is evaluated
    again; going to the frame the scene is on does that (the view layer's update alone does not
    always re-evaluate an object a new driver pulls in).
    """
    scene = getattr(context, "scene", None)
    if scene is not None:
        scene.frame_set(scene.frame_current, subframe=scene.frame_subframe)


def _driver(ob):
    """Return ob's driver F-curve on ``WATCH_PATH``, or None."""
    animation = ob.animation_data
    if animation is None:
        return None
    return next((curve for curve in animation.drivers if curve.data_path == WATCH_PATH), None)


def _wanted(ob):
    """Return the ``[(object, bone name)]`` the handles of ob follow, each once, in order."""
    wanted = []
    for item in ob.detail_deform.handles:
        target = target_object(item)
        if target is not None and (target, bone_of(item)) not in wanted:
            wanted.append((target, bone_of(item)))
    return wanted


def _read(curve):
    """Return the ``[(object, bone name)]`` the driver's variables read."""
    return [(variable.targets[0].id, variable.targets[0].bone_target) for variable in curve.driver.variables]


def sync(ob, keep=None):
    """Make ob's driver read exactly the targets of its handles while it is bound (none: no driver).

    keep: keep (or make) the driver even if ob is not bound yet (Bind, before it marks ob bound).
    Changes nothing when it already does, so calling it on every bind costs a comparison. Returns
    True if it changed the driver (Blender then evaluates the targets from the next update on).
    """
    if not ob.is_editable:
        return False
    wanted = _wanted(ob) if (ob.detail_deform.is_bound if keep is None else keep) else []
    curve = _driver(ob)
    if curve is not None and _read(curve) == wanted:
        return False
    try:
        if not wanted:
            if curve is not None:
                ob.driver_remove(WATCH_PATH)
            return curve is not None
        _drive(curve or ob.driver_add(WATCH_PATH), wanted)
    except (TypeError, RuntimeError) as error:  # an object that takes no driver (library data): visible ones work
        log.warning("Detail Deform: %s: hidden handle targets may not follow their animation: %s", ob.name, error)
        return False
    log.debug("Detail Deform: %s: Blender evaluates %d handle targets, hidden or not", ob.name, len(wanted))
    return True


def _drive(curve, wanted):
    """Make the driver F-curve read the ``[(object, bone name)]`` wanted, one variable each."""
    driver = curve.driver
    driver.type = "SUM"
    for variable in list(driver.variables):
        driver.variables.remove(variable)
    for number, (target, bone) in enumerate(wanted):
        variable = driver.variables.new()
        variable.name = f"target_{number}"
        variable.type = "TRANSFORMS"
        variable.targets[0].id = target
        variable.targets[0].bone_target = bone
        variable.targets[0].transform_type = "LOC_X"
        variable.targets[0].transform_space = "WORLD_SPACE"
