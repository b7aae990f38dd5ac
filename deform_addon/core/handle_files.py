"""Handle files: the deformation survey's ``.sel`` labels and ``.def`` poses, and the project's JSON file.

Survey (Botsch and Sorkine 2008): a ``.sel`` file holds ``#`` comment lines, then one label per vertex,
0 fixed, 1 free (solved for), 2 handle; a ``.def`` file holds comment lines, then a 4x4 row-major matrix
that moves the label-2 vertices, p' = T [p; 1]. As deformer handles, label 0 is handle 0 (an anchor that
stays put), label 2 is handle 1, and label 1 is free (-1).

The multi-handle JSON file (``.json``)::

    {"handle_ids": [one int per vertex: -1 free, 0..H-1 the handle it belongs to],
     "transforms": [H 4x4 matrices as nested lists, row-major; optional, identity when missing],
     "names": [H strings; optional]}

Every problem with a file is a ``ValueError`` with one sentence that names the file.
"""

import json

import numpy as np

from .text_files import TextLines, decode_text, errors_naming_file, read_file_bytes, reading_error
from .validation import check_handle_ids, check_transforms

#: The survey's vertex labels.
FIXED, FREE, HANDLE = 0, 1, 2

#: The largest matrix entry a handle file may hold: Blender keeps transforms in single precision, and
#: an entry near its limit (3.4e38) turns the Empty, and every position it moves, infinite.
LARGEST_ENTRY = 1e15

_JSON_KEYS = ("handle_ids", "transforms", "names")


def _text_lines(path, kind):
    """Return the tokens of a text file, ``#`` comments removed, as ``TextLines`` whose errors name it."""
    fail = reading_error(kind, path)
    return TextLines(decode_text(read_file_bytes(path, kind), fail), fail)


