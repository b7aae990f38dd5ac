"""Mesh files: read and write OFF, OBJ and PLY as ``(n, 3)`` float64 vertices and ``(m, 3)`` int64 triangles.

The format follows the extension, in any case: ``.off`` (ASCII OFF, also COFF/NOFF/STOFF), ``.obj``
(``v`` and ``f`` lines) and ``.ply`` (ascii, binary_little_endian or binary_big_endian; written as ascii).
Polygons are split into fans of triangles. Writers keep the vertex order and write each coordinate as
its shortest exact decimal (``repr``), so a vertex that did not move reads back bit-identical.

Every problem with a file is a ``ValueError`` with one sentence that names the file. Face indices are
checked here, before libigl sees them (libigl does not bounds-check and crashes on a bad index).

The text helpers at the top (``TextLines`` and friends) are shared with ``handle_files``.
"""

import re
import struct
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .validation import check_mesh

#: The mesh formats, by extension (lower case).
MESH_FORMATS = (".off", ".obj", ".ply")

# ------------------------------------------------------------------------------------ text helpers
_LINE_BREAK = "\x01"  # stands for "\n" among the tokens; whitespace never splits it
_COMMENT = re.compile(r"#[^\n]*")


def reading_error(kind, path):
    """Return ``fail(detail) -> ValueError`` for problems in the file ``path`` holding ``kind``."""
    return lambda detail: ValueError(f"Cannot read {kind} '{path}': {detail.rstrip('.')}.")


@contextmanager
def errors_naming_file(kind, path):
    """Re-raise a ``ValueError`` or ``OSError`` from writing ``path`` as one ``ValueError`` naming it."""
    try:
        yield
    except OSError as error:
        raise ValueError(f"Cannot write {kind} '{path}': {_sentence_tail(error.strerror or str(error))}.") from None
    except ValueError as error:
        raise ValueError(f"Cannot write {kind} '{path}': {_sentence_tail(str(error))}.") from None


def _sentence_tail(message):
    """``message`` to follow a colon: no final full stop, first letter in lower case unless an acronym's."""
    message = message.rstrip(".")
    if len(message) > 1 and message[1].islower():
        return message[0].lower() + message[1:]
    return message


def read_file_bytes(path, kind):
    """Return the bytes of ``path``; a missing or unreadable file is a ``ValueError`` naming it."""
    fail = reading_error(kind, path)
    try:
        return Path(path).read_bytes()
    except FileNotFoundError:
        raise fail("there is no such file") from None
    except IsADirectoryError:
        raise fail("it is a directory, not a file") from None
    except OSError as error:
        raise fail(_sentence_tail(error.strerror or str(error))) from None


def decode_text(data, fail):
    """Return ``data`` (bytes) as text with ``#`` comments removed; binary data is a ``ValueError``."""
    if b"\0" in data:
        raise fail("it holds binary data, not text")
    text = data.decode("utf-8", errors="replace").removeprefix("\ufeff")
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    return _COMMENT.sub("", text) if "#" in text else text


