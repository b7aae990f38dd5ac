"""Paths to the meshes and survey files shipped in data/ (see data/README.md), for the tests."""

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
COURSE = REPO / "data" / "course"
SURVEY = REPO / "data" / "survey"

#: The deformation survey's scenarios: name -> (mesh, labels .sel, pose .def).
SURVEY_SCENARIOS = {
    name: (COURSE / f"{mesh}.off", SURVEY / f"{name}.sel", SURVEY / f"{name}.def")
    for name, mesh in (("bar", "bar"), ("cactus", "cactus"), ("cylinder", "cylinder"), ("plane", "bumpy_plane"))
}
