"""The command line, run as a subprocess: the four survey scenarios, the JSON form, warnings and errors."""

import subprocess
import sys

import igl
import numpy as np
import pytest
from helpers_data import REPO, SURVEY_SCENARIOS

from deform_addon.cli import main
from deform_addon.core import Deformer, read_mesh, write_handles, write_mesh
from deform_addon.core.smooth_rest import DEFAULT_DETAIL_EDGES

#: Output format per scenario, so that every writer is run once through the command line.
OUTPUT_NAMES = {"bar": "bar.off", "cactus": "cactus.obj", "cylinder": "cylinder.ply", "plane": "plane.OFF"}


def run_cli(*arguments):
    """Run ``python -m deform_addon.cli arguments`` from the repository root; return the finished process."""
    command = [sys.executable, "-m", "deform_addon.cli", *map(str, arguments)]
    return subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=120, check=False)


def survey_inputs(name):
    """``(V, F, labels (n,), T (4, 4))`` of a scenario, the files read with numpy's own text reader."""
    mesh, sel, pose = SURVEY_SCENARIOS[name]
    V, F = read_mesh(mesh)
    return V, F, np.loadtxt(sel, comments="#", dtype=np.int64), np.loadtxt(pose, comments="#")


def assert_one_error_line(process):
    assert process.returncode == 2
    assert "Traceback" not in process.stderr
    lines = process.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert process.stdout == ""
    return lines[0]


@pytest.mark.parametrize("name", SURVEY_SCENARIOS)
def test_survey_scenario_result(tmp_path, name):
    mesh, sel, pose = SURVEY_SCENARIOS[name]
    out = tmp_path / OUTPUT_NAMES[name]
    process = run_cli(mesh, "--sel", sel, "--def", pose, "-o", out, "--stage", "result")
    assert process.returncode == 0, process.stderr
    assert "Traceback" not in process.stderr
    V, F, labels, T = survey_inputs(name)
    summary = process.stdout.splitlines()
    assert len(summary) == 1
    assert f"{len(V)} vertices, {len(F)} triangles, 2 handles" in summary[0] and str(out) in summary[0]
    assert all(line.startswith("warning: ") for line in process.stderr.splitlines())

    result, F_out = read_mesh(out)
    assert result.shape == V.shape and np.array_equal(F_out, F)
    assert np.isfinite(result).all()
    fixed, handle = labels == 0, labels == 2
    assert result[fixed].tobytes() == V[fixed].tobytes()
    np.testing.assert_allclose(result[handle], V[handle] @ T[:3, :3].T + T[:3, 3], rtol=0, atol=1e-9)
    assert not np.allclose(result[labels == 1], V[labels == 1])


def test_smooth_stage_is_the_biharmonic_surface(tmp_path):
    mesh, sel, pose = SURVEY_SCENARIOS["cactus"]
    out = tmp_path / "smooth.off"
    process = run_cli(mesh, "--sel", sel, "--def", pose, "-o", out, "--stage", "smooth")
    assert process.returncode == 0, process.stderr
    V, F, labels, _ = survey_inputs("cactus")
    constrained = np.flatnonzero(labels != 1)
    expected = igl.harmonic(V, F, constrained, V[constrained], 2)
    diagonal = np.linalg.norm(V.max(axis=0) - V.min(axis=0))
    np.testing.assert_allclose(read_mesh(out)[0], expected, rtol=0, atol=1e-6 * diagonal)


@pytest.mark.parametrize("spelling", ["smooth-deformed", "smooth_deformed"])
def test_smooth_deformed_stage_takes_both_spellings(tmp_path, spelling):
    mesh, sel, pose = SURVEY_SCENARIOS["bar"]
    out = tmp_path / "smooth_deformed.off"
    process = run_cli(mesh, "--sel", sel, "--def", pose, "-o", out, "--stage", spelling)
    assert process.returncode == 0, process.stderr
    V, F, labels, T = survey_inputs("bar")
    ids = np.array([0, -1, 1])[labels]
    expected = Deformer(V, F, ids).smooth_surface(np.stack([np.eye(4), T]))
    np.testing.assert_allclose(read_mesh(out)[0], expected, rtol=0, atol=1e-6 * np.ptp(V))


def test_handles_json_gives_the_same_result_as_sel_and_def(tmp_path):
    mesh, sel, pose = SURVEY_SCENARIOS["cylinder"]
    _, _, labels, T = survey_inputs("cylinder")
    handles = tmp_path / "cylinder.json"
    write_handles(handles, np.array([0, -1, 1])[labels], np.stack([np.eye(4), T]), ["base", "top"])
    from_json, from_sel = tmp_path / "json.off", tmp_path / "sel.off"
    assert run_cli(mesh, "--handles", handles, "-o", from_json).returncode == 0
    assert run_cli(mesh, "--sel", sel, "--def", pose, "-o", from_sel).returncode == 0
    assert from_json.read_bytes() == from_sel.read_bytes()


def grid_with_a_loose_vertex(size=6):
    """A ``size`` x ``size`` grid of triangles plus one vertex in no triangle: ``(V, F, labels)``."""
    x, y = np.meshgrid(np.arange(size, dtype=float), np.arange(size, dtype=float), indexing="ij")
    V = np.column_stack([x.ravel(), y.ravel(), np.zeros(size * size)])
    corner = (np.arange(size - 1)[:, None] * size + np.arange(size - 1)).ravel()
    F = np.concatenate([np.column_stack([corner, corner + size, corner + 1]),
                        np.column_stack([corner + 1, corner + size, corner + size + 1])])  # fmt: skip
    labels = np.where(V[:, 0] == 0, 0, np.where(V[:, 0] == size - 1, 2, 1))
    return np.vstack([V, [[9.0, 9.0, 9.0]]]), F, np.append(labels, 1)


