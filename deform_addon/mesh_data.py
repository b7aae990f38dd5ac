"""Reading and writing a Blender mesh as numpy arrays, without a per-vertex Python loop.

Positions are ``(n, 3)`` float32 (what Blender stores); triangles ``(m, 3)`` int from
``mesh.loop_triangles`` so quads and n-gons work. The rest shape S lives in a float-vector point
attribute, so it is saved with the file, survives undo, and is never overwritten by a result.
"""

import zlib

import numpy as np

#: The point attribute that holds the rest shape S of a bound mesh.
REST_ATTRIBUTE = "detail_deform_rest"
#: True at every vertex the rest shape was stored for. A vertex made in Edit Mode since, or joined
#: from a mesh that had no rest (Ctrl+J), takes the attributes' default, False, and its zero rest.
REST_KEPT_ATTRIBUTE = "detail_deform_rest_kept"


def shown_key(mesh):
    """Return the shape key whose positions show in the mesh (the basis), or None without keys."""
    keys = mesh.shape_keys
    return keys.reference_key if keys is not None and len(keys.key_blocks) else None


def read_positions(mesh):
    """Return the ``(n, 3)`` float32 positions that show: the basis key's with shape keys, else the mesh's."""
    positions = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    key = shown_key(mesh)
    if key is not None:
        key.data.foreach_get("co", positions)
    else:
        mesh.attributes["position"].data.foreach_get("vector", positions)
    return positions.reshape(-1, 3)


def read_positions_at(mesh, indices):
    """Return the ``(k, 3)`` float64 positions that show at a few vertices (a Python loop over them)."""
    key = shown_key(mesh)
    points = key.data if key is not None else mesh.vertices
    return np.array([points[int(i)].co for i in indices], dtype=np.float64).reshape(-1, 3)


def write_positions(mesh, positions):
    """Write ``(n, 3)`` positions where they show (the basis key too, with shape keys); tag the update."""
    flat = np.ascontiguousarray(positions, dtype=np.float32).ravel()
    mesh.attributes["position"].data.foreach_set("vector", flat)
    key = shown_key(mesh)
    if key is not None:
        key.data.foreach_set("co", flat)
    mesh.update()


def face_corners(mesh):
    """Return ``(face starts (f,), corner vertices (c,))`` int32: each face's first corner, each corner's vertex."""
    starts = np.empty(len(mesh.polygons), dtype=np.int32)
    mesh.polygons.foreach_get("loop_start", starts)
    return starts, _corner_vertices(mesh, np.empty(len(mesh.loops), dtype=np.int32))


def read_key(key):
    """Return the ``(n, 3)`` float32 positions a shape key stores."""
    positions = np.empty(len(key.data) * 3, dtype=np.float32)
    key.data.foreach_get("co", positions)
    return positions.reshape(-1, 3)


def write_key(key, positions):
    """Store ``(n, 3)`` positions in a shape key (the mesh's ``update`` shows them)."""
    key.data.foreach_set("co", np.ascontiguousarray(positions, dtype=np.float32).ravel())


def read_triangles(mesh, positions=None):
    """Return the ``(m, 3)`` int64 vertex indices of the loop triangles Blender makes of the mesh's faces.

    positions: ``(n, 3)`` where to split them (Blender splits a quad along the diagonal that suits
    its shape, so a posed mesh can split differently from its rest); the mesh's own when None. Other
    positions are split on a scratch mesh of the same faces, removed afterwards.
    """
    if positions is None or np.array_equal(positions, read_positions(mesh)):
        return _loop_triangles(mesh)
    import bpy  # here, not at the top: the scripts read this module before Blender starts

    starts, corners = face_corners(mesh)
    scratch = bpy.data.meshes.new(f"{mesh.name} (Detail Deform triangles)")
    try:
        scratch.vertices.add(len(positions))
        scratch.vertices.foreach_set("co", np.ascontiguousarray(positions, dtype=np.float32).ravel())
        scratch.loops.add(len(corners))
        scratch.loops.foreach_set("vertex_index", corners)
        scratch.polygons.add(len(starts))
        scratch.polygons.foreach_set("loop_start", starts)
        return _loop_triangles(scratch)
    finally:
        bpy.data.meshes.remove(scratch)


def _loop_triangles(mesh):
    mesh.calc_loop_triangles()
    corners = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int32)
    mesh.loop_triangles.foreach_get("vertices", corners)
    return corners.reshape(-1, 3).astype(np.int64)


