"""Real meshes pulled and turned: libigl's tutorial scenes and more, as bpy-free ``Case``s.

Nobody here made these meshes, which is the point: a benchmark of generated tubes alone hides the
flaws a user meets first. The scenes (``data/real``, credited in ``data/README.md``):

- the knight of libigl's tutorial 405 (as-rigid-as-possible) with its three selected groups moved as
  that tutorial's animation moves them at t = 1;
- the head of libigl's tutorial 401 (biharmonic deformation): group 0 fixed, group 1 moved down by 50,
  group 2 forward by 25;
- the armadillo with its feet fixed and a hand pulled up, or the head pulled sideways, by 15 to 20% of
  the box diagonal (regions grown along the surface from a seed vertex);
- the course's hand and camel head grabbed the same way, and a turn (a handle rotated in place);
- the bunny, the cheburashka and the armadillo with one end held and the other turned 150 degrees
  in place, across the line between them (``turned_in_place_cases``).

``real_cases()`` lists the benchmark's scenes; ``other_real_cases()`` lists more of the same kinds
that the tests use (against tuning to the table).
"""

from functools import partial
from pathlib import Path

import igl
import numpy as np

from .cases import Case, course_mesh, rotation_about

REAL = Path(__file__).resolve().parents[1] / "data" / "real"

_meshes = {}


def real_mesh(file_name):
    """Return ``(V (n, 3), F (m, 3))`` of ``data/real/<file_name>`` (read once)."""
    from deform_addon.core import read_mesh

    if file_name not in _meshes:
        _meshes[file_name] = read_mesh(REAL / file_name)
    return _meshes[file_name]


def read_dmat(path):
    """Return the ``(n,)`` int values of a one-column libigl ``.dmat`` file (first line: columns rows)."""
    lines = Path(path).read_text().split()
    columns, rows = int(lines[0]), int(lines[1])
    if columns != 1:
        raise ValueError(f"{path} has {columns} columns; only one-column selections are read.")
    return np.array(lines[2 : 2 + rows], dtype=np.float64).astype(np.int64)


def translations(*offsets):
    """Return ``(H, 4, 4)`` translations by the given ``(3,)`` offsets (None: held in place)."""
    pose = np.broadcast_to(np.eye(4), (len(offsets), 4, 4)).copy()
    for h, offset in enumerate(offsets):
        if offset is not None:
            pose[h, :3, 3] = offset
    return pose


def diagonal(vertices):
    return float(np.linalg.norm(np.ptp(vertices, axis=0)))


def surface_region(vertices, triangles, seed, radius):
    """Return the ``(n,)`` bool mask of vertices within ``radius`` of vertex ``seed`` along the edges."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    lengths = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
    n = len(vertices)
    graph = coo_matrix((lengths, (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr()
    distance = dijkstra(graph, directed=False, indices=int(seed), limit=radius)
    return np.isfinite(distance)


def nearest_vertex(vertices, point):
    return int(np.argmin(np.linalg.norm(vertices - np.asarray(point), axis=1)))


def grab_case(name, vertices, triangles, fixed, grabbed, pose_of_grabbed, path_of_grabbed=None):
    """A Case with handle 0 the ``fixed`` mask held, handle 1 the ``grabbed`` mask moved by a 4x4
    (along ``path_of_grabbed``, a fraction -> 4x4, where given)."""
    ids = np.full(len(vertices), -1, dtype=np.int64)
    ids[fixed] = 0
    ids[grabbed & ~fixed] = 1
    path = None if path_of_grabbed is None else (lambda fraction: np.stack([np.eye(4), path_of_grabbed(fraction)]))
    return Case(name, vertices, triangles, ids, np.stack([np.eye(4), pose_of_grabbed]), path)


def knight_case():
    """Tutorial 405's knight: its three groups translated as the tutorial's animation has them at t = 1."""
    vertices, triangles = real_mesh("decimated-knight.off")
    ids = read_dmat(REAL / "decimated-knight-selection.dmat")
    pose = translations((0.0, -0.25, 0.0), (0.0, 0.031, -0.061), (0.061, 0.0, 0.119))
    return Case("knight (libigl tutorial 405)", vertices, triangles, ids, pose)


def head_case():
    """Tutorial 401's head: group 0 fixed, group 1 down by 50, group 2 forward by 25."""
    vertices, triangles = real_mesh("decimated-max.obj")
    ids = read_dmat(REAL / "decimated-max-selection.dmat")
    pose = translations(None, (0.0, -50.0, 0.0), (0.0, 0.0, 25.0))
    return Case("head (libigl tutorial 401)", vertices, triangles, ids, pose)


