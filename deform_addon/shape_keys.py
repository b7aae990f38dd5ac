"""Shape keys under a bound mesh: the Basis shows the stage written, every other key rides along.

Blender stores each key as absolute positions and shows the Basis plus each key's offset from its
relative key, so a key left as it was would cancel the deformation. Every write therefore carries
each other key from its rest (stored in a point attribute per key, ``KEY_REST_PREFIX`` and a
checksum of its name) to the deformed Basis, corner by corner (``core.corner_carry``: what Blender's
Mesh Cache modifier does in its Integrate mode). A key at rest is written exactly as stored.

A key that shows something else than what the last write put there (added, renamed, sculpted or
edited while the mesh was posed) is taken as the artist's: its rest becomes what it shows, carried
back from the Basis shown to the rest. A bound mesh whose keys were never written (bound before keys
rode along) holds every key's rest in the key itself; a write to a mesh without keys counts as one
that stored them all, so a key added later (posed or not) is the artist's.
"""

import logging
import zlib

import numpy as np

from . import mesh_data
from .core.corner_carry import CornerCarry

log = logging.getLogger(__name__)

#: The point attributes holding the rest of each shape key start with this.
KEY_REST_PREFIX = "detail_deform_key_"

#: session_uid of the mesh -> (what its carrier was built for: topology and rest, its CornerCarry).
_carriers = {}
#: session_uid of the mesh -> {key name: checksum of the positions last written into the key}: a key
#: that still holds them needs no check (after undo or a load the check recomputes them instead).
_written = {}


def rest_attribute(name):
    """Return the name of the point attribute that stores the rest of the shape key ``name``."""
    return f"{KEY_REST_PREFIX}{zlib.crc32(name.encode('utf-8')):08x}"


def other_keys(mesh):
    """Return the mesh's shape keys other than the reference key (the Basis), in order."""
    keys = mesh.shape_keys
    if keys is None:
        return []
    return [key for key in keys.key_blocks if key != keys.reference_key]


def write(ob, positions):
    """Write ``(n, 3)`` positions where ob's mesh shows them and carry every other shape key along.

    On a mesh without a stored rest shape (not bound) the keys are left as they are.
    """
    mesh = ob.data
    keys = other_keys(mesh)
    settings = ob.detail_deform
    if not keys and settings.is_bound and not settings.keys_stored:
        settings.keys_stored = True  # no key to hold its own rest: one added later (posed or not) is new
    rest = mesh_data.read_rest(mesh) if keys else None
    if rest is None or len(rest) != len(positions):
        _drop_rests_of_gone_keys(mesh, keys)
        mesh_data.write_positions(mesh, positions)
        return
    carrier = _carrier(mesh, rest)
    written = _written.setdefault(mesh.session_uid, {})
    shown = mesh_data.read_positions(mesh)
    shown_pose = None if np.array_equal(shown, rest) else carrier.pose(shown)
    positions = np.asarray(positions, dtype=np.float32)
    pose = None if np.array_equal(positions, rest) else carrier.pose(positions)
    for key in keys:
        current = mesh_data.read_key(key)
        key_rest = _stored_rest(mesh, key.name, current, shown_pose, written)
        if key_rest is None:
            back = shown_pose is not None and settings.keys_stored  # else the key holds its rest
            key_rest = shown_pose.carry_back(current).astype(np.float32) if back else current
            mesh_data.store_rest(mesh, key_rest, rest_attribute(key.name))
        carried = key_rest if pose is None else pose.carry(key_rest).astype(np.float32)
        if not np.isfinite(carried).all():  # never a NaN into a key: its offset, moved with its vertex
            carried = (key_rest - rest + positions).astype(np.float32)
        mesh_data.write_key(key, carried)
        written[key.name] = zlib.crc32(carried)
    if not settings.keys_stored:
        settings.keys_stored = True
    _drop_rests_of_gone_keys(mesh, keys)
    mesh_data.write_positions(mesh, positions)


def integrate_in_blender(mesh):
    """Return True if Blender's Mesh Cache Integrate mode carries the keys as ``write`` does.

    It does on every face with an area at rest; a face of zero area gives its vertices NaN there.
    """
    rest = mesh_data.read_rest(mesh)
    return rest is not None and _carrier(mesh, rest).n_flat_corners == 0


def transform_rests(mesh, change):
    """Apply the ``(4, 4)`` change of space to every stored key rest (Apply Scale, Set Origin).

    Blender's Apply transforms the keys themselves; they now show what was written in the new space.
    """
    _carriers.pop(mesh.session_uid, None)
    for key in other_keys(mesh):
        name = rest_attribute(key.name)
        stored = mesh_data.read_rest(mesh, name)
        if stored is not None:
            stored = stored.astype(np.float64) @ change[:3, :3].T + change[:3, 3]
            mesh_data.store_rest(mesh, stored, name)
    _written[mesh.session_uid] = {key.name: zlib.crc32(mesh_data.read_key(key)) for key in other_keys(mesh)}


def forget(mesh):
    """Drop every stored key rest of the mesh (Unbind, Apply): the keys keep what they show."""
    for attribute in [attribute.name for attribute in mesh.attributes if attribute.name.startswith(KEY_REST_PREFIX)]:
        mesh_data.drop_rest(mesh, attribute)
    _carriers.pop(mesh.session_uid, None)
    _written.pop(mesh.session_uid, None)


def forget_all():
    """Drop every carrier and checksum in memory (another file was loaded)."""
    _carriers.clear()
    _written.clear()


def _carrier(mesh, rest):
    """Return the ``CornerCarry`` of the mesh's faces at rest, kept in memory while they stay the same."""
    built_for = (mesh_data.topology_fingerprint(mesh), zlib.crc32(np.ascontiguousarray(rest)))
    entry = _carriers.get(mesh.session_uid)
    if entry is None or entry[0] != built_for:
        entry = (built_for, CornerCarry(*mesh_data.face_corners(mesh), rest))
        _carriers[mesh.session_uid] = entry
    return entry[1]


def _stored_rest(mesh, name, current, shown_pose, written):
    """Return the key's stored rest if the key shows what the last write put there, else None."""
    stored = mesh_data.read_rest(mesh, rest_attribute(name))
    if stored is None or len(stored) != len(current):
        return None
    if written.get(name) == zlib.crc32(current):
        return stored
    expected = stored if shown_pose is None else shown_pose.carry(stored).astype(np.float32)
    if np.array_equal(expected, current):
        return stored
    log.info("Detail Deform: the shape key %s of %s changed since the last write: it rides from there", name, mesh.name)
    return None


def _drop_rests_of_gone_keys(mesh, keys):
    """Remove the stored rests of keys that no longer exist (deleted or renamed)."""
    kept = {rest_attribute(key.name) for key in keys}
    for name in [a.name for a in mesh.attributes if a.name.startswith(KEY_REST_PREFIX) and a.name not in kept]:
        mesh_data.drop_rest(mesh, name)