class TextLines:
    """The whitespace-separated tokens of a text, with the line each comes from.

    tokens: ``(k,)`` object array of str, every token in order; token_line: ``(k,)`` int, the 1-based
    line of each token. Per non-blank line (``L`` of them): ``first`` ``(L,)``, the index of its first
    token, ``width`` ``(L,)``, its number of tokens, and ``number`` ``(L,)``, its 1-based line number.
    """

    def __init__(self, text, fail):
        self.fail = fail
        pieces = np.array(text.replace("\n", f" {_LINE_BREAK} ").split(), dtype=object)
        is_break = pieces == _LINE_BREAK
        line_of_piece = np.cumsum(is_break) + 1
        self.tokens = pieces[~is_break]
        self.token_line = line_of_piece[~is_break]
        starts_line = np.ones(len(self.tokens), dtype=bool)
        starts_line[1:] = self.token_line[1:] != self.token_line[:-1]
        self.first = np.flatnonzero(starts_line)
        self.width = np.diff(np.append(self.first, len(self.tokens)))
        self.number = self.token_line[self.first]

    def __len__(self):
        """The number of non-blank lines."""
        return len(self.first)

    def numbers(self, index, dtype, expected):
        """Return ``tokens[index]`` as numbers of ``dtype`` (same shape as ``index``).

        expected: what a token should be, for the message, e.g. ``"a coordinate"``.
        """
        return parse_numbers(self.tokens[index], self.token_line[index], dtype, expected, self.fail)

    def columns(self, lines, n_columns, what):
        """Return the token indices ``(len(lines), n_columns)`` of the first columns of ``lines``.

        lines: ``(r,)`` int, indices of non-blank lines; each must have at least ``n_columns`` tokens.
        """
        short = self.width[lines] < n_columns
        if short.any():
            raise self.fail(f"line {self.number[lines[np.argmax(short)]]} has too few values for {what}")
        return self.first[lines][:, None] + np.arange(n_columns)

    def place(self, lines):
        """Return ``place(i) -> "line N"``, naming the i-th of ``lines`` (``(r,)`` int) in messages."""
        return lambda i: f"line {self.number[lines[i]]}"


def parse_numbers(strings, line_numbers, dtype, expected, fail, shown=None):
    """Return the object array of str ``strings`` as numbers of ``dtype``, same shape.

    line_numbers: the line of each string, same shape, for the message about the first bad one;
    shown: what to quote for each string in that message (``strings`` when None).
    """
    try:
        return strings.astype(dtype)
    except (ValueError, OverflowError):
        convert = int if np.issubdtype(dtype, np.integer) else float
        quoted = strings if shown is None else shown
        for string, line, original in zip(strings.ravel(), np.ravel(line_numbers), np.ravel(quoted), strict=True):
            try:
                convert(string)
            except (ValueError, OverflowError):
                raise fail(f"line {line} has {_shown(original)} where {expected} is expected") from None
        raise fail(f"it has a value too large for {expected}") from None


def _shown(token):
    """A token for a message: quoted, and cut short when it is long."""
    return repr(token if len(token) <= 24 else token[:24] + "...")


# ------------------------------------------------------------------------------------- faces
def ragged_indices(starts, lengths):
    """Return the concatenation of ``arange(s, s + l)`` for each start and length, as one int array."""
    starts, lengths = np.asarray(starts, dtype=np.int64), np.asarray(lengths, dtype=np.int64)
    run_start = np.cumsum(lengths) - lengths
    return np.repeat(starts - run_start, lengths) + np.arange(int(lengths.sum()))


def fan_triangulate(corners, sizes):
    """Split polygons into triangle fans: ``(c,)`` corner vertex ids, ``(p,)`` sizes (>= 3) -> ``(m, 3)``.

    Polygon ``(a, b, c, d, ...)`` gives ``(a, b, c), (a, c, d), ...``; triangles pass unchanged.
    """
    if (sizes == 3).all():
        return corners.reshape(-1, 3)
    polygon_start = np.cumsum(sizes) - sizes
    n_triangles = sizes - 2
    apex = np.repeat(polygon_start, n_triangles)
    second = apex + 1 + np.arange(int(n_triangles.sum())) - np.repeat(np.cumsum(n_triangles) - n_triangles, n_triangles)
    return np.stack([corners[apex], corners[second], corners[second + 1]], axis=1)