def test_warnings_go_to_stderr_one_line_each(tmp_path):
    V, F, labels = grid_with_a_loose_vertex()
    write_mesh(tmp_path / "grid.off", V, F)
    (tmp_path / "grid.sel").write_text("# labels\n# grid\n" + "\n".join(map(str, labels)) + "\n")
    process = run_cli(tmp_path / "grid.off", "--sel", tmp_path / "grid.sel", "-o", tmp_path / "out.obj")
    assert process.returncode == 0, process.stderr
    warnings = process.stderr.splitlines()
    assert len(warnings) == 1 and warnings[0].startswith("warning: ")  # the loose vertex stays at rest
    result, _ = read_mesh(tmp_path / "out.obj")
    assert result.tobytes() == V.tobytes()  # no --def: the identity, so nothing moves


def test_error_cases_give_one_line_and_status_2(tmp_path):
    mesh, sel, pose = SURVEY_SCENARIOS["cylinder"]
    short_sel = tmp_path / "short.sel"
    short_sel.write_text("\n".join(sel.read_text().splitlines()[:-1]) + "\n")
    truncated = tmp_path / "truncated.off"
    truncated.write_text("\n".join(mesh.read_text().splitlines()[:-5]) + "\n")
    nan_vertex = tmp_path / "nan.off"
    lines = mesh.read_text().splitlines()
    lines[3] = "nan 0 0"
    nan_vertex.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out.off"
    for arguments, expected in [
        ((tmp_path / "missing.off", "--sel", sel, "-o", out), "there is no such file"),
        ((mesh, "--sel", short_sel, "-o", out), "it has 4801 labels, but the mesh has 4802 vertices"),
        ((truncated, "--sel", sel, "-o", out), "announces 9600 faces but only 9595 follow"),
        ((nan_vertex, "--sel", sel, "-o", out), "line 4 has a NaN or infinite coordinate"),
        ((mesh, "--sel", sel, "--def", tmp_path / "missing.def", "-o", out), "missing.def"),
        ((mesh, "--sel", sel, "-o", tmp_path / "out.stl"), "unknown extension '.stl'"),
    ]:
        line = assert_one_error_line(run_cli(*arguments))
        assert expected in line
    assert not out.exists()


@pytest.mark.parametrize(
    "arguments",
    [("mesh.off", "-o", "out.off"), ("mesh.off", "--sel", "a.sel", "--handles", "h.json", "-o", "out.off"),
     ("mesh.off", "--handles", "h.json", "--def", "a.def", "-o", "out.off"), ("mesh.off", "--sel", "a.sel")],
    ids=["no handles", "both handle forms", "def with handles", "no output"],
)  # fmt: skip
def test_usage_errors_exit_2(arguments, capsys):
    assert main(list(arguments)) == 2
    assert "usage:" in capsys.readouterr().err


def test_help_explains_the_formats():
    process = run_cli("--help")
    assert process.returncode == 0 and process.stderr == ""
    for words in ("--sel", "--handles", "handle_ids", "p' = T [p; 1]", "smooth-deformed", ".ply", "exit status"):
        assert words in process.stdout
    auto = f"'auto' is {DEFAULT_DETAIL_EDGES:g} mean edge lengths"  # the constant, not a number typed again
    assert auto in " ".join(process.stdout.split())


def test_main_returns_the_status_in_process(tmp_path, capsys):
    assert main([str(tmp_path / "missing.off"), "--sel", "a.sel", "-o", str(tmp_path / "out.off")]) == 2
    captured = capsys.readouterr()
    assert captured.err.startswith("error: Cannot read mesh") and captured.out == ""


def test_detail_size_and_rotations_flags_give_the_core_result(tmp_path):
    from deform_addon.core import Deformer
    from deform_addon.core.smooth_rest import default_detail_size

    mesh, sel, pose = SURVEY_SCENARIOS["bar"]
    V, F, labels, T = survey_inputs("bar")
    ids = np.array([0, -1, 1])[labels]
    expected = {
        ("auto", "rigid"): Deformer(V, F, ids, detail_size=default_detail_size(V, F), rotations="rigid"),
        ("0.5", "linear"): Deformer(V, F, ids, detail_size=0.5),
    }
    for (size, rotations), deformer in expected.items():
        out = tmp_path / f"bar-{size}-{rotations}.off"
        process = run_cli(mesh, "--sel", sel, "--def", pose, "-o", out, "--detail-size", size, "--rotations", rotations)
        assert process.returncode == 0, process.stderr
        np.testing.assert_allclose(read_mesh(out)[0], deformer.deform(np.stack([np.eye(4), T])), rtol=0, atol=1e-12)


@pytest.mark.parametrize("value", ["1e300", "1e-300"])
def test_a_detail_size_out_of_range_for_the_mesh_is_one_error_line(value):
    mesh, sel, _ = SURVEY_SCENARIOS["bar"]
    line = assert_one_error_line(run_cli(mesh, "--sel", sel, "-o", "x.off", "--detail-size", value))
    assert "The detail size" in line and "for a mesh whose edges are about" in line


@pytest.mark.parametrize("value", ["-1", "nan", "inf", "big"])
def test_a_bad_detail_size_is_a_usage_error(value, capsys):
    mesh, sel, _ = SURVEY_SCENARIOS["bar"]
    assert main([str(mesh), "--sel", str(sel), "-o", "x.off", "--detail-size", value]) == 2
    error = capsys.readouterr().err
    assert "--detail-size" in error and "Traceback" not in error
