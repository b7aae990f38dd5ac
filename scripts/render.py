"""Small headless renders with Blender's Workbench engine, and contact sheets of the pictures.

Everything here runs in background bpy (the ``bpy`` module), with no window. A render is cheap (a
480x360 Workbench frame takes a few seconds on two cores); EEVEE is far slower headless and is not used.

Typical use::

    from scripts import render

    render.render_positions(ob, [rest, smooth], ["a.png", "b.png"])  # same framing for each shape
    render.contact_sheet(["a.png", "b.png"], ["S", "B"], "sheet.png")

The look: studio lighting, one neutral material colour, cavity shading on so surface detail shows, a
white background, the Standard view transform so white stays white.
The camera is a perspective camera placed along a fixed direction from the centre of the bounding box
(a 3/4 view from front-right-above by default), at the distance that just fits the box in the frame.
"""

import math
from pathlib import Path

import numpy as np

from deform_addon.mesh_data import read_positions, write_positions

#: From the object towards the camera: front-right, a little above (a 3/4 view), in world space.
THREE_QUARTER = (1.0, -1.6, 0.9)
#: The default picture size.
RESOLUTION = (480, 360)
#: A light clay grey.
CLAY = (0.80, 0.78, 0.74)
#: The studio light of the renders (one of Blender's bundled ``.sl`` files).
STUDIO_LIGHT = "studio.sl"
#: The name of the camera object the renders create and reuse.
CAMERA_NAME = "Detail Deform Camera"

_LENS_MM = 50.0
_SENSOR_MM = 36.0


def setup_scene(scene, resolution=RESOLUTION, color=CLAY, cavity=True, samples="8"):
    """Make ``scene`` render with Workbench: studio light, ``color``, cavity, white background.

    resolution: ``(width, height)`` in pixels; color: RGB in [0, 1] for every object;
    cavity: shade ridges and valleys (both world-space and screen-space cavity);
    samples: Workbench anti-aliasing, ``"OFF"``, ``"FXAA"``, ``"5"``, ``"8"``, ``"11"``, ``"16"`` or ``"32"``.
    """
    import bpy

    render = scene.render
    render.engine = "BLENDER_WORKBENCH"
    render.resolution_x, render.resolution_y = resolution
    render.resolution_percentage = 100
    render.film_transparent = False
    render.image_settings.file_format = "PNG"
    render.image_settings.color_mode = "RGB"
    scene.display.render_aa = samples
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"

    shading = scene.display.shading
    shading.light = "STUDIO"
    shading.studio_light = STUDIO_LIGHT
    shading.color_type = "SINGLE"
    shading.single_color = color
    shading.show_cavity = cavity
    shading.cavity_type = "BOTH"
    shading.cavity_ridge_factor = 1.0
    shading.cavity_valley_factor = 1.0
    shading.curvature_ridge_factor = 1.0
    shading.curvature_valley_factor = 1.0
    shading.show_specular_highlight = True
    shading.show_object_outline = False
    shading.show_shadows = False

    if scene.world is None:
        scene.world = bpy.data.worlds.new("Detail Deform World")
    scene.world.color = (1.0, 1.0, 1.0)  # Workbench renders the world colour as the background


def world_points(ob, positions=None):
    """Return ``(n, 3)`` float64 world-space points of ``ob``: ``positions`` (mesh space) or its mesh's vertices.

    For an object without vertices, its bounding box corners.
    """
    matrix = np.array(ob.matrix_world, dtype=np.float64)
    if positions is None:
        if ob.type == "MESH" and len(ob.data.vertices):
            positions = read_positions(ob.data)
        else:
            positions = np.array([tuple(corner) for corner in ob.bound_box], dtype=np.float64)
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    return positions @ matrix[:3, :3].T + matrix[:3, 3]


def box_corners(points):
    """Return the 8 corners ``(8, 3)`` of the axis-aligned bounding box of ``points`` ``(n, 3)``."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    low, high = points.min(axis=0), points.max(axis=0)
    pick = np.array([[(i >> axis) & 1 for axis in range(3)] for i in range(8)], dtype=bool)
    return np.where(pick, high, low)


def frame_camera(scene, points, direction=THREE_QUARTER, margin=0.06):
    """Point the scene's camera (created if missing) at the bounding box of ``points``, filling the frame.

    points: ``(n, 3)`` world-space points; the camera aims at the centre of their bounding box and backs
    off until every point is in the frame; direction: from that centre towards the camera, in world
    space; margin: the fraction of the frame left free at each side. World Z is up in the picture (Y for
    a straight top or bottom view). Returns the camera object.
    """
    import bpy
    from mathutils import Matrix

    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    centre = box_corners(points).mean(axis=0)
    back = np.asarray(direction, dtype=np.float64)
    back = back / np.linalg.norm(back)
    up_hint = np.array([0.0, 0.0, 1.0]) if abs(back[2]) < 0.999 else np.array([0.0, 1.0, 0.0])
    right = np.cross(up_hint, back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)

    width, height = scene.render.resolution_x, scene.render.resolution_y
    tan_half = _SENSOR_MM / 2 / _LENS_MM  # along the longer side of the picture (sensor fit AUTO)
    tan_x = tan_half if width >= height else tan_half * width / height
    tan_y = tan_half if height > width else tan_half * height / width
    offsets = points - centre
    depth = offsets @ back
    fill = 1.0 - 2.0 * margin
    distance = max(
        float(np.max(depth + np.abs(offsets @ right) / (tan_x * fill))),
        float(np.max(depth + np.abs(offsets @ up) / (tan_y * fill))),
        1e-6,
    )
    location = centre + distance * back

    camera = bpy.data.objects.get(CAMERA_NAME)
    if camera is None or camera.type != "CAMERA":
        camera = bpy.data.objects.new(CAMERA_NAME, bpy.data.cameras.new(CAMERA_NAME))
    if scene.collection.objects.get(camera.name) is None and camera.name not in scene.objects:
        scene.collection.objects.link(camera)
    camera.parent = None
    camera.data.type = "PERSP"
    camera.data.lens = _LENS_MM
    camera.data.sensor_width = _SENSOR_MM
    camera.data.sensor_fit = "AUTO"
    size = float(np.linalg.norm(offsets, axis=1).max())
    camera.data.clip_start = max((distance - size) * 0.5, distance * 1e-3)
    camera.data.clip_end = (distance + size) * 2.0
    rotation = np.column_stack([right, up, back])  # the camera looks along its local -Z
    matrix = np.eye(4)
    matrix[:3, :3], matrix[:3, 3] = rotation, location
    camera.matrix_world = Matrix(matrix.tolist())
    scene.camera = camera
    return camera


def render_to(scene, out_path):
    """Render the scene's camera view to the PNG ``out_path`` (folders created); return it as a ``Path``."""
    import bpy

    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    scene.render.filepath = str(out_path.resolve())
    bpy.ops.render.render(write_still=True, scene=scene.name)
    return out_path


