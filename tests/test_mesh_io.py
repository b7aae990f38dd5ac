"""Mesh and handle files: the course meshes, exact round trips, the format variants, and every bad file."""

import json

import igl
import numpy as np
import pytest
from helpers_data import COURSE, SURVEY, SURVEY_SCENARIOS

from deform_addon.core import read_def, read_handles, read_mesh, read_sel, write_handles, write_mesh
from deform_addon.core.handle_files import survey_handles, survey_transforms

COURSE_MESHES = sorted(COURSE.glob("*.off"))
QUAD_AND_TRIANGLE = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]])
#: The triangles of the polygons (0 1 2 3) and (1 4 2) when the quad is split into a fan.
FAN = [[0, 1, 2], [0, 2, 3], [1, 4, 2]]


def header_counts(path):
    """The vertex and face counts of a course OFF file, read independently of mesh_io."""
    words = path.read_text().split()
    return int(words[1]), int(words[2])


def wrote(tmp_path, name, content):
    """Write ``content`` (str or bytes) to ``tmp_path / name`` and return the path."""
    path = tmp_path / name
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    return path


def one_sentence_naming(error, path):
    message = str(error.value)
    assert str(path) in message
    assert "\n" not in message
    assert message.endswith(".")
    return message


# ------------------------------------------------------------------------------ course meshes
@pytest.mark.parametrize("path", COURSE_MESHES, ids=lambda p: p.stem)
def test_course_mesh_reads_like_its_header_says(path):
    V, F = read_mesh(path)
    assert V.dtype == np.float64 and F.dtype == np.int64
    assert (len(V), len(F)) == header_counts(path)
    assert V.shape[1] == F.shape[1] == 3
    assert F.min() >= 0 and F.max() < len(V)


@pytest.mark.parametrize("name", ["bar", "cactus", "woody-lo"])
def test_course_mesh_matches_libigl(name):
    V, F = read_mesh(COURSE / f"{name}.off")
    V_igl, F_igl = igl.read_triangle_mesh(str(COURSE / f"{name}.off"))
    assert np.array_equal(V, V_igl)
    assert np.array_equal(F, F_igl)


def test_cylinder_blank_line_after_counts():
    V, F = read_mesh(COURSE / "cylinder.off")
    assert V.shape == (4802, 3) and F.shape == (9600, 3)
    assert V[0].tolist() == [1.0, 0.0, 0.0]
    assert V[1].tolist() == [0.987688, 0.156434, 0.0]
    assert F[-1].tolist() == [4799, 4760, 4801]


# ---------------------------------------------------------------------------------- round trips
def awkward_vertices(n=500, seed=7):
    """``(n, 3)`` coordinates with every digit significant, of many magnitudes, signed zeros, subnormals."""
    rng = np.random.default_rng(seed)
    V = rng.standard_normal((n, 3)) * 10.0 ** rng.integers(-300, 300, size=(n, 3))
    V[:4] = [[-0.0, 0.0, 5e-324], [0.1, 1 / 3, 2.0**60], [-1.7976931348623157e308, 1e-310, 1.0], [3, 4, 5]]
    return V


@pytest.mark.parametrize("name", ["mesh.off", "mesh.obj", "mesh.ply", "MESH.OFF", "Mesh.Obj", "mesh.PLY"])
def test_round_trip_is_bit_identical(tmp_path, name):
    V, F = read_mesh(COURSE / "cactus.off")
    for vertices in (V, awkward_vertices(len(V))):
        path = tmp_path / name
        write_mesh(path, vertices, F)
        V_back, F_back = read_mesh(path)
        assert V_back.tobytes() == vertices.tobytes()
        assert np.array_equal(F_back, F)


def test_written_off_is_readable_by_libigl(tmp_path):
    V, F = read_mesh(COURSE / "woody-lo.off")
    write_mesh(tmp_path / "woody.off", V, F)
    V_igl, F_igl = igl.read_triangle_mesh(str(tmp_path / "woody.off"))
    assert np.array_equal(V_igl, V) and np.array_equal(F_igl, F)


def test_write_rejects_bad_arrays_and_paths(tmp_path):
    V, F = QUAD_AND_TRIANGLE, np.array(FAN)
    for path, vertices, triangles, expected in [
        (tmp_path / "a.stl", V, F, "unknown extension"),
        (tmp_path / "a.off", V[:, :2], F, "(n, 3)"),
        (tmp_path / "a.off", V, F + 3, "Triangle indices"),
        (tmp_path / "a.obj", np.full((5, 3), np.nan), F, "NaN"),
        (tmp_path / "missing" / "a.ply", V, F, "No such file"),
    ]:
        with pytest.raises(ValueError) as error:
            write_mesh(path, vertices, triangles)
        assert expected.lower() in one_sentence_naming(error, path).lower()


