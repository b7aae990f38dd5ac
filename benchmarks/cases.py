"""Benchmark cases: the survey's scenarios, bumpy grids and the subdivided hand (speed), and
generated bends and twists of bumpy tubes (quality).

Every case is a ``Case``: a rest mesh, handle ids and the handles' pose, all bpy-free, so the core
benchmark, the Blender benchmarks and the tests measure the same thing.
"""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from scripts.survey import COURSE, SCENARIOS

from .meshes import bumpy_grid, lift_transforms, strip_handles


@dataclass
class Case:
    """A mesh with handles: vertices ``(n, 3)``, triangles ``(m, 3)``, handle ids ``(n,)`` (-1 free,
    0 fixed) and the full pose ``(H, 4, 4)`` in the mesh's space; moves interpolate from identity
    towards it, or follow ``path`` where one is given (a fraction -> ``(H, 4, 4)``, the pose at 1)."""

    mesh: str
    vertices: np.ndarray
    triangles: np.ndarray
    handle_ids: np.ndarray
    pose: np.ndarray
    path: Callable[[float], np.ndarray] | None = None

    @property
    def n_vertices(self):
        return len(self.vertices)

    @property
    def n_handles(self):
        return len(self.pose)

    def transforms(self, fraction):
        """Return the ``(H, 4, 4)`` handle motions a fraction of the way from identity to the pose."""
        if self.path is not None:
            return self.path(fraction)
        identity = np.eye(4)
        return identity + fraction * (self.pose - identity)

    def targets(self, transforms, handle):
        """Return where the vertices of ``handle`` must go under ``transforms``, ``(k, 3)``."""
        points = self.vertices[self.handle_ids == handle]
        return points @ transforms[handle, :3, :3].T + transforms[handle, :3, 3]

    def all_targets(self):
        """Return ``(every handle vertex (k,), its target under the pose (k, 3))``."""
        handles = np.flatnonzero(self.handle_ids >= 0)
        T = self.pose[self.handle_ids[handles]]
        return handles, np.einsum("kab,kb->ka", T[:, :3, :3], self.vertices[handles]) + T[:, :3, 3]


_mesh_cache = {}


def course_mesh(name):
    """Return ``(V, F)`` of the course mesh ``data/course/<name>.off`` (read once)."""
    from deform_addon.core import read_mesh

    if name not in _mesh_cache:
        _mesh_cache[name] = read_mesh(COURSE / f"{name}.off")
    return _mesh_cache[name]


def survey_case(name):
    """The deformation survey's scenario ``name`` (bar, cactus, cylinder, plane): its course mesh,
    .sel handles (0 fixed, 1 moved) and .def pose."""
    from deform_addon.core import read_def, read_sel
    from deform_addon.core.handle_files import survey_handles, survey_transforms

    scenario = SCENARIOS[name]
    vertices, triangles = course_mesh(scenario.mesh)
    ids = survey_handles(read_sel(scenario.sel_path, len(vertices)))
    pose = survey_transforms(ids, read_def(scenario.def_path))
    return Case(f"{scenario.mesh} (course, survey handles)", vertices, triangles, ids, pose)


# ------------------------------------------------------------------------------ the speed cases
#: The course's bumpy plane stands in for this size.
PLANE_SIZE = 40000


_subdivided = {}


def ball_handles(vertices, n_handles):
    """Handle 0: the lowest 8% along the longest box axis (fixed); the others: balls around points
    chosen farthest from every handle so far, each of radius 6% of the box diagonal."""
    from scipy.spatial import cKDTree

    low, high = vertices.min(axis=0), vertices.max(axis=0)
    axis = int(np.argmax(high - low))
    ids = np.full(len(vertices), -1, dtype=np.int64)
    ids[vertices[:, axis] < low[axis] + 0.08 * (high - low)[axis]] = 0
    radius = 0.06 * float(np.linalg.norm(high - low))
    distance, _ = cKDTree(vertices[ids == 0]).query(vertices)
    for h in range(1, n_handles):
        seed = vertices[int(np.argmax(distance))]
        offsets = np.linalg.norm(vertices - seed, axis=1)
        ids[(offsets < radius) & (ids < 0)] = h
        distance = np.minimum(distance, offsets)
    return ids


def hand_case(n_handles):
    """The course's hand, subdivided twice (229k vertices); wrist fixed, tips bent and lifted."""
    import igl

    key = "hand x2"
    if key not in _subdivided:
        vertices, triangles = course_mesh("hand")
        _subdivided[key] = igl.upsample(vertices, triangles, 2)
    vertices, triangles = _subdivided[key]
    ids = ball_handles(vertices, n_handles)
    extent = float(np.ptp(vertices, axis=0).max())
    centre = vertices[ids == 0].mean(axis=0)
    shift, back = np.eye(4), np.eye(4)
    shift[:3, 3], back[:3, 3] = centre, -centre
    pose = shift @ lift_transforms(n_handles, height=0.2 * extent) @ back
    pose[0] = np.eye(4)
    return Case("hand (course, subdivided x2)", vertices, triangles, ids, pose)


