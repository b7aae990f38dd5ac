"""ASCII OFF (also COFF, NOFF, STOFF): a header line, the counts, one vertex a line, one polygon a line."""

import re

import numpy as np

from ..text_files import TextLines, decode_text, shown_token
from .polygons import checked_triangles, checked_vertices, ragged_indices

_OFF_KEYWORD = re.compile(r"(ST)?C?N?OFF")


def read(data, fail):
    """Return ``(V, F)`` of an OFF file's bytes; ``fail(detail)`` makes the error naming the file."""
    lines = TextLines(decode_text(data, fail), fail)
    if len(lines) == 0:
        raise fail("it is empty")
    keyword = lines.tokens[0]
    if not _OFF_KEYWORD.fullmatch(keyword):
        raise fail(f"it does not start with 'OFF' (it starts with {shown_token(keyword)})")
    if lines.width[0] > 1 and lines.tokens[1].upper() == "BINARY":
        raise fail("it is a binary OFF file; only ASCII OFF is supported")
    counts_line = 0 if lines.width[0] > 1 else 1  # the counts may follow "OFF" on its own line
    if counts_line >= len(lines):
        raise fail("it has no vertex and face counts after 'OFF'")
    first_count = lines.first[counts_line] + 1 - counts_line
    if not 2 <= lines.first[counts_line] + lines.width[counts_line] - first_count <= 3:
        raise fail(f"line {lines.number[counts_line]} should hold the vertex, face and edge counts")
    n_vertices, n_faces = lines.numbers(first_count + np.arange(2), np.int64, "a count").tolist()
    if n_vertices <= 0:
        raise fail("it has no vertices")
    if n_faces <= 0:
        raise fail("it has no faces")
    # The counts are checked against the lines first: a header may claim more than memory holds.
    first_vertex, first_face = counts_line + 1, counts_line + 1 + n_vertices
    for what, first, count in (("vertices", first_vertex, n_vertices), ("faces", first_face, n_faces)):
        if len(lines) < first + count:
            found = max(len(lines) - first, 0)
            raise fail(f"it is truncated, the header announces {count} {what} but only {found} follow")
    vertex_lines = np.arange(first_vertex, first_face)
    face_lines = np.arange(first_face, first_face + n_faces)

    xyz = lines.numbers(lines.columns(vertex_lines, 3, "a vertex (x y z)"), np.float64, "a coordinate")
    vertices = checked_vertices(xyz, lines.place(vertex_lines), fail)
    sizes = lines.numbers(lines.first[face_lines], np.int64, "a corner count")
    short = lines.width[face_lines] < sizes + 1
    if short.any():
        line = face_lines[np.argmax(short)]
        raise fail(f"line {lines.number[line]} announces {sizes[np.argmax(short)]} corners but lists fewer")
    corner_tokens = ragged_indices(lines.first[face_lines] + 1, np.maximum(sizes, 0))
    corners = lines.numbers(corner_tokens, np.int64, "a vertex index")
    return vertices, checked_triangles(corners, sizes, n_vertices, lines.place(face_lines), fail)
