"""Deform a mesh file from the command line, without Blender.

    python -m deform_addon.cli MESH --sel FILE.sel [--def FILE.def] -o OUT [--stage STAGE]
        [--detail-size L|auto] [--rotations linear|rigid]
    python -m deform_addon.cli MESH --handles FILE.json -o OUT [--stage STAGE] [...]

Without --detail-size and --rotations it runs the original method exactly (detail size 0, linear).

Writes one summary line on stdout; each deformer warning as ``warning: ...`` and a problem with the
input as one ``error: ...`` line (exit status 2) go through this module's logger to stderr.
"""

import argparse
import logging
import sys
import time

from .core import ROTATIONS, STAGES, Deformer
from .core.handle_files import read_def, read_handles, read_sel, survey_handles, survey_transforms
from .core.mesh_io import mesh_format, read_mesh, write_mesh
from .core.smooth_rest import DEFAULT_DETAIL_EDGES, default_detail_size
from .core.validation import check_measurable, check_mesh

log = logging.getLogger(__name__)

_EPILOG = f"""\
file formats:
  MESH, OUT   .off (ASCII OFF), .obj (v and f lines) or .ply (ascii or binary; OUT is
              written as ascii); the case of the extension does not matter. Polygons are
              split into triangle fans; OUT keeps the vertex order of MESH and writes every
              coordinate exactly, so unmoved vertices are bit-identical.
  --sel       deformation-survey labels: '#' comment lines, then one integer per vertex:
              0 fixed (stays at rest), 1 free (solved for), 2 handle (moved by --def).
  --def       '#' comment lines, then 16 numbers: a 4x4 row-major affine matrix T that
              moves the label-2 vertices, p' = T [p; 1]; identity when left out.
  --handles   JSON: {{"handle_ids": [one int per vertex: -1 free, 0..H-1 its handle],
                     "transforms": [H 4x4 row-major matrices; optional, identity],
                     "names": [H strings; optional]}}

stages: rest (the input), smooth (the smooth rest surface B), smooth_deformed (B' after
the move; smooth-deformed works too), result (the deformed mesh S' = B' + details; the default).

quality at large motions:
  --detail-size L   features smaller than L (mesh units) ride along as details, larger shape
                    stays in the smooth surface, so long thin parts do not collapse; 'auto' is
                    {DEFAULT_DETAIL_EDGES:g} mean edge lengths (the extension's default); 0, the default here, is
                    the original method exactly.
  --rotations R     linear (the original method, the default here) or rigid: as-rigid-as-
                    possible steps after the linear move, so bends and twists turn like a
                    rod (slower).

exit status: 0 done; 2 bad arguments or a file that cannot be read or written (one
'error:' line on stderr).

example:
  python -m deform_addon.cli data/course/bar.off --sel data/survey/bar.sel \\
      --def data/survey/bar.def -o bar-deformed.off
"""


def _parser():
    parser = argparse.ArgumentParser(
        prog="python -m deform_addon.cli",
        description="Deform a mesh with handles (multiresolution detail-preserving deformation).",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("mesh", metavar="MESH", help="the rest mesh (.off, .obj or .ply)")
    handles = parser.add_mutually_exclusive_group(required=True)
    handles.add_argument("--sel", metavar="FILE.sel", help="survey labels: 0 fixed, 1 free, 2 handle")
    handles.add_argument("--handles", metavar="FILE.json", help="multi-handle file: ids, transforms, names")
    parser.add_argument(
        "--def", dest="pose", metavar="FILE.def", help="the 4x4 transform of the label-2 handle (with --sel)"
    )
    parser.add_argument("-o", "--output", metavar="OUT", required=True, help="the mesh to write (.off, .obj or .ply)")
    parser.add_argument(
        "--stage",
        choices=STAGES,
        type=lambda name: name.replace("-", "_"),  # smooth-deformed, as the command line spelled it first
        default="result",
        help="the surface to write (default: %(default)s)",
    )
    parser.add_argument(
        "--detail-size",
        metavar="L",
        type=_detail_size,
        default=0.0,
        help=f"detail size in mesh units, or 'auto' ({DEFAULT_DETAIL_EDGES:g} mean edge lengths); default 0",
    )
    parser.add_argument(
        "--rotations", choices=ROTATIONS, default="linear", help="how B' follows rotations (default: %(default)s)"
    )
    return parser


def _detail_size(text):
    """argparse type of --detail-size: 'auto' or a finite length >= 0."""
    if text == "auto":
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a length or 'auto', not {text!r}") from None
    if not (value >= 0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"expected a finite length of 0 or more, not {text!r}")
    return value


def _parse(argv):
    parser = _parser()
    args = parser.parse_args(argv)
    if args.pose is not None and args.sel is None:
        parser.error("--def goes with --sel; the transforms of --handles are in its JSON file")
    return args


def _handles(args, n_vertices):
    """Return ``(handle_ids (n,), transforms (H, 4, 4), notes)`` from --sel/--def or --handles."""
    if args.handles is not None:
        handle_ids, transforms, _names = read_handles(args.handles, n_vertices)
        return handle_ids, transforms, []
    handle_ids = survey_handles(read_sel(args.sel, n_vertices))
    matrix = read_def(args.pose) if args.pose is not None else None
    notes = []
    if matrix is not None and handle_ids.max() < 1:
        notes.append(f"{args.sel} has no handle (label 2) vertex, so {args.pose} has no effect.")
    return handle_ids, survey_transforms(handle_ids, matrix), notes


def _run(args):
    mesh_format(args.output)  # a bad output name fails before the work, not after
    vertices, triangles = read_mesh(args.mesh)
    handle_ids, transforms, notes = _handles(args, len(vertices))
    started = time.perf_counter()
    if args.detail_size == "auto":
        vertices, triangles = check_mesh(vertices, triangles)  # its sentences before the size measures the mesh
        check_measurable(vertices)
    detail_size = default_detail_size(vertices, triangles) if args.detail_size == "auto" else args.detail_size
    deformer = Deformer(vertices, triangles, handle_ids, detail_size=detail_size, rotations=args.rotations)
    bind_ms = 1e3 * (time.perf_counter() - started)
    started = time.perf_counter()
    surface = deformer.stage(args.stage, transforms)
    deform_ms = 1e3 * (time.perf_counter() - started)
    for warning in [*notes, *deformer.warnings]:
        log.warning(warning)
    write_mesh(args.output, surface, triangles)
    sys.stdout.write(
        f"{len(vertices)} vertices, {len(triangles)} triangles, {deformer.n_handles} handles, "
        f"bind {bind_ms:.1f} ms, deform {deform_ms:.1f} ms ({args.stage}), wrote {args.output}\n"
    )


class _LevelColon(logging.Formatter):
    """``warning: ...`` and ``error: ...``: the command line's lines on stderr."""

    def format(self, record):
        return f"{record.levelname.lower()}: {record.getMessage()}"


def main(argv=None):
    """Run the command line ``argv`` (default ``sys.argv[1:]``); return the exit status, 0 or 2."""
    try:
        args = _parse(argv)
    except SystemExit as stop:  # argparse: --help (0) or a usage error (2), already printed
        return stop.code if isinstance(stop.code, int) else 2
    to_stderr = logging.StreamHandler(sys.stderr)
    to_stderr.setFormatter(_LevelColon())
    log.addHandler(to_stderr)
    try:
        _run(args)
    except (ValueError, OSError) as error:
        log.error(" ".join(str(error).split()))
        return 2
    except MemoryError:
        log.error("not enough memory to bind this mesh with these handles.")
        return 2
    finally:
        log.removeHandler(to_stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
