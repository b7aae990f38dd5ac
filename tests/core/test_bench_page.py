"""The benchmark page (``benchmarks/page.py``) assembled from small sample outputs of ``make bench``."""

import datetime

from benchmarks import page

NOW = datetime.datetime(2026, 12, 17, 6, 0, tzinfo=datetime.UTC)
QUALITY = """# Quality at large motions (2026-12-17 04:53 UTC, 75 s)

Machine: a test machine; Python 3.11.7, bpy 5.0.1.

| case | defaults (Auto, Rigid) |
| --- | ---: |
| bar | 1.10 / 1.09 / 0.90, 0 |

## Speed of the quality modes (2 handles, through the operators)

| case | method | bind s |
| --- | --- | ---: |
| bumpy grid 40k | ours: defaults (Auto, Rigid) | 1.36 |
"""
REAL = "# Real meshes pulled and turned (2026-12-17 04:51 UTC, 121 s)\n\nMachine: a test machine.\n\n| knight | 1.1 |\n"
LIVE = "# Live Edit with Rigid rotations (2026-12-17 05:40 UTC, 60 s)\n\nMachine: a test machine.\n\n| knight | 1.3 |\n"
RIGID = "# The defaults on large meshes (2026-12-17 07:40 UTC, 300 s)\n\nMachine: a test machine.\n\n| 1M | 0.9 |\n"
SPEED = "# Detail Deform against Laplacian Deform\n\nDate: 2026-12-17.\n\n| 10k | 2 |\n\n![move time](move_time.png)\n"


def make_bench(folder, outputs):
    """Write sample outputs (file name -> text) and the pictures the benchmarks write beside them."""
    folder.mkdir()
    for name, text in outputs.items():
        (folder / name).write_text(text)
    for picture in ("large_motion_bar.png", "large_motion_bumpy_tube_bent_90.png", "real_knight.png"):
        (folder / picture).write_bytes(b"\x89PNG " + picture.encode())
    if "table.md" in outputs:
        (folder / "move_time.png").write_bytes(b"\x89PNG plot")


def assemble(tmp_path, outputs):
    bench, docs = tmp_path / "bench", tmp_path / "docs"
    make_bench(bench, outputs)
    copied, missing = page.assemble(
        bench, docs / "benchmarks.md", docs / "images", now=NOW, version="9.9.9", revision="abc1234", packages="x 1"
    )
    return (docs / "benchmarks.md").read_text(), copied, missing, docs


def test_the_page_holds_every_output_with_its_machine_and_date_and_its_pictures(tmp_path):
    text, copied, missing, docs = assemble(
        tmp_path, {"quality.md": QUALITY, "real.md": REAL, "live.md": LIVE, "rigid.md": RIGID, "table.md": SPEED}
    )
    assert text.splitlines()[0] == page.OPENING
    assert "do not edit this page by hand" in page.OPENING
    assert "Generated on 2026-12-17 06:00 UTC" in text and "Detail Deform 9.9.9 at commit abc1234." in text
    assert missing == [] and "Missing" not in text
    # each output under its section, headings two levels down, tables and machine lines as written
    assert text.index("## Quality at large motions\n") < text.index("## Real meshes") < text.index("## Speed against")
    assert "### Quality at large motions (2026-12-17 04:53 UTC, 75 s)" in text
    assert "#### Speed of the quality modes" in text
    assert "| bar | 1.10 / 1.09 / 0.90, 0 |" in text and "| knight | 1.1 |" in text and "Date: 2026-12-17." in text
    assert text.count("Machine: a test machine") == 4 and "| knight | 1.3 |" in text and "| 1M | 0.9 |" in text
    assert text.index("## Live Edit") < text.index("## The defaults on large meshes") < text.index("## Speed against")
    # the linked plot and the sheets written beside the outputs are copied and linked from docs/images
    assert "![move time](images/move_time.png)" in text
    assert "![bumpy tube bent 90](images/large_motion_bumpy_tube_bent_90.png)" in text
    assert "![knight](images/real_knight.png)" in text
    assert sorted(copied) == sorted(
        ["large_motion_bar.png", "large_motion_bumpy_tube_bent_90.png", "real_knight.png", "move_time.png"]
    )
    assert (docs / "images" / "real_knight.png").read_bytes() == b"\x89PNG real_knight.png"


def test_a_missing_output_is_named_with_the_command_that_writes_it(tmp_path):
    outputs = {"quality.md": QUALITY, "real.md": REAL, "live.md": LIVE, "rigid.md": RIGID}
    text, copied, missing, _docs = assemble(tmp_path, outputs)
    assert missing == ["table.md"]
    assert "**Missing from this page:** the speed tables against Laplacian Deform" in text
    assert "`python -m benchmarks.bench_vs_laplacian --out out/bench`" in text
    assert "| bar | 1.10 / 1.09 / 0.90, 0 |" in text  # the outputs that are there still are
    assert "move_time.png" not in copied


def test_a_linked_picture_that_is_missing_is_said_not_linked(tmp_path):
    text, _copied, _missing, _docs = assemble(
        tmp_path,
        {
            "quality.md": QUALITY,
            "real.md": REAL,
            "live.md": LIVE,
            "rigid.md": RIGID,
            "table.md": SPEED + "\n![gone](gone.png)\n",
        },
    )
    assert "(picture `gone.png` missing)" in text and "images/gone.png" not in text


def test_headings_move_down_and_captions_come_from_file_names():
    assert page.demoted("# A\ntext # not a heading\n## B") == "### A\ntext # not a heading\n#### B"
    assert page.caption("out/large_motion_bumpy_tube_twisted_180.png", "large_motion_") == "bumpy tube twisted 180"
    assert page.anchor("Speed against Laplacian Deform") == "speed-against-laplacian-deform"