def render_positions(ob, positions_list, out_paths, direction=THREE_QUARTER, scene=None, isolate=True, **look):
    """Show each ``(n, 3)`` mesh-space array of ``positions_list`` on the mesh ``ob`` and render it.

    All pictures share one camera, framing the union of all shapes, so they line up in a contact sheet.
    The mesh's own positions are put back afterwards. out_paths: one PNG path per array; look: keyword
    arguments of ``setup_scene`` (resolution, color, cavity, samples). Returns the paths.
    """
    import bpy

    if len(positions_list) != len(out_paths):
        raise ValueError(f"{len(positions_list)} shapes but {len(out_paths)} output paths")
    scene = scene or bpy.context.scene
    mesh = ob.data
    original = read_positions(mesh)
    setup_scene(scene, **look)
    frame_camera(scene, np.vstack([world_points(ob, positions) for positions in positions_list]), direction)
    hidden = _hide_others(scene, ob) if isolate else []
    written = []
    try:
        for positions, out_path in zip(positions_list, out_paths, strict=True):
            write_positions(mesh, positions)
            written.append(render_to(scene, out_path))
    finally:
        write_positions(mesh, original)
        for other in hidden:
            other.hide_render = False
    return written


def _hide_others(scene, ob):
    """Hide from the render every renderable object of ``scene`` but ``ob``; return those hidden."""
    hidden = []
    for other in scene.objects:
        if other is not ob and not other.hide_render and other.type not in {"CAMERA", "LIGHT", "EMPTY"}:
            other.hide_render = True
            hidden.append(other)
    return hidden


def contact_sheet(paths, labels, out_path, title=None, columns=None):
    """Paste the PNGs ``paths`` side by side (``columns`` per row; all in one row by default) with ``labels``.

    Each label is written under its picture; ``title`` (optional) goes on top. Transparent pixels show
    white. The sheet keeps the pictures at their pixel size. Returns ``out_path`` as a ``Path``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths, labels = list(paths), list(labels)
    if len(paths) != len(labels):
        raise ValueError(f"{len(paths)} pictures but {len(labels)} labels")
    if not paths:
        raise ValueError("a contact sheet needs at least one picture")
    images = [_on_white(plt.imread(str(path))) for path in paths]
    columns = columns or len(images)
    rows = math.ceil(len(images) / columns)
    cell_w = max(image.shape[1] for image in images)
    cell_h = max(image.shape[0] for image in images)
    label_px, title_px, dpi = 34, (40 if title else 0), 100
    fig_w = columns * cell_w / dpi
    fig_h = (rows * (cell_h + label_px) + title_px) / dpi
    fig = plt.figure(figsize=(fig_w, fig_h), dpi=dpi, facecolor="white")
    for index, (image, label) in enumerate(zip(images, labels, strict=True)):
        row, column = divmod(index, columns)
        top = title_px + row * (cell_h + label_px)
        axes = fig.add_axes(
            (
                column * cell_w / (columns * cell_w),
                1.0 - (top + cell_h) / (fig_h * dpi),
                image.shape[1] / (columns * cell_w),
                image.shape[0] / (fig_h * dpi),
            )
        )
        axes.imshow(image, interpolation="nearest")
        axes.set_axis_off()
        fig.text(
            (column + 0.5) / columns,
            1.0 - (top + cell_h + label_px / 2) / (fig_h * dpi),
            label,
            ha="center",
            va="center",
            fontsize=13,
        )
    if title:
        fig.text(0.5, 1.0 - title_px / 2 / (fig_h * dpi), title, ha="center", va="center", fontsize=15, weight="bold")
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=dpi, facecolor="white")
    plt.close(fig)
    return out_path


def _on_white(image):
    """Return an image array (grey, RGB or RGBA; float or uint8) as RGB floats with alpha over white."""
    image = np.asarray(image)
    if image.dtype == np.uint8:
        image = image.astype(np.float32) / 255.0
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    if image.shape[2] == 4:
        alpha = image[:, :, 3:4]
        image = image[:, :, :3] * alpha + (1.0 - alpha)
    return image[:, :, :3]
