"""Generate the sample .blend files in ``sample_blends/`` from the course meshes (``make sample-blends``).

Run as ``python -m scripts.make_sample_blends [--out sample_blends] [--only NAME ...]``.

Each file holds one mesh object named after its mesh, its handles (vertex groups listed in
``Object.detail_deform.handles``, each with an Empty or none for a fixed anchor), the Empties keyed
from rest at frame 1 to a pose at frame 48, a Workbench camera view, and the scene's frame range 1-48.
The files are saved at frame 1, not bound: open one, press Bind, then scrub to frame 48 and Update.

- ``bar``, ``cactus``, ``cylinder``, ``bumpy_plane``: the deformation survey's scenarios (Botsch and
  Sorkine 2008). The ``.sel`` labels become the vertex groups ``fixed`` (label 0, an anchor without
  Empty) and ``handle`` (label 2, one Empty), imported with ``detail_deform_import_handles``, which also
  poses the Empty to the ``.def`` matrix; the pose is keyed at frame 48 and the rest at frame 1. A
  failing operator fails the script.
- ``woody-hi``: five handles (head, both hands, both feet), each the vertices within a radius of the
  extreme vertex along a direction: head +Y, hands -X and +X, feet -Y on either side of the middle.
  The mesh is flat (z = 0); the object is turned upright (90 degrees about X). Pose: in-plane
  rotations about pivots (neck, shoulders, hip) that tilt the head 15 degrees, raise one arm 30,
  lower the other 20 and kick one foot out 25; the other foot's Empty stays put. (Raising the arm
  further folds triangles over at the armpit: 18 at 55 degrees, 1 here.)
- ``hand``: the wrist and forearm, fixed (no Empty), are the vertices within 25 units of the cut end
  (the -X extreme; the hand is 58 long); the four finger tips are the vertices within 8 units of each
  finger's +X extreme, where the fingers are the four connected parts of the vertices within 12 units
  of the mesh's +X extreme (the thumb is shorter and stays free). The object is turned palm down
  (90 degrees about X). Pose: each finger tip rotates towards the palm about the knuckle line,
  35 degrees (index) to 65 (little finger).
- ``tube_rig``: bones as handles. A bumpy tube 4 long along z (``benchmarks.cases.bumpy_tube``) and
  an Armature ``tube_rig rig`` of two bones, ``Lower`` (z 0 to 2) and its child ``Upper`` (2 to 4).
  The handle ``Lower`` (the ring within 0.3 of the bottom) follows the bone ``Lower``, the handle
  ``Upper`` (the top ring) the bone ``Upper``, each with no Empty. Pose: the bones' rotations are
  keyed, ``Lower`` 25 degrees and ``Upper`` 60 degrees about x at frame 48.

The other scenarios' handles are made by the add-on's own ``handles.new_handle`` (as Add Handle from
Selection makes them). The handle motion in the mesh's own space is ``ob.matrix_world^-1 @ E.matrix_world @ E_bind^-1 @
ob.matrix_world`` (``E_bind`` is the handle's ``bind_matrix``, the Empty's rest matrix).
"""

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.cases import rotation_about
from scripts import blender_session, survey
from scripts.survey import COURSE

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "sample_blends"

REST_FRAME, POSE_FRAME = 1, 48
#: Every scenario, in the order the demo shows them: the survey's four, named after their meshes.
SCENARIOS = (*survey.BY_MESH, "woody-hi", "hand", "tube_rig")
#: From the object towards the camera, per scenario (world space); the rest use ``render.THREE_QUARTER``.
VIEWS = {
    "woody-hi": (0.0, -1.0, 0.0),
    "hand": (0.6, -1.2, 1.1),
    "bumpy_plane": (0.4, -1.3, 1.0),
    "tube_rig": (1.3, -0.4, 0.3),
}


# ------------------------------------------------------------------------------------------ Blender
def new_mesh_object(name, vertices, triangles, rotation=(0.0, 0.0, 0.0)):
    """Return a new, active mesh object ``name`` from ``(n, 3)`` vertices and ``(m, 3)`` triangles.

    rotation: the object's Euler rotation (radians). Faces are shaded smooth, with edges sharper than
    40 degrees marked sharp (the bar's and cylinder's rims).
    """
    import bpy

    ob = blender_session.mesh_object(name, vertices, np.asarray(triangles))
    ob.data.shade_smooth()
    ob.data.set_sharp_from_angle(angle=math.radians(40.0))
    ob.rotation_euler = rotation
    bpy.context.view_layer.update()
    return ob