class Topology:
    """What the topology check compares: the vertex and face counts and every corner's vertex.

    Reads the corner-vertex attribute in one bulk copy (much cheaper than reading ``mesh.loops``), so
    every update can afford it.
    """

    def __init__(self, mesh):
        self.corners = _corner_vertices(mesh, np.empty(len(mesh.loops), dtype=np.int32))
        self.counts = (len(mesh.vertices), len(mesh.polygons))
        self._scratch = None  # where ``same_as`` reads a mesh's corners, kept between calls

    def fingerprint(self):
        """Return a short text that changes when a count or any corner's vertex changes (for the file)."""
        n_vertices, n_faces = self.counts
        return f"{n_vertices}:{n_faces}:{len(self.corners)}:{zlib.crc32(self.corners):08x}"

    def same_as(self, mesh):
        """Return True if the mesh has exactly these counts and corners (a comparison: cheaper than the checksum).

        The corners are read into a buffer kept for the next call: a fresh one on every update cost
        as much again as the comparison, in page faults.
        """
        if (len(mesh.vertices), len(mesh.polygons)) != self.counts or len(mesh.loops) != len(self.corners):
            return False
        if self._scratch is None:
            self._scratch = np.empty_like(self.corners)
        return np.array_equal(_corner_vertices(mesh, self._scratch), self.corners)


def _corner_vertices(mesh, out):
    """Read the ``(loops,)`` vertex index of every face corner into the int32 array ``out``; return it."""
    corner_vert = mesh.attributes.get(".corner_vert")
    if corner_vert is not None:
        corner_vert.data.foreach_get("value", out)
    else:  # pragma: no cover - Blender versions that do not expose the attribute
        mesh.loops.foreach_get("vertex_index", out)
    return out


def topology_fingerprint(mesh):
    """Return ``Topology(mesh).fingerprint()``."""
    return Topology(mesh).fingerprint()


def read_rest(mesh, name=REST_ATTRIBUTE, fill=True):
    """Return the stored ``(n, 3)`` float32 rest shape (attribute ``name``), or None when the mesh holds none.

    fill: the rest shape's vertices that have none stored (``unstored_vertices``) take where they
    are now (else they keep the attribute's value, to be carried along as it is).
    """
    attribute = mesh.attributes.get(name)
    if attribute is None or attribute.domain != "POINT" or attribute.data_type != "FLOAT_VECTOR":
        return None
    rest = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    attribute.data.foreach_get("vector", rest)
    rest = rest.reshape(-1, 3)
    unstored = unstored_vertices(mesh) if fill and name == REST_ATTRIBUTE else None
    if unstored is not None and unstored.any():
        rest[unstored] = read_positions(mesh)[unstored]
    return rest


def unstored_vertices(mesh):
    """Return the ``(n,)`` bool mask of the vertices the stored rest shape holds no place for, or
    None where the mesh keeps no such record (stored before 0.3.8: every vertex counts as stored)."""
    attribute = mesh.attributes.get(REST_KEPT_ATTRIBUTE)
    if attribute is None or attribute.domain != "POINT" or attribute.data_type != "BOOLEAN":
        return None
    kept = np.empty(len(mesh.vertices), dtype=bool)
    attribute.data.foreach_get("value", kept)
    return ~kept


def store_rest(mesh, positions, name=REST_ATTRIBUTE, unstored=None):
    """Store ``(n, 3)`` positions as the rest shape attribute ``name`` (replacing any stored one).

    unstored: for the rest shape, the ``(n,)`` bool mask of vertices still without one (carried
    along by a change of space), else every vertex counts as stored.
    """
    drop_rest(mesh, name)
    attribute = mesh.attributes.new(name, "FLOAT_VECTOR", "POINT")
    attribute.data.foreach_set("vector", np.ascontiguousarray(positions, dtype=np.float32).ravel())
    if name == REST_ATTRIBUTE:
        kept = np.ones(len(mesh.vertices), dtype=bool) if unstored is None else ~np.asarray(unstored)
        mesh.attributes.new(REST_KEPT_ATTRIBUTE, "BOOLEAN", "POINT").data.foreach_set("value", kept)


def drop_rest(mesh, name=REST_ATTRIBUTE):
    """Remove the rest shape attribute ``name`` (and for the rest shape, its record of vertices), if any."""
    for dropped in (name, REST_KEPT_ATTRIBUTE) if name == REST_ATTRIBUTE else (name,):
        attribute = mesh.attributes.get(dropped)
        if attribute is not None:
            mesh.attributes.remove(attribute)


def group_weights(ob, group_names):
    """Return ``(len(group_names), n)`` float32 weights of the named vertex groups (0 where absent).

    A name that is no vertex group of ``ob`` gives a row of zeros. This holds the add-on's only
    per-vertex loop: Blender has no bulk read of vertex group weights, and only Bind reads them.
    """
    groups = [ob.vertex_groups.get(name) if name else None for name in group_names]
    wanted = {group.index for group in groups if group is not None}
    weights = np.zeros((len(group_names), len(ob.data.vertices)), dtype=np.float32)
    vertices = ob.data.vertices  # enumerate, not v.index: one lookup less a vertex, half the time
    entries = [(g.group, i, g.weight) for i, v in enumerate(vertices) for g in v.groups if g.group in wanted]
    if not entries:
        return weights
    table = np.array(entries, dtype=np.float64)
    for row, group in enumerate(groups):
        if group is not None:
            mine = table[:, 0] == group.index
            weights[row, table[mine, 1].astype(np.int64)] = table[mine, 2]
    return weights
