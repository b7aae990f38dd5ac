"""Wavefront OBJ: the ``v`` and ``f`` lines (texture and normal indices ignored, negative indices counted back)."""

import re

import numpy as np

from ..text_files import TextLines, decode_text, parse_numbers
from .polygons import checked_triangles, checked_vertices, ragged_indices


def read(data, fail):
    """Return ``(V, F)`` of an OBJ file's bytes; ``fail(detail)`` makes the error naming the file."""
    lines = TextLines(decode_text(data, fail).replace("\\\n", " "), fail)
    if len(lines) == 0:
        raise fail("it is empty")
    keyword = lines.tokens[lines.first]
    vertex_lines = np.flatnonzero(keyword == "v")
    face_lines = np.flatnonzero(keyword == "f")
    if len(vertex_lines) == 0:
        raise fail("it has no vertex ('v') lines")
    if len(face_lines) == 0:
        raise fail("it has no face ('f') lines")

    xyz_tokens = lines.columns(vertex_lines, 4, "a vertex (v x y z)")[:, 1:]
    vertices = checked_vertices(lines.numbers(xyz_tokens, np.float64, "a coordinate"), lines.place(vertex_lines), fail)
    sizes = lines.width[face_lines] - 1
    corner_tokens = ragged_indices(lines.first[face_lines] + 1, sizes)
    # "i", "i/t", "i//n", "i/t/n": the vertex index is what precedes the first slash.
    corner_texts = lines.tokens[corner_tokens]
    heads = re.sub(r"/[^ ]*", "", " ".join(corner_texts)).split(" ") if len(corner_texts) else []
    line_numbers = lines.token_line[corner_tokens]
    written = parse_numbers(np.array(heads, dtype=object), line_numbers, np.int64, "a vertex index", fail, corner_texts)
    # Indices count from 1; a negative one counts back from the last vertex defined above the face.
    vertices_above = np.repeat(np.cumsum(keyword == "v")[face_lines], sizes)
    corners = np.where(written > 0, written - 1, written + vertices_above)
    corners[written == 0] = -1
    place = lines.place(face_lines)
    return vertices, checked_triangles(corners, sizes, len(vertices), place, fail, written=written, first_number=1)
