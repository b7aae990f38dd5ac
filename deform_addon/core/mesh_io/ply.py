"""PLY: ascii, binary_little_endian or binary_big_endian; the vertex x, y, z and the face index lists."""

import re
import struct

import numpy as np

from ..text_files import TextLines, decode_text, shown_token
from .polygons import checked_triangles, checked_vertices, ragged_indices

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
            if _PLY_TYPES[words[2]].startswith("f"):
                kind = f"the list {words[4]} a length of type {words[2]}"
                raise fail(f"header line {number} gives {kind}; a list's length is a whole number")
            elements[-1].properties.append((words[4], _PLY_TYPES[words[3]], _PLY_TYPES[words[2]]))
        else:
            raise fail(f"header line {number} is not a PLY header line: {shown_token(line.strip())}")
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


def read(data, fail):
    """Return ``(V, F)`` of a PLY file's bytes; ``fail(detail)`` makes the error naming the file."""
    order, elements, body = _ply_header(data, fail)
    wanted = _ply_wanted(elements, fail)
    read = _ply_binary_values if order else _ply_ascii_values
    values = {wanted[key]: value for key, value in read(body, elements, order, wanted, fail).items()}
    coordinates = np.stack([values[axis][0] for axis in "xyz"], axis=1)
    vertices = checked_vertices(coordinates, lambda v: f"vertex {v}", fail)
    corners, sizes = values["corners"]
    if not np.array_equal(corners, np.round(corners)):
        raise fail("its face corners are not whole numbers")
    return vertices, checked_triangles(corners, sizes, len(vertices), lambda f: f"face {f}", fail)  # range, then int


def _ply_ascii_values(body, elements, order, wanted, fail):
    """Read the ``wanted`` properties of an ascii PLY body, one entry per line.

    Returns ``{(element index, property index): (values (k,), lengths (count,))}``: the values of all
    entries one after the other and how many each entry has (1 for a scalar property).
    """
    lines = TextLines(decode_text(body, fail), fail)
    values, next_line = {}, 0
    for e, element in enumerate(elements):
        if next_line + element.count > len(lines):  # before any array of that size: a header may claim more than memory
            found = max(len(lines) - next_line, 0)
            raise fail(
                f"it is truncated, the header announces {element.count} {element.name} entries but only {found} follow"
            )
        rows = np.arange(next_line, next_line + element.count)
        next_line += element.count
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
    smallest = sum(np.dtype(count_code or type_code).itemsize for _, type_code, count_code in element.properties)
    if offset + smallest * count > len(body):  # before any array of that size: a header may claim more than memory
        raise fail(f"it is truncated, the data ends inside the {element.name} entries")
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