def add_handle(ob, group_name, indices, with_empty=True):
    """Add a handle with the add-on's ``handles.new_handle``; the Empty's current place is its bind pose.

    Returns the handle row.
    """
    item = blender_session.glue("handles").new_handle(ob, group_name, indices, with_empty)
    if with_empty:
        blender_session.glue("poses").take_bind_pose(item, item.empty, ob.matrix_world)
    return item


def world_motion(ob, motion):
    """Return the world-space motion ``ob.matrix_world @ motion @ ob.matrix_world^-1`` of a mesh-space one."""
    from mathutils import Matrix

    return ob.matrix_world @ Matrix(np.asarray(motion, dtype=np.float64).tolist()) @ ob.matrix_world.inverted()


def key_rest_and_pose(empty, rest_matrix, pose_matrix):
    """Key the Empty's location, quaternion rotation and scale at rest (frame 1) and posed (frame 48).

    The quaternion keys take the shorter way round. The Empty is left at rest.
    """
    empty.rotation_mode = "QUATERNION"
    empty.matrix_world = pose_matrix
    pose = (empty.location.copy(), empty.rotation_quaternion.copy(), empty.scale.copy())
    empty.matrix_world = rest_matrix
    rest_rotation = empty.rotation_quaternion.copy()
    for path in ("location", "rotation_quaternion", "scale"):
        empty.keyframe_insert(path, frame=REST_FRAME)
    empty.location, empty.scale = pose[0], pose[2]
    empty.rotation_quaternion = pose[1] if rest_rotation.dot(pose[1]) >= 0 else -pose[1]
    for path in ("location", "rotation_quaternion", "scale"):
        empty.keyframe_insert(path, frame=POSE_FRAME)
    empty.matrix_world = rest_matrix


def finish_scene(ob, direction):
    """Frame range 1-48 at frame 1, a Workbench camera on ob from ``direction``, 3D views framing it."""
    import bpy

    from scripts import render

    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = REST_FRAME, POSE_FRAME
    scene.frame_set(REST_FRAME)
    render.setup_scene(scene)
    points = render.world_points(ob)
    camera = render.frame_camera(scene, points, direction)
    size = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
    centre = render.box_corners(points).mean(axis=0)
    for screen in bpy.data.screens:
        for area in screen.areas:
            if area.type != "VIEW_3D":
                continue
            space = area.spaces.active
            space.clip_start, space.clip_end = size * 1e-3, size * 50.0
            view = space.region_3d
            view.view_location = centre.tolist()
            view.view_rotation = camera.matrix_world.to_quaternion()
            view.view_distance = (camera.matrix_world.translation - view.view_location).length
    blender_session.activate(ob)


# ----------------------------------------------------------------------------------------- regions
def extreme_within(vertices, direction, radius, among=None):
    """Vertex indices within ``radius`` of the extreme vertex along ``direction`` (both restricted to ``among``).

    among: optional ``(n,)`` bool mask of the candidate vertices. Returns sorted ``(k,)`` int64 indices.
    """
    candidates = np.arange(len(vertices)) if among is None else np.flatnonzero(among)
    tip = candidates[np.argmax(vertices[candidates] @ np.asarray(direction, dtype=np.float64))]
    near = np.linalg.norm(vertices[candidates] - vertices[tip], axis=1) <= radius
    return np.sort(candidates[near])


def slab(vertices, direction, depth, among=None):
    """Vertex indices whose coordinate along unit ``direction`` is within ``depth`` of the largest (among a mask)."""
    candidates = np.arange(len(vertices)) if among is None else np.flatnonzero(among)
    height = vertices[candidates] @ np.asarray(direction, dtype=np.float64)
    return np.sort(candidates[height >= height.max() - depth])


def parts(n_vertices, triangles, mask):
    """The connected parts of the vertices in ``mask`` (through triangles wholly inside it), largest first."""
    from deform_addon.core.topology import vertex_components

    label = vertex_components(n_vertices, triangles[mask[triangles].all(axis=1)])
    members = [np.flatnonzero(mask & (label == part)) for part in np.unique(label[mask])]
    return sorted(members, key=len, reverse=True)