def _triangles(corners, sizes, n_vertices, place, fail, written=None, first_number=0):
    """Check polygon corners and return them as ``(m, 3)`` int64 triangles.

    corners: ``(c,)`` int, 0-based vertex ids; sizes: ``(p,)`` int, corners per polygon;
    place: ``place(p) -> str`` names polygon ``p`` for a message (e.g. ``"line 12"``); written: the
    indices as the file wrote them (``corners`` when None), numbered from ``first_number``.
    """
    small = sizes < 3
    if small.any():
        polygon = int(np.argmax(small))
        raise fail(f"{place(polygon)} has a face with {sizes[polygon]} corners; a face needs at least 3")
    outside = (corners < 0) | (corners >= n_vertices)
    if outside.any():
        corner = int(np.argmax(outside))
        polygon = int(np.searchsorted(np.cumsum(sizes), corner, side="right"))
        shown = (corners if written is None else written)[corner]
        raise fail(
            f"{place(polygon)} refers to vertex {shown}, but the vertices are numbered "
            f"{first_number} to {n_vertices - 1 + first_number}"
        )
    return fan_triangulate(corners.astype(np.int64), sizes)


def _checked_vertices(vertices, place, fail):
    """Return ``(n, 3)`` float64 vertices; a NaN or infinite coordinate is a ``ValueError``."""
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    if len(vertices) == 0:
        raise fail("it has no vertices")
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        raise fail(f"{place(int(np.argmax(bad)))} has a NaN or infinite coordinate")
    return vertices


# ------------------------------------------------------------------------------------------ OFF
_OFF_KEYWORD = re.compile(r"(ST)?C?N?OFF")


def _read_off(data, fail):
    lines = TextLines(decode_text(data, fail), fail)
    if len(lines) == 0:
        raise fail("it is empty")
    keyword = lines.tokens[0]
    if not _OFF_KEYWORD.fullmatch(keyword):
        raise fail(f"it does not start with 'OFF' (it starts with {_shown(keyword)})")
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
    vertex_lines = np.arange(counts_line + 1, counts_line + 1 + n_vertices)
    face_lines = np.arange(vertex_lines[-1] + 1, vertex_lines[-1] + 1 + n_faces)
    for what, wanted in (("vertices", vertex_lines), ("faces", face_lines)):
        if len(lines) <= wanted[-1]:
            found = max(len(lines) - wanted[0], 0)
            raise fail(f"it is truncated, the header announces {len(wanted)} {what} but only {found} follow")

    xyz = lines.numbers(lines.columns(vertex_lines, 3, "a vertex (x y z)"), np.float64, "a coordinate")
    vertices = _checked_vertices(xyz, lines.place(vertex_lines), fail)
    sizes = lines.numbers(lines.first[face_lines], np.int64, "a corner count")
    short = lines.width[face_lines] < sizes + 1
    if short.any():
        line = face_lines[np.argmax(short)]
        raise fail(f"line {lines.number[line]} announces {sizes[np.argmax(short)]} corners but lists fewer")
    corner_tokens = ragged_indices(lines.first[face_lines] + 1, np.maximum(sizes, 0))
    corners = lines.numbers(corner_tokens, np.int64, "a vertex index")
    return vertices, _triangles(corners, sizes, n_vertices, lines.place(face_lines), fail)


# ------------------------------------------------------------------------------------------ OBJ
def _read_obj(data, fail):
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
    vertices = _checked_vertices(lines.numbers(xyz_tokens, np.float64, "a coordinate"), lines.place(vertex_lines), fail)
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
    return vertices, _triangles(corners, sizes, len(vertices), place, fail, written=written, first_number=1)


# ------------------------------------------------------------------------------------------ PLY
_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_PLY_ENCODINGS = {"ascii": "", "binary_little_endian": "<", "binary_big_endian": ">"}
_PLY_END_HEADER = re.compile(rb"^end_header[ \t]*\r?\n", re.MULTILINE)


class _PlyElement:
    """One ``element`` of a PLY header: its name, entry count and properties.

    properties: list of ``(name, value type, count type)`` with numpy type codes such as ``"f4"``;
    the count type is None for a scalar property and the type of the length of a list property.
    """

    def __init__(self, name, count):
        self.name, self.count, self.properties = name, count, []

    def find(self, names):
        """Return the index of the first property called one of ``names``, or None."""
        return next((i for i, prop in enumerate(self.properties) if prop[0] in names), None)