# ------------------------------------------------------------------------------- format variants
def test_off_variants(tmp_path):
    text = """# a comment before the header
OFF 5 2 0   # counts on the OFF line
# a comment between
0 0 0
1 0 0

1 1 0 # trailing comment
0 1 0
2 0 0
4 0 1 2 3 255 0 0
3 1 4 2
"""
    V, F = read_mesh(wrote(tmp_path, "variants.off", text.replace("\n", "\r\n")))
    assert np.array_equal(V, QUAD_AND_TRIANGLE)
    assert F.tolist() == FAN


def test_off_counts_line_without_edge_count_and_coloured_vertices(tmp_path):
    text = "COFF\n5 2\n" + "".join(f"{x} {y} {z} 0.5 0.5 0.5 1\n" for x, y, z in QUAD_AND_TRIANGLE)
    V, F = read_mesh(wrote(tmp_path, "coloured.off", text + "4 0 1 2 3\n3 1 4 2\n"))
    assert np.array_equal(V, QUAD_AND_TRIANGLE)
    assert F.tolist() == FAN


def test_off_pentagon_is_a_fan(tmp_path):
    text = "OFF\n5 1 0\n" + "0 0 0\n" * 5 + "5 4 3 2 1 0\n"
    _, F = read_mesh(wrote(tmp_path, "pentagon.off", text))
    assert F.tolist() == [[4, 3, 2], [4, 2, 1], [4, 1, 0]]


def test_obj_variants(tmp_path):
    text = """# exported
mtllib scene.mtl
o quad_and_triangle
v 0 0 0
v 1 0 0 1.0
v 1 1 0 0.2 0.3 0.4
vt 0 0
vn 0 0 1
v 0 1 0
g group
usemtl stuff
s off
f 1/1/1 2/1/1 3//1 4/1
v 2 0 0
f -4 -1 \\
  -3
l 1 2
"""
    V, F = read_mesh(wrote(tmp_path, "variants.obj", text))
    assert np.array_equal(V, QUAD_AND_TRIANGLE)
    assert F.tolist() == FAN


