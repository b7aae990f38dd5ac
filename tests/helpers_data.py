"""For the file tests: paths to the data shipped in data/ (see data/README.md) and file helpers."""

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
COURSE = REPO / "data" / "course"
SURVEY = REPO / "data" / "survey"

#: The deformation survey's scenarios: name -> (mesh, labels .sel, pose .def).
SURVEY_SCENARIOS = {
    name: (COURSE / f"{mesh}.off", SURVEY / f"{name}.sel", SURVEY / f"{name}.def")
    for name, mesh in (("bar", "bar"), ("cactus", "cactus"), ("cylinder", "cylinder"), ("plane", "bumpy_plane"))
}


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


def header_counts(path):
    """The vertex and face counts of a course OFF file, read independently of mesh_io."""
    words = path.read_text().split()
    return int(words[1]), int(words[2])