def woody_handles(vertices):
    """Woody's five handles and poses: ``[(group name, indices, (4, 4) mesh-space motion)]``.

    The mesh is a flat figure in the XY plane, head at +Y. Regions are balls around extreme vertices;
    motions are rotations in that plane (about Z) about pivots placed from the bounding box.
    """
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    width, height = (high - low)[:2]
    middle = (low[0] + high[0]) / 2
    radius = 0.09 * height
    head = extreme_within(vertices, (0, 1, 0), 1.2 * radius)
    hand_r = extreme_within(vertices, (1, 0, 0), radius)
    hand_l = extreme_within(vertices, (-1, 0, 0), radius)
    foot_r = extreme_within(vertices, (0, -1, 0), radius, vertices[:, 0] > middle)
    foot_l = extreme_within(vertices, (0, -1, 0), radius, vertices[:, 0] < middle)
    z_axis = (0.0, 0.0, 1.0)
    shoulder_y = (vertices[hand_r, 1].mean() + vertices[hand_l, 1].mean()) / 2
    neck = (middle, vertices[head, 1].min() - 0.05 * height, 0.0)
    shoulder_r = (middle + 0.12 * width, shoulder_y, 0.0)
    shoulder_l = (middle - 0.12 * width, shoulder_y, 0.0)
    hip_r = (middle + 0.05 * width, low[1] + 0.45 * height, 0.0)
    return [
        ("head", head, rotation_about(neck, z_axis, 15.0)),
        ("hand.R", hand_r, rotation_about(shoulder_r, z_axis, 30.0)),
        ("hand.L", hand_l, rotation_about(shoulder_l, z_axis, 20.0)),
        ("foot.R", foot_r, rotation_about(hip_r, z_axis, 25.0)),
        ("foot.L", foot_l, np.eye(4)),
    ]


#: The hand's anchor: the vertices within this distance (mesh units) of the cut end of the forearm.
#: A thin wrist ring (2.5) leaves the smooth surface B a thin web between wrist and finger tips, whose
#: frames turn wildly under a small move (edges stretch 40 times at half the pose); 25 keeps B hand-like.
WRIST_DEPTH = 25.0
#: The finger tip handles: the vertices within this distance of each finger's extreme along +X.
TIP_DEPTH = 8.0


def hand_handles(vertices, triangles):
    """The hand's wrist anchor and four finger tips: ``[(group name, indices, motion or None)]``.

    The fingers point along +X, the palm faces -Y, the thumb is at +Z; None marks the fixed wrist.
    """
    high_x = vertices[:, 0].max()
    wrist = slab(vertices, (-1, 0, 0), WRIST_DEPTH)
    fingers = parts(len(vertices), triangles, vertices[:, 0] > high_x - 12.0)[:4]
    if len(fingers) != 4:
        raise RuntimeError(f"Expected four fingers in the hand mesh, found {len(fingers)}.")
    fingers.sort(key=lambda part: -vertices[part, 2].mean())  # index (next to the thumb) first
    knuckle_x = high_x - 24.0
    handles = [("wrist", wrist, None)]
    for name, part, degrees in zip(("index", "middle", "ring", "little"), fingers, (-35, -45, -55, -65), strict=True):
        tip = slab(vertices, (1, 0, 0), TIP_DEPTH, np.isin(np.arange(len(vertices)), part))
        centre = vertices[tip].mean(axis=0)
        pivot = (knuckle_x, centre[1], centre[2])
        handles.append((f"tip.{name}", tip, rotation_about(pivot, (0, 0, 1), degrees)))
    return handles


# --------------------------------------------------------------------------------------- scenarios
def build_survey(scenario):
    """Build the open file for a survey scenario with the import operator; return the mesh object."""
    import bpy

    from deform_addon.core.mesh_io import read_mesh

    mesh_path, sel, pose_file = survey.BY_MESH[scenario].paths()
    vertices, triangles = read_mesh(mesh_path)
    ob = new_mesh_object(scenario, vertices, triangles)
    result = bpy.ops.object.detail_deform_import_handles(filepath=str(sel), def_filepath=str(pose_file))
    handles = ob.detail_deform.handles
    groups = [item.vertex_group for item in handles]
    with_empty = sum(item.empty is not None for item in handles)
    if result != {"FINISHED"} or sorted(groups) != ["fixed", "handle"] or with_empty != 1:
        raise RuntimeError(f"The import operator gave {result} and the handles {groups} on {ob.name}.")
    for item in handles:
        if item.empty is not None:
            key_rest_and_pose(item.empty, item.bind_matrix.copy(), item.empty.matrix_world.copy())
    return ob


def build_posed(scenario, vertices, triangles, handles):
    """Build the open file for ``[(group, indices, motion or None)]`` handles; return the mesh object."""
    ob = new_mesh_object(scenario, vertices, triangles, rotation=(math.radians(90.0), 0.0, 0.0))
    for group_name, indices, motion in handles:
        item = add_handle(ob, group_name, indices, with_empty=motion is not None)
        if motion is not None:
            rest = item.bind_matrix.copy()
            key_rest_and_pose(item.empty, rest, world_motion(ob, motion) @ rest)
    return ob