def _ply_header(data, fail):
    """Parse a PLY header: ``(byte order "<" or ">", "" for ascii; elements; the body bytes)``."""
    if not re.match(rb"ply[ \t]*\r?\n", data):
        raise fail("it does not start with 'ply'")
    end = _PLY_END_HEADER.search(data)
    if end is None:
        raise fail("its header has no 'end_header' line")
    order, elements = None, []
    for number, line in enumerate(data[: end.start()].decode("ascii", errors="replace").splitlines()[1:], 2):
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) == 3 and words[1] in _PLY_ENCODINGS:
            order = _PLY_ENCODINGS[words[1]]
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append(_PlyElement(words[1], int(words[2])))
        elif words[0] == "property" and elements and len(words) == 3 and words[1] in _PLY_TYPES:
            elements[-1].properties.append((words[2], _PLY_TYPES[words[1]], None))
        elif (
            words[0] == "property"
            and elements
            and len(words) == 5
            and words[1] == "list"
            and words[2] in _PLY_TYPES
            and words[3] in _PLY_TYPES
        ):
            elements[-1].properties.append((words[4], _PLY_TYPES[words[3]], _PLY_TYPES[words[2]]))
        else:
            raise fail(f"header line {number} is not a PLY header line: {_shown(line.strip())}")
    if order is None:
        raise fail("its header has no valid 'format' line")
    return order, elements, data[end.end() :]


def _ply_wanted(elements, fail):
    """Return ``{(element index, property index): what}`` for the x, y, z and face corner properties."""
    names = [element.name for element in elements]
    if "vertex" not in names or elements[names.index("vertex")].count == 0:
        raise fail("it has no vertices")
    if "face" not in names or elements[names.index("face")].count == 0:
        raise fail("it has no faces")
    vertex, face = names.index("vertex"), names.index("face")
    wanted = {}
    for axis in "xyz":
        prop = elements[vertex].find((axis,))
        if prop is None or elements[vertex].properties[prop][2] is not None:
            raise fail("its vertex element lacks the scalar properties x, y and z")
        wanted[vertex, prop] = axis
    prop = elements[face].find(("vertex_indices", "vertex_index"))
    if prop is None or elements[face].properties[prop][2] is None:
        raise fail("its face element lacks the list property vertex_indices")
    wanted[face, prop] = "corners"
    return wanted


def _read_ply(data, fail):
    order, elements, body = _ply_header(data, fail)
    wanted = _ply_wanted(elements, fail)
    read = _ply_binary_values if order else _ply_ascii_values
    values = {wanted[key]: value for key, value in read(body, elements, order, wanted, fail).items()}
    coordinates = np.stack([values[axis][0] for axis in "xyz"], axis=1)
    vertices = _checked_vertices(coordinates, lambda v: f"vertex {v}", fail)
    corners, sizes = values["corners"]
    if not np.array_equal(corners, np.round(corners)):
        raise fail("its face corners are not whole numbers")
    return vertices, _triangles(corners.astype(np.int64), sizes, len(vertices), lambda f: f"face {f}", fail)


def _ply_ascii_values(body, elements, order, wanted, fail):
    """Read the ``wanted`` properties of an ascii PLY body, one entry per line.

    Returns ``{(element index, property index): (values (k,), lengths (count,))}``: the values of all
    entries one after the other and how many each entry has (1 for a scalar property).
    """
    lines = TextLines(decode_text(body, fail), fail)
    values, next_line = {}, 0
    for e, element in enumerate(elements):
        rows = np.arange(next_line, next_line + element.count)
        next_line += element.count
        if next_line > len(lines):
            found = max(len(lines) - int(rows[0]), 0)
            raise fail(
                f"it is truncated, the header announces {element.count} {element.name} entries but only {found} follow"
            )
        if not any(key[0] == e for key in wanted):
            continue
        column = np.zeros(element.count, dtype=np.int64)  # where the next property starts on each line
        for p, (name, type_code, count_code) in enumerate(element.properties):
            if count_code is None:
                lengths, start = np.ones(element.count, dtype=np.int64), column
            else:
                lengths = lines.numbers(lines.first[rows] + column, np.int64, f"the length of {name}")
                lengths, start = np.maximum(lengths, 0), column + 1
            column = start + lengths
            short = lines.width[rows] < column
            if short.any():
                raise fail(f"line {lines.number[rows[np.argmax(short)]]} has fewer values than its header says")
            if (e, p) in wanted:
                tokens = ragged_indices(lines.first[rows] + start, lengths)
                number_type = np.float64 if type_code.startswith("f") else np.int64  # the text is exact
                values[e, p] = (lines.numbers(tokens, number_type, f"a value of {name}"), lengths)
    return values


