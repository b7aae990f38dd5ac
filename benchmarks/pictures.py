"""The benchmarks' pictures, Workbench renders side by side: the survey's scenarios and the large motions."""

from pathlib import Path

import numpy as np

from . import measure
from .cases import survey_case
from .measure import CORE, COURSE_SETTINGS, OURS, handle_error, laplacian_name, measure_laplacian, measure_ours

NAIVE = "bi-Laplacian, no details"


def naive_bilaplacian(case, transforms):
    """S plus the bi-harmonic interpolation of the handle displacements (no detail transfer)."""
    import igl

    constrained = np.flatnonzero(case.handle_ids >= 0)
    targets = np.empty((len(constrained), 3))
    for h in range(case.n_handles):
        mine = case.handle_ids[constrained] == h
        targets[mine] = case.targets(transforms, h)
    vertices = np.ascontiguousarray(case.vertices, dtype=np.float64)
    displacement = igl.harmonic(
        vertices, case.triangles.astype(np.int64), constrained, targets - vertices[constrained], 2
    )
    return vertices + displacement


def survey_pictures(out_dir, scenarios):
    """Per survey scenario, one contact sheet: rest S, the add-on's S', the core's S' with float64 moves,
    Laplacian Deform (1 and 3 iterations) and the bi-Laplacian deformation without details."""
    from deform_addon.core import Deformer
    from scripts import render

    rows = []
    for scenario in scenarios:
        case = survey_case(scenario)
        transforms = case.transforms(1.0)
        diagonal = float(np.linalg.norm(np.ptp(case.vertices, axis=0)))
        ours = measure_ours(case, 1, keep_result=True, settings_values=COURSE_SETTINGS)
        reference = Deformer(case.vertices, case.triangles, case.handle_ids, n_handles=case.n_handles)
        shapes = {"rest S": case.vertices, OURS + " S'": ours.positions, CORE: reference.deform(transforms)}
        errors = {OURS: ours.handle_error, CORE: handle_error(case, transforms, shapes[CORE])}
        del reference
        for iterations in (1, 3):
            result = measure_laplacian(case, iterations, 1, keep_result=True)
            shapes[result.method] = result.positions
            errors[result.method] = result.handle_error
        shapes[NAIVE] = naive_bilaplacian(case, transforms)
        errors[NAIVE] = handle_error(case, transforms, shapes[NAIVE])
        storage_gap = float(np.linalg.norm(ours.positions - shapes[CORE], axis=1).max()) / diagonal

        ob = measure.new_mesh_object(f"quality {scenario}", case.vertices, case.triangles)
        paths = [out_dir / "frames" / f"{scenario}_{index}.png" for index in range(len(shapes))]
        render.render_positions(ob, list(shapes.values()), paths, resolution=(400, 400))
        sheet = render.contact_sheet(
            paths,
            list(shapes),
            out_dir / f"quality_{scenario}.png",
            title=f"{scenario}: {case.n_vertices} vertices, survey handles and pose",
        )
        measure.remove_objects([ob])
        rows.append({"scenario": scenario, "image": str(sheet), "handle_error": errors, "storage_gap": storage_gap})
        print(f"quality {scenario}: {sheet}", flush=True)
    return rows


def survey_markdown(rows):
    methods = [OURS, CORE, laplacian_name(1), laplacian_name(3), NAIVE]
    lines = [
        "| scenario | picture | add-on S' (stored as float32) vs core S' | "
        + " | ".join(f"handle error, {name}" for name in methods)
        + " |",
        "| --- | --- | ---: |" + " ---: |" * len(methods),
    ]
    for row in rows:
        errors = " | ".join(f"{row['handle_error'][name]:.1e}" for name in methods)
        lines.append(f"| {row['scenario']} | {Path(row['image']).name} | {row['storage_gap']:.1e} | {errors} |")
    return "\n".join(lines)


#: The methods the large-motion sheets show beside the rest shape, with their labels.
LARGE_MOTION_SHOWN = {
    "ours: course (detail 0, Linear)": "the course",
    "ours: defaults (Auto, Rigid)": "ours, defaults",
    laplacian_name(3): "Laplacian Deform, 3 it",
}


def large_motion_pictures(results, out_dir, shown=None, prefix="large_motion"):
    """One sheet per case: the rest shape and each method of ``shown`` (``LARGE_MOTION_SHOWN`` by default).

    results: ``[(case, {method: row with "positions" and "largest"})]``; writes ``<prefix>_<case>.png``.
    """
    from scripts import render

    shown = LARGE_MOTION_SHOWN if shown is None else shown
    for index, (case, rows) in enumerate(results):
        ob = measure.new_mesh_object(f"picture {index}", case.vertices, case.triangles)
        shapes = [case.vertices] + [rows[method]["positions"] for method in shown]
        labels = ["rest S"]
        labels += [f"{name}\nlargest stretch {rows[method]['largest']:.2f}" for method, name in shown.items()]
        paths = [out_dir / "frames" / f"{prefix}_case{index}_{k}.png" for k in range(len(shapes))]
        render.render_positions(ob, shapes, paths, resolution=(360, 360))
        slug = case.mesh.split(" (")[0].replace(",", "").replace(" ", "_")
        sheet = render.contact_sheet(paths, labels, out_dir / f"{prefix}_{slug}.png", title=case.mesh)
        measure.remove_objects([ob])
        print(f"picture {sheet}", flush=True)