def _armadillo_feet(vertices):
    low, high = vertices[:, 1].min(), vertices[:, 1].max()
    return vertices[:, 1] < low + 0.04 * (high - low)


def armadillo_hand_case():
    """The armadillo, feet fixed, its left hand (the lowest x) pulled up by 18% of the diagonal."""
    vertices, triangles = real_mesh("armadillo.obj")
    size = diagonal(vertices)
    hand = surface_region(vertices, triangles, int(np.argmin(vertices[:, 0])), 0.06 * size)
    pose = translations((0.0, 0.18 * size, 0.0))[0]
    return grab_case("armadillo, hand pulled up", vertices, triangles, _armadillo_feet(vertices), hand, pose)


def armadillo_head_case():
    """The armadillo, feet fixed, its face grabbed and pulled sideways by 16% of the diagonal."""
    vertices, triangles = real_mesh("armadillo.obj")
    size = diagonal(vertices)
    face = surface_region(vertices, triangles, nearest_vertex(vertices, (0.0, 0.3, 0.35)), 0.08 * size)
    pose = translations((0.16 * size, 0.0, 0.0))[0]
    return grab_case("armadillo, head pulled sideways", vertices, triangles, _armadillo_feet(vertices), face, pose)


def end_grab_case(name, mesh, tip_radius, fixed_fraction, offset_axis, offset):
    """A course mesh held at the low end of its longest axis (``fixed_fraction`` of its length), the
    region within ``tip_radius`` diagonals of its far tip moved by ``offset`` diagonals along
    ``offset_axis`` (0: the axis after the longest one, 1: the shortest axis)."""
    vertices, triangles = course_mesh(mesh)
    size = diagonal(vertices)
    extent = np.ptp(vertices, axis=0)
    axis = int(np.argmax(extent))
    low, high = vertices[:, axis].min(), vertices[:, axis].max()
    held = vertices[:, axis] < low + fixed_fraction * (high - low)
    tip = surface_region(vertices, triangles, int(np.argmax(vertices[:, axis])), tip_radius * size)
    move = np.zeros(3)
    move[(axis + 1) % 3 if offset_axis == 0 else int(np.argmin(extent))] = offset * size
    return grab_case(name, vertices, triangles, held, tip, translations(move)[0])


def hand_finger_case():
    """The course's hand, wrist fixed, the tip of the longest finger pulled out of the palm's plane."""
    return end_grab_case("hand (course), fingertip pulled", "hand", 0.05, 0.08, 1, 0.15)


def armadillo_turn_case():
    """The armadillo, feet fixed, its right hand (the highest x) turned 90 degrees about the arm."""
    vertices, triangles = real_mesh("armadillo.obj")
    size = diagonal(vertices)
    seed = int(np.argmax(vertices[:, 0]))
    hand = surface_region(vertices, triangles, seed, 0.06 * size)
    centre = vertices[hand].mean(axis=0)
    pose = rotation_about(centre, (1.0, 0.0, 0.0), 90.0)
    return grab_case("armadillo, hand turned 90", vertices, triangles, _armadillo_feet(vertices), hand, pose)