#: The two bones of ``tube_rig``: (name, head, tail, parent), and how far each turns about x at the pose.
RIG_BONES = (("Lower", (0.0, 0.0, 0.0), (0.0, 0.0, 2.0), None), ("Upper", (0.0, 0.0, 2.0), (0.0, 0.0, 4.0), "Lower"))
RIG_DEGREES = {"Lower": 25.0, "Upper": 60.0}


def build_rig(scenario):
    """Build the open file for ``tube_rig``: a tube whose end rings follow the two bones of a keyed rig."""
    from benchmarks.cases import bumpy_tube

    vertices, triangles = bumpy_tube(radius=0.5, length=4.0, around=32, bump=0.08)
    ob = new_mesh_object(scenario, vertices, triangles)
    rig = blender_session.armature_object(f"{scenario} rig", RIG_BONES)
    for bone, ring in (("Lower", vertices[:, 2] <= 0.3), ("Upper", vertices[:, 2] >= 3.7)):
        item = blender_session.glue("handles").new_handle(ob, bone, np.flatnonzero(ring), with_empty=False)
        item.empty, item.bone = rig, bone
        blender_session.glue("poses").take_bind_pose(item, rig, ob.matrix_world)
        pose_bone = rig.pose.bones[bone]
        pose_bone.rotation_mode = "XYZ"
        for frame, degrees in ((REST_FRAME, 0.0), (POSE_FRAME, RIG_DEGREES[bone])):
            pose_bone.rotation_euler = (math.radians(degrees), 0.0, 0.0)
            pose_bone.keyframe_insert("rotation_euler", frame=frame)
    return ob


def build(scenario):
    """Reset the file and build ``scenario`` in it; return the mesh object."""
    import bpy

    from deform_addon.core.mesh_io import read_mesh

    bpy.ops.wm.read_homefile(use_empty=True)
    if scenario in survey.BY_MESH:
        ob = build_survey(scenario)
    elif scenario == "woody-hi":
        vertices, triangles = read_mesh(COURSE / "woody-hi.off")
        ob = build_posed(scenario, vertices, triangles, woody_handles(vertices))
    elif scenario == "hand":
        vertices, triangles = read_mesh(COURSE / "hand.off")
        ob = build_posed(scenario, vertices, triangles, hand_handles(vertices, triangles))
    elif scenario == "tube_rig":
        ob = build_rig(scenario)
    else:
        raise ValueError(f"Unknown scenario {scenario!r}; the scenarios are {', '.join(SCENARIOS)}.")
    from scripts import render

    finish_scene(ob, VIEWS.get(scenario, render.THREE_QUARTER))
    return ob


def oldest_blender():
    """The ``(major, minor)`` of ``blender_version_min`` in the extension's manifest."""
    import tomllib

    manifest = tomllib.loads((REPO / "blender_manifest.toml").read_text(encoding="utf-8"))
    return tuple(int(part) for part in manifest["blender_version_min"].split(".")[:2])


def make_all(out=OUT, only=None):
    """Write ``<out>/<scenario>.blend`` for each scenario (or those in ``only``); return the paths.

    A .blend opens only in the Blender that wrote it and newer ones (5.0 files do not open in 4.2 at
    all), so the committed files are written with the bpy of the oldest supported Blender; a newer
    bpy writes them all the same, with a warning.
    """
    import bpy

    oldest = oldest_blender()
    if tuple(bpy.app.version[:2]) > oldest and Path(out).resolve() == OUT:
        print(
            f"make_sample_blends: warning: bpy {bpy.app.version_string} writes files that Blender "
            f"{oldest[0]}.{oldest[1]} cannot open; write the committed sample blends with bpy {oldest[0]}.{oldest[1]}."
        )
    blender_session.enable_extension()
    paths = []
    for scenario in only or SCENARIOS:
        started = time.perf_counter()
        ob = build(scenario)
        path = Path(out) / f"{scenario}.blend"
        size = blender_session.save_blend(path)
        handles = ob.detail_deform.handles
        print(
            f"{path}: {len(ob.data.vertices)} vertices, {len(handles)} handles "
            f"({sum(item.empty is not None for item in handles)} with targets), "
            f"{size / 1e6:.2f} MB, {time.perf_counter() - started:.1f} s"
        )
        paths.append(path)
    return paths


def main(argv=None):
    blender_session.private_user_folder()
    parser = argparse.ArgumentParser(prog="python -m scripts.make_sample_blends", description=__doc__.split("\n")[0])
    parser.add_argument("--out", default=str(OUT), help="folder for the .blend files (default: sample_blends/)")
    parser.add_argument("--only", nargs="+", choices=SCENARIOS, help="build only these scenarios")
    args = parser.parse_args(argv)
    make_all(args.out, args.only)
    return 0


if __name__ == "__main__":
    sys.exit(main())