def _checked_affine(matrix, what):
    """Return ``matrix`` as a ``(4, 4)`` float64 affine transform, or raise ``ValueError`` (``what`` names it)."""
    matrix = np.asarray(matrix, dtype=np.float64)
    if matrix.shape != (4, 4):
        raise ValueError(f"{what} must be a 4x4 matrix, got shape {matrix.shape}")
    if not np.isfinite(matrix).all():
        raise ValueError(f"{what} has NaN or infinite entries")
    largest = float(np.abs(matrix).max())
    if largest > LARGEST_ENTRY:
        raise ValueError(f"{what} has an entry of {largest:g}, larger than Blender can use ({LARGEST_ENTRY:g})")
    if np.abs(matrix[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-9:
        raise ValueError(f"{what} is not affine: its last row must be 0 0 0 1")
    return matrix


# --------------------------------------------------------------------------------------- survey
def read_sel(path, n_vertices):
    """Read a survey ``.sel`` file: ``(n,)`` int64 labels, 0 fixed, 1 free, 2 handle.

    ``#`` comment lines and blank lines are skipped. Raises ``ValueError`` naming the file when it does
    not hold exactly ``n_vertices`` labels or a label is not 0, 1 or 2.
    """
    lines = _text_lines(path, "handle labels")
    labels = lines.numbers(np.arange(len(lines.tokens)), np.int64, "a label (0, 1 or 2)")
    if len(labels) != n_vertices:
        raise lines.fail(f"it has {len(labels)} labels, but the mesh has {n_vertices} vertices")
    bad = (labels < FIXED) | (labels > HANDLE)
    if bad.any():
        first = int(np.argmax(bad))
        raise lines.fail(
            f"line {lines.token_line[first]} has the label {labels[first]}; "
            "labels are 0 (fixed), 1 (free) or 2 (handle)"
        )
    return labels


def read_def(path):
    """Read a survey ``.def`` file: the ``(4, 4)`` float64 affine transform of the handle, p' = T [p; 1].

    Comment lines are skipped; exactly 16 numbers must follow, row by row, with last row 0 0 0 1.
    """
    lines = _text_lines(path, "handle transform")
    numbers = lines.numbers(np.arange(len(lines.tokens)), np.float64, "a matrix entry")
    if len(numbers) != 16:
        raise lines.fail(f"it has {len(numbers)} numbers, but a 4x4 matrix needs 16")
    try:
        return _checked_affine(numbers.reshape(4, 4), "the matrix")
    except ValueError as error:
        raise lines.fail(str(error)) from None


def survey_handles(labels):
    """Map survey labels ``(n,)`` (0 fixed, 1 free, 2 handle) to handle ids ``(n,)``: 0, -1 and 1."""
    labels = np.asarray(labels)
    if labels.ndim != 1 or not np.isin(labels, (FIXED, FREE, HANDLE)).all():
        raise ValueError("Survey labels must be a list of 0 (fixed), 1 (free) or 2 (handle), one per vertex.")
    return np.array([0, -1, 1], dtype=np.int64)[labels.astype(np.int64)]


def survey_transforms(handle_ids, matrix=None):
    """Return the ``(H, 4, 4)`` transforms for ``survey_handles`` ids ``(n,)``, H = max id + 1 (1 or 2).

    Handle 0 (the fixed vertices) gets the identity, handle 1 ``matrix`` (``(4, 4)``; identity when None).
    """
    n_handles = int(np.max(handle_ids)) + 1
    transforms = np.tile(np.eye(4), (n_handles, 1, 1))
    if n_handles > 1 and matrix is not None:
        transforms[1] = _checked_affine(matrix, "The handle transform")
    return transforms


# ----------------------------------------------------------------------------------------- JSON
def read_handles(path, n_vertices):
    """Read the multi-handle JSON file: ``(handle_ids (n,) int64, transforms (H, 4, 4) float64, names)``.

    H is the largest id + 1; transforms default to identities and names to ``"Handle 0"``, ...
    Raises ``ValueError`` naming the file for bad JSON, unknown keys, wrong lengths or types,
    non-finite or non-affine matrices, or a transform count other than H.
    """
    fail = reading_error("handles", path)
    data = read_file_bytes(path, "handles")
    try:
        content = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise fail("it is not UTF-8 text") from None
    except json.JSONDecodeError as error:
        raise fail(f"it is not valid JSON ({error.msg} at line {error.lineno}, column {error.colno})") from None
    except RecursionError:
        raise fail("its lists or objects nest too deeply to read") from None
    except ValueError:  # Python's limit on the digits of a whole number
        raise fail("it holds a number with too many digits") from None
    if not isinstance(content, dict) or "handle_ids" not in content:
        raise fail('it must hold a JSON object with the key "handle_ids"')
    unknown = sorted(set(content) - set(_JSON_KEYS))
    if unknown:
        raise fail(f"it has the unknown key {unknown[0]!r} (the keys are {', '.join(_JSON_KEYS)})")

    raw_ids = content["handle_ids"]
    if not isinstance(raw_ids, list) or not set(map(type, raw_ids)) <= {int}:
        raise fail('"handle_ids" must be a list of whole numbers, -1 for a free vertex')
    if len(raw_ids) != n_vertices:
        raise fail(f'"handle_ids" has {len(raw_ids)} entries, but the mesh has {n_vertices} vertices')
    try:
        handle_ids = np.array(raw_ids, dtype=np.int64)
    except OverflowError:
        raise fail('"handle_ids" has an id too large for a handle number') from None
    if handle_ids.size == 0 or handle_ids.max() < 0:
        raise fail('no vertex belongs to a handle (every entry of "handle_ids" is -1)')
    if handle_ids.min() < -1:
        raise fail(f'"handle_ids" has the id {handle_ids.min()}; ids are -1 (free) or 0, 1, ... (a handle)')
    n_handles = int(handle_ids.max()) + 1

    transforms = np.tile(np.eye(4), (n_handles, 1, 1))
    raw_transforms = content.get("transforms")
    if raw_transforms is not None:
        if not isinstance(raw_transforms, list) or len(raw_transforms) != n_handles:
            count = len(raw_transforms) if isinstance(raw_transforms, list) else "no list of"
            raise fail(f'"transforms" has {count} matrices, but handle ids up to {n_handles - 1} need {n_handles}')
        for h, matrix in enumerate(raw_transforms):
            if not _is_number_grid(matrix):
                raise fail(f"transform {h} must be 4 rows of 4 numbers")
            try:
                transforms[h] = _checked_affine(matrix, f"transform {h}")
            except ValueError as error:
                raise fail(str(error)) from None

    names = content.get("names")
    if names is None:
        names = [f"Handle {h}" for h in range(n_handles)]
    elif not isinstance(names, list) or len(names) != n_handles or not all(isinstance(n, str) for n in names):
        raise fail(f'"names" must be a list of {n_handles} strings, one per handle')
    return handle_ids, transforms, names


def _is_number_grid(matrix):
    """Whether ``matrix`` is 4 lists of 4 JSON numbers (not booleans)."""
    return (
        isinstance(matrix, list)
        and len(matrix) == 4
        and all(isinstance(row, list) and len(row) == 4 for row in matrix)
        and all(type(value) in (int, float) for row in matrix for value in row)
    )


def write_handles(path, handle_ids, transforms, names=None):
    """Write the multi-handle JSON file that ``read_handles`` reads.

    handle_ids: ``(n,)`` int, -1 free, 0..H-1; transforms: ``(H, 4, 4)`` affine, H = max id + 1;
    names: optional list of H strings (left out of the file when None). Numbers are written exactly.
    """
    with errors_naming_file("handles", path):
        ids = check_handle_ids(handle_ids, len(np.atleast_1d(handle_ids)))
        n_handles = int(ids.max()) + 1
        checked = check_transforms(transforms, n_handles)
        matrices = [_checked_affine(matrix, f"Transform {h}") for h, matrix in enumerate(checked)]
        if names is not None and (len(names) != n_handles or not all(isinstance(n, str) for n in names)):
            raise ValueError(f"names must be a list of {n_handles} strings, one per handle")
        rows = [f'  "handle_ids": {json.dumps(ids.tolist())}']
        rows.append('  "transforms": [\n' + ",\n".join(f"    {json.dumps(m.tolist())}" for m in matrices) + "\n  ]")
        if names is not None:
            rows.append(f'  "names": {json.dumps(list(names))}')
        with open(path, "w", encoding="utf-8", newline="\n") as file:
            file.write("{\n" + ",\n".join(rows) + "\n}\n")
