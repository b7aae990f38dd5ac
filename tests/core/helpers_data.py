"""For the file tests: paths to the data shipped in data/ (see data/README.md) and file helpers."""

from scripts.survey import COURSE, DATA, SCENARIOS, SURVEY

REPO = DATA.parent

#: The deformation survey's scenarios (``scripts.survey``): name -> (mesh, labels .sel, pose .def).
SURVEY_SCENARIOS = {name: scenario.paths() for name, scenario in SCENARIOS.items()}

__all__ = ["COURSE", "REPO", "SURVEY", "SURVEY_SCENARIOS", "header_counts", "one_sentence_naming", "wrote"]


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
