"""Mesh files: the course meshes, exact round trips, the format variants, and every bad file."""

import igl
import numpy as np
import pytest
from helpers_data import COURSE, header_counts, one_sentence_naming, wrote

from deform_addon.core import read_mesh, write_mesh

COURSE_MESHES = sorted(COURSE.glob("*.off"))
QUAD_AND_TRIANGLE = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]])
#: The triangles of the polygons (0 1 2 3) and (1 4 2) when the quad is split into a fan.
FAN = [[0, 1, 2], [0, 2, 3], [1, 4, 2]]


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
    rows = "".join(f"0.5 {x!r} {y!r} 255 {z!r}\n" for x, y, z in QUAD_AND_TRIANGLE.tolist())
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
    "off claims more than memory": (  # refused before any array of the claimed size (a farm node's memory)
        "a.off",
        "OFF\n99999999999 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",
        "announces 99999999999 vertices but only 4 follow",
    ),
    "ply ascii claims more than memory": (
        "a.ply",
        "ply\nformat ascii 1.0\nelement vertex 4000000000\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",
        "announces 4000000000 vertex entries but only 4 follow",
    ),
    "ply binary claims more than memory": (
        "a.ply",
        binary_ply("<", QUAD_AND_TRIANGLE, [[0, 1, 2], [1, 4, 2]]).replace(b"face 2", b"face 4000000000"),
        "the data ends inside the face entries",
    ),
    "ply list length of type float": (
        "a.ply",
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 1\nproperty list float int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",
        "a list's length is a whole number",
    ),
    "ply index far beyond range": (
        "a.ply",
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 1\nproperty list uchar double vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 1e300\n",
        "face 0 refers to vertex 1e+300",
    ),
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
