"""The benchmarks' report: the machine it ran on, the speed table and the move-time plot."""

import argparse
import datetime
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from .measure import CORE, OURS, laplacian_name


def bench_parser(doc):
    """Return a benchmark's ``ArgumentParser``: its docstring's first line, and ``--out`` (a folder)."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/bench"))
    return parser


def parsed(parser, argv):
    """Return ``parser``'s arguments from argv, with the ``--out`` folder made."""
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    return args


def write_outputs(out, stem, title, started, machine, sections, data):
    """Write ``<stem>.md`` (a dated title, the machine, then the Markdown sections) and ``<stem>.json``
    (the machine, the date and ``data``, a dict) into ``out``; print the page; return its lines.

    started: ``time.perf_counter()`` when the benchmark began (the title says how long it took).
    """
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = [f"# {title} ({stamp}, {time.perf_counter() - started:.0f} s)", "", f"Machine: {machine}."]
    for section in sections:
        lines += ["", section]
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    (out / f"{stem}.json").write_text(json.dumps({"machine": machine, "date": stamp, **data}, indent=1))
    print("\n".join(lines))
    print(f"wrote {out / f'{stem}.md'}")
    return lines


def plain_rows(results):
    """The ``[(case, {method: row})]`` of a quality benchmark as JSON-ready rows, without positions."""
    return [
        {"case": case.mesh, "vertices": case.n_vertices, "method": method}
        | {key: value for key, value in row.items() if key != "positions"}
        for case, rows in results
        for method, row in rows.items()
    ]


def fmt(value, digits):
    return "n/a" if value is None else f"{value:.{digits}f}"


def ratio(value, reference):
    return "n/a" if value is None or not reference else f"{value / reference:.1f}x"


def markdown_table(rows):
    """The rows as a Markdown table, with ratios against the Detail Deform row of the same case."""
    ours = {(row["vertices"], row["handles"]): row for row in rows if row["method"] == OURS}
    lines = [
        "| vertices | handles | mesh | method | bind s | move ms (median) | bind ÷ ours | move ÷ ours "
        "| peak MB | handle error | note |",
        "| ---: | ---: | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for row in rows:
        reference = ours.get((row["vertices"], row["handles"]))
        if row["method"] == OURS or reference is None:
            bind_ratio = move_ratio = "1" if row["method"] == OURS else "n/a"
        else:
            bind_ratio = ratio(row["bind_s"], reference["bind_s"])
            move_ratio = ratio(row["move_ms"], reference["move_ms"])
        error = "" if row["handle_error"] is None else f"{row['handle_error']:.1e}"
        move = fmt(row["move_ms"], 1 if (row["move_ms"] or 0) < 100 else 0)
        lines.append(
            f"| {row['vertices']} | {row['handles']} | {row['mesh']} | {row['method']} | {fmt(row['bind_s'], 2)} "
            f"| {move} | {bind_ratio} | {move_ratio} | {fmt(row['peak_mb'], 0)} | {error} | {row['note']} |"
        )
    return "\n".join(lines)


def machine_description():
    """The processor, cores, memory, system, Python, bpy and numpy versions and the load at the start."""
    import bpy

    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        with open("/proc/meminfo") as meminfo:
            memory = int(meminfo.readline().split()[1])  # MemTotal, kB
    except (OSError, ValueError, IndexError):
        memory = None
    load = ", ".join(f"{value:.2f}" for value in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
    gigabytes = f"{memory / 2**20:.0f} GB RAM, " if memory else ""
    from deform_addon.core import kernels

    decode = kernels.describe()  # loads the kernel before any timing
    return (
        f"{model}, {os.cpu_count()} cores, {gigabytes}{platform.system()} {platform.release()}; "
        f"Python {platform.python_version()}, bpy {bpy.app.version_string}, numpy {np.__version__}, {decode}; "
        f"load average at start {load}; reference solve at start {reference_solve_ms():.1f} ms"
    )


#: The grid of ``reference_solve_ms``: side x side vertices.
REFERENCE_SIDE = 400


def reference_solve_ms(repeats=15):
    """Return the median time in ms of one fixed solve, the machine's pace at that moment.

    The solve is three columns through the project's solver (CHOLMOD), with a factor of a
    ``REFERENCE_SIDE`` squared grid's Laplacian (plus a small diagonal). That is the work that dominates
    a Rigid Update at 160k vertices. The machine drifts by up to 2.5 times between hours, so two runs'
    figures compare only beside their reference times.
    """
    import scipy.sparse as sp

    from deform_addon.core.solver import SparseCholesky

    path = sp.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(REFERENCE_SIDE, REFERENCE_SIDE))
    grid = sp.kron(path, sp.identity(REFERENCE_SIDE)) + sp.kron(sp.identity(REFERENCE_SIDE), path)
    factor = SparseCholesky((grid + 1e-3 * sp.identity(REFERENCE_SIDE**2)).tocsc())
    right_sides = np.random.default_rng(0).standard_normal((REFERENCE_SIDE**2, 3))
    factor.solve(right_sides)
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        factor.solve(right_sides)
        times.append(time.perf_counter() - started)
    return 1e3 * float(np.median(times))


def plot_move_times(rows, out_path):
    """Log-log plot of the median move time against vertices, per method and handle count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    styles = {OURS: ("tab:blue", "-", "o"), CORE: ("tab:cyan", ":", "."), laplacian_name(1): ("tab:red", "--", "s")}
    styles[laplacian_name(3)] = ("tab:orange", "--", "^")
    fig, axes = plt.subplots(figsize=(7.5, 5.2), dpi=110)
    for method, (color, line, marker) in styles.items():
        for n_handles, fill in ((2, color), (8, "white")):
            points = sorted(
                (row["vertices"], row["move_ms"])
                for row in rows
                if row["method"] == method and row["handles"] == n_handles and row["move_ms"]
            )
            if not points:
                continue
            x, y = zip(*points, strict=True)
            axes.plot(
                x, y, line, color=color, marker=marker, markerfacecolor=fill, label=f"{method}, {n_handles} handles"
            )
    axes.set_xscale("log")
    axes.set_yscale("log")
    axes.set_xlabel("vertices")
    axes.set_ylabel("median time per move (ms)")
    axes.set_title("Time per handle move in Blender (bpy 5.0, background)")
    axes.grid(True, which="both", alpha=0.3)
    axes.legend(fontsize=7.5, loc="upper left")
    fig.tight_layout()
    fig.savefig(out_path)
    plt.close(fig)