def _ply_binary_values(body, elements, order, wanted, fail):
    """Read the ``wanted`` properties of a binary PLY body; the same result as ``_ply_ascii_values``."""
    body_bytes = np.frombuffer(body, dtype=np.uint8)
    values, offset = {}, 0
    for e, element in enumerate(elements):
        starts, lengths, offset = _ply_binary_layout(body, offset, element, order, fail)
        for p, (_, type_code, _) in enumerate(element.properties):
            if (e, p) in wanted:
                item = np.dtype(order + type_code)
                picked = body_bytes[ragged_indices(starts[:, p], lengths[:, p] * item.itemsize)]
                values[e, p] = (picked.view(item).astype(item.newbyteorder("=")), lengths[:, p])
    return values


def _ply_binary_layout(body, offset, element, order, fail):
    """Locate every value of ``element`` in a binary body, from byte ``offset``.

    Returns ``starts`` and ``lengths``, ``(count, P)`` int: the byte offset of the first value of each
    property in each entry and its number of values (1 for a scalar), then the offset after the element.
    When every list is as long as in the first entry (all triangles, say) this is vectorised; otherwise
    it walks the entries one by one.
    """
    count = element.count
    if count == 0:
        nothing = np.zeros((0, len(element.properties)), np.int64)
        return nothing, nothing, offset
    first_starts, first_lengths, end = _ply_binary_walk(body, offset, element, order, 1, fail)
    entry_size = end - offset
    starts = first_starts + entry_size * np.arange(count)[:, None]
    uniform = offset + entry_size * count <= len(body)
    body_bytes = np.frombuffer(body, dtype=np.uint8)
    for p, (_, _, count_code) in enumerate(element.properties):
        if uniform and count_code is not None:
            count_type = np.dtype(order + count_code)
            length_bytes = ragged_indices(starts[:, p] - count_type.itemsize, np.full(count, count_type.itemsize))
            uniform = bool((body_bytes[length_bytes].view(count_type) == first_lengths[0, p]).all())
    if uniform:
        return starts, np.repeat(first_lengths, count, axis=0), offset + entry_size * count
    return _ply_binary_walk(body, offset, element, order, count, fail)


def _ply_binary_walk(body, offset, element, order, n_entries, fail):
    """Walk ``n_entries`` binary entries from byte ``offset``: ``(starts, lengths (n_entries, P), offset after)``."""
    layout = [
        (None if count_code is None else struct.Struct(order + np.dtype(count_code).char), np.dtype(type_code).itemsize)
        for _, type_code, count_code in element.properties
    ]
    starts, lengths = [], []
    try:
        for _ in range(n_entries):
            for counter, item_size in layout:
                length = 1
                if counter is not None:
                    length = max(counter.unpack_from(body, offset)[0], 0)
                    offset += counter.size
                starts.append(offset)
                lengths.append(length)
                offset += length * item_size
    except struct.error:
        offset = len(body) + 1
    if offset > len(body):
        raise fail(f"it is truncated, the data ends inside the {element.name} entries")
    shape = (n_entries, len(layout))
    return np.array(starts, np.int64).reshape(shape), np.array(lengths, np.int64).reshape(shape), offset


# ------------------------------------------------------------------------------------- interface
_READERS = {".off": _read_off, ".obj": _read_obj, ".ply": _read_ply}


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
