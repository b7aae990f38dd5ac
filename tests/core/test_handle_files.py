"""Handle files: the survey's .sel and .def, the project's JSON handles, and every bad one."""

import json

import numpy as np
import pytest
from helpers_data import SURVEY, SURVEY_SCENARIOS, header_counts, one_sentence_naming, wrote

from deform_addon.core import read_def, read_handles, read_sel, write_handles
from deform_addon.core.handle_files import survey_handles, survey_transforms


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
        ("[" * 100_000 + "]" * 100_000, "its lists or objects nest too deeply to read"),
        ('{"handle_ids": [' + "1" * 5000 + "]}", "it holds a number with too many digits"),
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
        (
            {"handle_ids": [0, 0], "transforms": [[[1, 0, 0, 1e300]] + IDENTITY[1:]]},
            "transform 0 has an entry of 1e+300, larger than Blender can use",
        ),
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