def test_obj_negative_index_counts_from_the_vertices_above(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 5 5 5\nf 1 2 -1\n"
    _, F = read_mesh(wrote(tmp_path, "relative.obj", text))
    assert F.tolist() == [[0, 1, 2], [0, 1, 3]]


def test_ply_ascii_with_extra_properties_elements_and_polygons(tmp_path):
    header = """ply
format ascii 1.0
comment made by hand
element vertex 5
property float nx
property double x
property double y
property uchar red
property double z
element material 1
property list uchar float shininess
property int id
element face 2
property uchar flags
property list uchar int vertex_index
property float quality
end_header
"""
    rows = "".join(f"0.5 {x!r} {y!r} 255 {z!r}\n" for x, y, z in QUAD_AND_TRIANGLE)
    text = header + rows + "2 0.1 0.2 7\n" + "1 4 0 1 2 3 0.5\n1 3 1 4 2 0.5\n"
    V, F = read_mesh(wrote(tmp_path, "variants.ply", text))
    assert np.array_equal(V, QUAD_AND_TRIANGLE)
    assert F.tolist() == FAN


def binary_ply(order, vertices, polygons, vertex_type="f8"):
    """A binary PLY with a normal and a colour per vertex, a material element and a flag per face (all skipped)."""
    encoding = {"<": "binary_little_endian", ">": "binary_big_endian"}[order]
    type_name = {"f4": "float", "f8": "double"}[vertex_type]
    header = (
        f"ply\nformat {encoding} 1.0\nelement vertex {len(vertices)}\nproperty {type_name} x\n"
        f"property float nx\nproperty {type_name} y\nproperty {type_name} z\nproperty uchar red\n"
        "element material 2\nproperty list uchar float shininess\n"
        f"element face {len(polygons)}\nproperty list uchar uint vertex_indices\nproperty short flags\nend_header\n"
    )
    rows = np.zeros(
        len(vertices),
        dtype=[
            ("x", order + vertex_type),
            ("nx", order + "f4"),
            ("y", order + vertex_type),
            ("z", order + vertex_type),
            ("red", "u1"),
        ],
    )
    rows["x"], rows["y"], rows["z"], rows["nx"], rows["red"] = *vertices.T, 0.25, 200
    faces = b"".join(
        np.array([len(p)], "u1").tobytes()
        + np.array(p, order + "u4").tobytes()
        + np.array([-2], order + "i2").tobytes()
        for p in polygons
    )
    materials = bytes([1]) + np.array([0.5], order + "f4").tobytes() + bytes([0])
    return header.encode() + rows.tobytes() + materials + faces


@pytest.mark.parametrize("order", ["<", ">"])
def test_binary_ply_triangles(tmp_path, order):
    V, F = read_mesh(COURSE / "cactus.off")
    path = wrote(tmp_path, "cactus.ply", binary_ply(order, V, F.tolist()))
    V_back, F_back = read_mesh(path)
    assert V_back.tobytes() == V.tobytes()
    assert np.array_equal(F_back, F)


@pytest.mark.parametrize("polygons", [[[0, 1, 2, 3], [1, 4, 2]], [[0, 1, 2, 3], [1, 4, 2, 2]]], ids=["mixed", "quads"])
def test_binary_ply_polygons_in_single_precision(tmp_path, polygons):
    V, F = read_mesh(wrote(tmp_path, "poly.ply", binary_ply("<", QUAD_AND_TRIANGLE, polygons, "f4")))
    assert np.array_equal(V, QUAD_AND_TRIANGLE)
    assert F.tolist()[:3] == FAN


# ------------------------------------------------------------------------------------ bad files
BAD_FILES = {
    "empty off": ("a.off", "", "it is empty"),
    "only comments": ("a.off", "# nothing\n\n", "it is empty"),
    "empty obj": ("a.obj", "", "it is empty"),
    "empty ply": ("a.ply", "", "does not start with 'ply'"),
    "binary garbage off": ("a.off", bytes(range(256)) * 4, "binary data"),
    "binary garbage obj": ("a.obj", b"\x7fELF\x02\x01\x01\x00" * 20, "binary data"),
    "binary garbage ply": ("a.ply", b"\x89PNG\r\n\x1a\n" * 20, "does not start with 'ply'"),
    "wrong header": ("a.off", "PLY\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", "does not start with 'OFF'"),
    "binary off": ("a.off", "OFF BINARY\n", "binary OFF"),
    "no counts": ("a.off", "OFF\n", "no vertex and face counts"),
    "bad counts": ("a.off", "OFF\n3\n", "line 2 should hold the vertex, face and edge counts"),
    "no vertices": ("a.off", "OFF\n0 0 0\n", "no vertices"),
    "no faces": ("a.off", "OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n", "no faces"),
    "truncated vertices": ("a.off", "OFF\n4 1 0\n0 0 0\n1 0 0\n", "announces 4 vertices but only 2 follow"),
    "truncated faces": ("a.off", "OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", "announces 2 faces but only 1 follow"),
    "short vertex line": ("a.off", "OFF\n3 1 0\n0 0 0\n1 0\n0 1 0\n3 0 1 2\n", "line 4 has too few values"),
    "short face line": ("a.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1\n", "announces 3 corners but lists fewer"),
    "non-numeric coordinate": ("a.off", "OFF\n3 1 0\n0 0 0\n1 abc 0\n0 1 0\n3 0 1 2\n", "line 4 has 'abc'"),
    "non-numeric index": ("a.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2.5\n", "line 6 has '2.5'"),
    "index out of range": ("a.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n", "refers to vertex 3"),
    "negative index": ("a.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 -1 2\n", "refers to vertex -1"),
    "two corners": ("a.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n2 0 1\n", "face with 2 corners"),
    "nan vertex": ("a.off", "OFF\n3 1 0\n0 0 0\nnan 0 0\n0 1 0\n3 0 1 2\n", "line 4 has a NaN or infinite"),
    "overflowing vertex": ("a.obj", "v 0 0 0\nv 1e999 0 0\nv 0 1 0\nf 1 2 3\n", "line 2 has a NaN or infinite"),
    "obj no faces": ("a.obj", "v 0 0 0\n", "no face ('f') lines"),
    "obj no vertices": ("a.obj", "f 1 2 3\n", "no vertex ('v') lines"),
    "obj short vertex": ("a.obj", "v 0 0 0\nv 1 0\nv 0 1 0\nf 1 2 3\n", "line 2 has too few values"),
    "obj index zero": ("a.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", "refers to vertex 0"),
    "obj index too large": ("a.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4/1\n", "refers to vertex 4"),
    "obj relative too far": ("a.obj", "v 0 0 0\nv 1 0 0\nf -1 -2 -3\nv 0 1 0\n", "refers to vertex -3"),
    "obj missing index": ("a.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 /3\n", "line 4 has '/3'"),
    "ply no end_header": ("a.ply", "ply\nformat ascii 1.0\nelement vertex 0\n", "no 'end_header'"),
    "ply no format": ("a.ply", "ply\nelement vertex 0\nend_header\n", "no valid 'format'"),
    "ply bad header line": ("a.ply", "ply\nformat ascii 1.0\nelement vertex\nend_header\n", "header line 3"),
    "ply no faces": ("a.ply", "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n", "no faces"),
    "ply no y": (
        "a.ply",
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nelement face 1\n"
        "property list uchar int vertex_indices\nend_header\n0\n3 0 0 0\n",
        "lacks the scalar properties x, y and z",
    ),
    "ply truncated ascii": (
        "a.ply",
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 2\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",
        "announces 2 face entries but only 1 follow",
    ),
    "ply truncated binary": ("a.ply", binary_ply("<", QUAD_AND_TRIANGLE, [[0, 1, 2, 3], [1, 4, 2]])[:-3], "truncated"),
    "ply binary index out of range": (
        "a.ply",
        binary_ply(">", QUAD_AND_TRIANGLE, [[0, 1, 2], [1, 4, 5]]),
        "face 1 refers to vertex 5",
    ),
}


@pytest.mark.parametrize("case", BAD_FILES, ids=str)
def test_bad_file_gives_one_sentence_naming_it(tmp_path, case):
    name, content, expected = BAD_FILES[case]
    path = wrote(tmp_path, name, content)
    with pytest.raises(ValueError) as error:
        read_mesh(path)
    assert expected in one_sentence_naming(error, path)


@pytest.mark.parametrize(
    ("name", "expected"),
    [("missing.off", "no such file"), ("mesh.stl", "unknown extension '.stl'"), ("mesh", "no extension")],
)
def test_missing_file_or_unknown_extension(tmp_path, name, expected):
    with pytest.raises(ValueError) as error:
        read_mesh(tmp_path / name)
    assert expected in one_sentence_naming(error, tmp_path / name)


def test_directory_is_not_a_mesh(tmp_path):
    folder = tmp_path / "folder.off"
    folder.mkdir()
    with pytest.raises(ValueError) as error:
        read_mesh(folder)
    assert "directory" in one_sentence_naming(error, folder)


# ---------------------------------------------------------------------------------- handle files
@pytest.mark.parametrize("name", SURVEY_SCENARIOS)
def test_survey_labels_and_pose(name):
    mesh, sel, pose = SURVEY_SCENARIOS[name]
    n_vertices = header_counts(mesh)[0]
    labels = read_sel(sel, n_vertices)
    assert labels.shape == (n_vertices,) and labels.dtype == np.int64
    assert np.array_equal(labels, np.loadtxt(sel, comments="#", dtype=np.int64))
    assert set(np.unique(labels)) == {0, 1, 2}
    T = read_def(pose)
    assert np.array_equal(T, np.loadtxt(pose, comments="#"))


def test_sel_tolerates_comments_and_blank_lines(tmp_path):
    path = wrote(tmp_path, "a.sel", "# status\n# 4 vertices\n0\n\n1 # free\n# more\n2\n2\n")
    assert read_sel(path, 4).tolist() == [0, 1, 2, 2]


@pytest.mark.parametrize(
    ("content", "expected"),
    [("0\n1\n2\n", "it has 3 labels, but the mesh has 4 vertices"), ("0\n1\n3\n2\n", "line 3 has the label 3"),
     ("0\n1\nx\n2\n", "line 3 has 'x'"), ("0\n1\n-1\n2\n", "line 3 has the label -1")],
)  # fmt: skip
def test_bad_sel(tmp_path, content, expected):
    path = wrote(tmp_path, "bad.sel", content)
    with pytest.raises(ValueError) as error:
        read_sel(path, 4)
    assert expected in one_sentence_naming(error, path)


@pytest.mark.parametrize(
    ("content", "expected"),
    [("1 0 0 0\n0 1 0 0\n0 0 1 0\n", "it has 12 numbers"), ("1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1 5\n", "it has 17"),
     ("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 1 1\n", "not affine"), ("nan 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", "NaN"),
     ("", "it has 0 numbers")],
)  # fmt: skip
def test_bad_def(tmp_path, content, expected):
    path = wrote(tmp_path, "bad.def", "# 4x4 handle transformation matrix\n" + content)
    with pytest.raises(ValueError) as error:
        read_def(path)
    assert expected in one_sentence_naming(error, path)


def test_survey_handle_mapping():
    handle_ids = survey_handles(np.array([0, 1, 2, 1, 0]))
    assert handle_ids.tolist() == [0, -1, 1, -1, 0]
    move = np.eye(4)
    move[:3, 3] = [1, 2, 3]
    T = survey_transforms(handle_ids, move)
    assert T.shape == (2, 4, 4) and np.array_equal(T[0], np.eye(4)) and np.array_equal(T[1], move)
    assert np.array_equal(survey_transforms(handle_ids), np.tile(np.eye(4), (2, 1, 1)))
    assert survey_transforms(survey_handles(np.array([0, 1])), move).shape == (1, 4, 4)
    with pytest.raises(ValueError, match="0 \\(fixed\\), 1 \\(free\\) or 2 \\(handle\\)"):
        survey_handles(np.array([0, 3]))


def test_handles_json_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(3)
    handle_ids = rng.integers(-1, 3, size=50)
    handle_ids[:3] = [0, 1, 2]
    transforms = np.tile(np.eye(4), (3, 1, 1))
    transforms[:, :3, :] = rng.standard_normal((3, 3, 4)) / 3
    path = tmp_path / "handles.json"
    write_handles(path, handle_ids, transforms, ["base", "arm", "héad"])
    ids_back, transforms_back, names = read_handles(path, 50)
    assert np.array_equal(ids_back, handle_ids) and transforms_back.tobytes() == transforms.tobytes()
    assert names == ["base", "arm", "héad"]
    write_handles(path, handle_ids, transforms)
    assert read_handles(path, 50)[2] == ["Handle 0", "Handle 1", "Handle 2"]


def test_handles_json_defaults(tmp_path):
    path = wrote(tmp_path, "h.json", json.dumps({"handle_ids": [-1, 0, 1, 1]}))
    handle_ids, transforms, names = read_handles(path, 4)
    assert handle_ids.tolist() == [-1, 0, 1, 1]
    assert np.array_equal(transforms, np.tile(np.eye(4), (2, 1, 1)))
    assert names == ["Handle 0", "Handle 1"]


IDENTITY = np.eye(4).tolist()


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        ("{not json", "it is not valid JSON (Expecting property name"),
        ("[1, 2]", 'a JSON object with the key "handle_ids"'),
        ({"handle_ids": [0, -1], "transform": []}, "unknown key 'transform'"),
        ({"handle_ids": [0, -1, 0]}, '"handle_ids" has 3 entries, but the mesh has 2 vertices'),
        ({"handle_ids": [0, True]}, "a list of whole numbers"),
        ({"handle_ids": [0, 1.5]}, "a list of whole numbers"),
        ({"handle_ids": [0, -2]}, "the id -2"),
        ({"handle_ids": [-1, -1]}, "no vertex belongs to a handle"),
        (
            {"handle_ids": [0, 1], "transforms": [IDENTITY]},
            '"transforms" has 1 matrices, but handle ids up to 1 need 2',
        ),
        ({"handle_ids": [0, 0], "transforms": [[[1, 0, 0], [0, 1, 0], [0, 0, 1]]]}, "transform 0 must be 4 rows"),
        ({"handle_ids": [0, 0], "transforms": [[[1, 0, 0, "1"]] + IDENTITY[1:]]}, "transform 0 must be 4 rows"),
        ({"handle_ids": [0, 0], "transforms": [[[float("nan")] * 4] + IDENTITY[1:]]}, "transform 0 has NaN"),
        ({"handle_ids": [0, 0], "transforms": [IDENTITY[:3] + [[0, 0, 1, 1]]]}, "transform 0 is not affine"),
        ({"handle_ids": [0, 1], "names": ["only one"]}, '"names" must be a list of 2 strings'),
    ],
)
def test_bad_handles_json(tmp_path, content, expected):
    path = wrote(tmp_path, "bad.json", content if isinstance(content, str) else json.dumps(content))
    with pytest.raises(ValueError) as error:
        read_handles(path, 2)
    assert expected in one_sentence_naming(error, path)


def test_write_handles_rejects_bad_input(tmp_path):
    path = tmp_path / "h.json"
    for handle_ids, transforms, names, expected in [
        ([0, 1], np.eye(4)[None], None, "Expected 2 handle transforms"),
        ([-1, -1], np.zeros((0, 4, 4)), None, "No vertex belongs to a handle"),
        ([0, 0], np.ones((1, 4, 4)), None, "not affine"),
        ([0, 0], np.eye(4)[None], ["a", "b"], "1 strings"),
    ]:
        with pytest.raises(ValueError) as error:
            write_handles(path, handle_ids, transforms, names)
        assert expected.lower() in one_sentence_naming(error, path).lower()
    with pytest.raises(ValueError, match="no such file"):
        read_handles(SURVEY / "missing.json", 2)