def build_case(token, n_handles):
    """Return the Case for a ``--sizes`` token and a handle count."""
    if token == "hand":
        return hand_case(n_handles)
    size = int(token)
    if size == PLANE_SIZE:
        if n_handles == 2:
            return survey_case("plane")
        vertices, triangles = course_mesh("bumpy_plane")
        mesh = "bumpy_plane (course, strip handles)"
    else:
        vertices, triangles = bumpy_grid(size)
        mesh = "bumpy grid"
    return Case(mesh, vertices, triangles, strip_handles(vertices, n_handles), lift_transforms(n_handles))


def move_fractions(count):
    """The fractions of the pose of ``count`` successive moves (all different, ending at the pose)."""
    return np.linspace(0.4, 1.0, count) if count > 1 else np.ones(1)


# ---------------------------------------------------------------------------- the quality cases
def bumpy_tube(radius=1.0, length=8.0, around=64, bump=0.06, bumps=(9, 7)):
    """Return ``(V (n, 3), F (m, 3))``: an open tube along z from 0 to length, with bumps on it.

    around: vertices per ring (rings are as far apart as the ring's edges are long); bump: the bumps'
    height as a fraction of the radius; bumps: their count around and along.
    """
    spacing = 2 * np.pi * radius / around
    rings = max(int(round(length / spacing)) + 1, 3)
    angle = np.linspace(0.0, 2 * np.pi, around, endpoint=False)
    z = np.linspace(0.0, length, rings)
    a, zz = np.meshgrid(angle, z)
    r = radius * (1.0 + bump * np.sin(bumps[0] * a) ** 2 * np.sin(bumps[1] * np.pi * zz / length) ** 2)
    vertices = np.stack([r * np.cos(a), r * np.sin(a), zz], axis=-1).reshape(-1, 3)
    index = np.arange(rings * around).reshape(rings, around)
    p, q = index[:-1], np.roll(index[:-1], -1, axis=1)
    s, t = index[1:], np.roll(index[1:], -1, axis=1)
    triangles = np.concatenate([np.stack([p, q, t], -1).reshape(-1, 3), np.stack([p, t, s], -1).reshape(-1, 3)])
    return vertices, triangles


def end_handles(vertices, fraction=0.08):
    """Return ``(n,)`` ids: 0 for the lowest ``fraction`` of the tube's length, 1 for the highest."""
    z = vertices[:, 2]
    low, high = z.min(), z.max()
    ids = np.full(len(vertices), -1, dtype=np.int64)
    ids[z <= low + fraction * (high - low)] = 0
    ids[z >= high - fraction * (high - low)] = 1
    return ids


def rotation_about(point, axis, degrees):
    """Return the ``(4, 4)`` rotation by ``degrees`` about the line through ``point`` along ``axis``."""
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    theta = np.radians(degrees)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    rotation = np.eye(3) + np.sin(theta) * k + (1 - np.cos(theta)) * k @ k
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = np.asarray(point) - rotation @ np.asarray(point)
    return T


def tube_scene(name, kind, degrees, radius=1.0, length=8.0, around=64, bump=0.06):
    """A bumpy tube whose bottom is held and whose top turns by ``degrees``.

    kind: ``"bend"`` (the top rotated about its own centre, about x), ``"arc"`` (the top moved and
    turned as a circular arc of the tube's length would put it) or ``"twist"`` (about the tube's axis).
    """
    vertices, triangles = bumpy_tube(radius, length, around, bump)
    ids = end_handles(vertices)
    top = vertices[ids == 1].mean(axis=0)
    if kind == "bend":
        T = rotation_about(top, (1, 0, 0), degrees)
    elif kind == "twist":
        T = rotation_about(top, (0, 0, 1), degrees)
    elif kind == "arc":
        bottom = vertices[ids == 0].mean(axis=0)
        span, theta = top[2] - bottom[2], np.radians(degrees)
        arc_end = bottom + span / theta * np.array([0.0, 1.0 - np.cos(theta), np.sin(theta)])
        T = rotation_about(top, (-1, 0, 0), degrees)
        T[:3, 3] += arc_end - top
    else:
        raise ValueError(f"Unknown kind {kind!r}")
    return Case(name, vertices, triangles, ids, np.stack([np.eye(4), T]))


def quality_cases():
    """Return the quality benchmark's cases, in the order of its table."""
    return [
        *(survey_case(name) for name in SCENARIOS),
        tube_scene("bumpy tube bent 90", "bend", 90),
        tube_scene("bumpy tube bent 150", "bend", 150),
        tube_scene("bumpy tube twisted 180", "twist", 180),
        tube_scene("thin tube (25 radii) bent 70", "bend", 70, length=25.0, around=24),
    ]


def other_cases():
    """Cases of the same kinds that the table does not list (the tests use them, against tuning)."""
    return [
        tube_scene("bumpy tube bent 120", "bend", 120, radius=0.5, length=5.0, around=48, bump=0.08),
        tube_scene("bumpy tube arc 90", "arc", 90, length=10.0, around=48),
        tube_scene("bumpy tube twisted 135", "twist", 135, length=6.0, around=56),
        tube_scene("thin tube (30 radii) arc 60", "arc", 60, length=30.0, around=20),
    ]
