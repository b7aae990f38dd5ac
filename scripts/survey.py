"""The deformation survey's scenarios as this repository ships them: one table for the tests, the
scripts and the benchmarks (bpy-free).

Botsch and Sorkine 2008 deform four course meshes with a fixed region and one moved handle
(``data/README.md``): a scenario's ``.sel`` labels and ``.def`` pose lie in ``data/survey/`` under its
name, its mesh in ``data/course/`` under the mesh's name (the plane's is ``bumpy_plane``, which also
names its sample blend).
"""

from dataclasses import dataclass
from pathlib import Path

DATA = Path(__file__).resolve().parents[1] / "data"
COURSE = DATA / "course"
SURVEY = DATA / "survey"


@dataclass(frozen=True)
class Scenario:
    """One survey scenario: ``name`` (of its .sel and .def) and ``mesh`` (of its course .off file)."""

    name: str
    mesh: str

    @property
    def mesh_path(self):
        return COURSE / f"{self.mesh}.off"

    @property
    def sel_path(self):
        return SURVEY / f"{self.name}.sel"

    @property
    def def_path(self):
        return SURVEY / f"{self.name}.def"

    def paths(self):
        """Return ``(mesh, labels .sel, pose .def)`` paths."""
        return self.mesh_path, self.sel_path, self.def_path


#: The survey's scenarios by name, in the survey's order.
SCENARIOS = {
    scenario.name: scenario
    for scenario in (
        Scenario("bar", "bar"),
        Scenario("cactus", "cactus"),
        Scenario("cylinder", "cylinder"),
        Scenario("plane", "bumpy_plane"),
    )
}

#: The same scenarios by the name of their mesh (the sample blends are named so).
BY_MESH = {scenario.mesh: scenario for scenario in SCENARIOS.values()}
