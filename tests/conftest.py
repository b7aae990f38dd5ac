"""What every test shares: nothing of Blender (``tests/core`` runs without bpy; ``tests/blender`` has its own
conftest that starts it)."""

import sys

import pytest


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    """Flush pytest's closing summary to the log before the interpreter's exit handlers run.

    The summary sits in the block-buffered stdout of a file or pipe until Python flushes it, which it
    does only after the atexit handlers; the bpy module registers its own (Blender's shutdown), and an
    exit from inside one would end the process with the summary unwritten.
    """
    sys.stdout.flush()
    sys.stderr.flush()