def real_cases():
    """Return the real-mesh benchmark's scenes, in the order of its table."""
    return [
        knight_case(),
        head_case(),
        armadillo_hand_case(),
        armadillo_head_case(),
        hand_finger_case(),
        armadillo_turn_case(),
        *turned_in_place_cases(150, ("bunny", "cheburashka", "armadillo")),
    ]


def camel_case():
    """The course's camel head, its neck's cut fixed, the snout pulled down by 15% of the diagonal."""
    return end_grab_case("camel head (course), snout pulled", "camel_head", 0.07, 0.1, 0, -0.15)


def other_real_cases():
    """More real scenes of the same kinds, for the tests: other meshes, other regions, other pulls."""
    vertices, triangles = real_mesh("armadillo.obj")
    size = diagonal(vertices)
    ear = surface_region(vertices, triangles, int(np.argmax(vertices[:, 1])), 0.05 * size)
    knight_v, knight_f = real_mesh("decimated-knight.off")
    knight_ids = read_dmat(REAL / "decimated-knight-selection.dmat")
    return [
        camel_case(),
        grab_case(
            "armadillo, ear pulled forward",
            vertices,
            triangles,
            _armadillo_feet(vertices),
            ear,
            translations((0.0, 0.0, 0.15 * size))[0],
        ),
        Case(
            "knight, groups pulled apart",
            knight_v,
            knight_f,
            knight_ids,
            translations((0.0, 0.2, 0.0), (0.08, -0.05, 0.0), (-0.08, 0.0, -0.1)),
        ),
    ]


TURNED_IN_PLACE = {"bunny": "bunny.off", "cheburashka": "cheburashka.off", "armadillo": "armadillo.obj"}


def turned_in_place_cases(degrees=150, meshes=("bunny", "cheburashka"), subdivisions=0):
    """A handle turned in place, as an Empty rotated with R: one end of each mesh (of
    ``TURNED_IN_PLACE``; the extremes of the longest principal axis, regions a tenth of the box
    diagonal along the surface) held, the other turned by ``degrees`` about its centroid, across the
    line between the two. The start of the rigid steps matters most here. subdivisions: how often
    each triangle is split in four first (``igl.upsample``: the bunny once has 14k vertices, a mesh
    whose full result takes a tenth of a second or more, below the coarse path's 20k). A drag turns
    it as R does,
    through the angles (``Case.path``), not through the blend of the two matrices, which would
    shrink the handle on the way (to a quarter of its width halfway through 150 degrees).
    """
    cases = []
    for label in meshes:
        file_name = TURNED_IN_PLACE[label]
        vertices, triangles = real_mesh(file_name)
        for _ in range(subdivisions):
            vertices, triangles = (np.ascontiguousarray(array) for array in igl.upsample(vertices, triangles))
        centred = vertices - vertices.mean(axis=0)
        _, axes = np.linalg.eigh(centred.T @ centred)  # columns, the largest last
        along, across = centred @ axes[:, 2], axes[:, 1]
        radius = 0.1 * diagonal(vertices)
        held = surface_region(vertices, triangles, int(np.argmin(along)), radius)
        turned = surface_region(vertices, triangles, int(np.argmax(along)), radius)
        centre = vertices[turned].mean(axis=0)
        line = centre - vertices[held].mean(axis=0)
        line /= np.linalg.norm(line)
        side = across - (across @ line) * line
        axis = np.cross(line, side)
        pose = rotation_about(centre, axis, degrees)
        path = partial(_turned_by, centre, axis, degrees)
        size = f" ({round(len(vertices) / 1000)}k, subdivided)" if subdivisions else ""
        name = f"{label}{size}, one end turned {degrees} in place"
        cases.append(grab_case(name, vertices, triangles, held, turned, pose, path))
    return cases


def _turned_by(centre, axis, degrees, fraction):
    """Return the 4x4 turn by ``fraction`` of ``degrees`` about ``axis`` through ``centre``."""
    return rotation_about(centre, axis, fraction * degrees)
