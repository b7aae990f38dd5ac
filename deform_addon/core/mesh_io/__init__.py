"""Mesh files: read and write OFF, OBJ and PLY as ``(n, 3)`` float64 vertices and ``(m, 3)`` int64 triangles.

The format follows the extension, in any case: ``.off`` (ASCII OFF, also COFF/NOFF/STOFF), ``.obj``
(``v`` and ``f`` lines) and ``.ply`` (ascii, binary_little_endian or binary_big_endian; written as ascii).
Polygons are split into fans of triangles. Writers keep the vertex order and write each coordinate as
its shortest exact decimal (``repr``), so a vertex that did not move reads back bit-identical.

Every problem with a file is a ``ValueError`` with one sentence that names the file. One module a
format (``off``, ``obj``, ``ply``), the faces' checks in ``polygons``, the text reading they share with
the handle files in ``..text_files``; this module picks the format and writes.
"""

from pathlib import Path

from ..text_files import errors_naming_file, read_file_bytes, reading_error
from ..validation import check_mesh
from . import obj, off, ply

#: The mesh formats, by extension (lower case).
MESH_FORMATS = (".off", ".obj", ".ply")

_READERS = {".off": off.read, ".obj": obj.read, ".ply": ply.read}


def mesh_format(path):
    """Return the lower-case extension of a mesh path (one of ``MESH_FORMATS``); else a ``ValueError``."""
    extension = Path(path).suffix.lower()
    if extension not in MESH_FORMATS:
        shown = f"the unknown extension '{Path(path).suffix}'" if extension else "no extension"
        raise ValueError(f"The mesh file '{path}' has {shown}; use .off, .obj or .ply.")
    return extension


def read_mesh(path):
    """Read an OFF, OBJ or PLY mesh: ``(V (n, 3) float64, F (m, 3) int64)``, polygons split into fans.

    Raises ``ValueError`` naming the file for an unknown extension, a missing, empty, truncated or
    unreadable file, a non-numeric value, a NaN or infinite coordinate, or a face index out of range.
    """
    reader = _READERS[mesh_format(path)]
    return reader(read_file_bytes(path, "mesh"), reading_error("mesh", path))


def write_mesh(path, vertices, triangles):
    """Write ``(n, 3)`` vertices and ``(m, 3)`` triangles as OFF, OBJ or ascii PLY, by extension.

    The vertex order is kept and coordinates are written exactly, so reading the file gives the same
    float64 values. Raises ``ValueError`` naming the file for bad arrays or a file that cannot be written.
    """
    extension = mesh_format(path)
    with errors_naming_file("mesh", path):
        V, F = check_mesh(vertices, triangles)
        if extension == ".off":
            header, vertex_prefix, face_prefix, first_index = f"OFF\n{len(V)} {len(F)} 0\n", "", "3 ", 0
        elif extension == ".obj":
            header, vertex_prefix, face_prefix, first_index = "", "v ", "f ", 1
        else:
            header = (
                f"ply\nformat ascii 1.0\nelement vertex {len(V)}\nproperty double x\nproperty double y\n"
                f"property double z\nelement face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n"
            )
            vertex_prefix, face_prefix, first_index = "", "3 ", 0
        text = "".join(
            [
                header,
                (f"{vertex_prefix}%r %r %r\n" * len(V)) % tuple(V.ravel().tolist()),
                (f"{face_prefix}%d %d %d\n" * len(F)) % tuple((F + first_index).ravel().tolist()),
            ]
        )
        with open(path, "w", encoding="ascii", newline="\n") as file:
            file.write(text)
