"""Test set-up: Blender as a Python module, with the extension enabled the way Blender loads one.

An extension repository points at a temporary folder holding ``detail_deform`` (a link to this
checkout), and ``addon_utils.enable`` loads it as ``bl_ext.<repo>.detail_deform``, so the add-on
runs under the package name, manifest and import rules of a real installation.
"""

import os
import sys
import tempfile
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parents[1]
REPO_MODULE = "detail_deform_tests"
ADDON_MODULE = f"bl_ext.{REPO_MODULE}.detail_deform"

# Blender keeps its user configuration here during the tests, not in the user's home.
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="detail_deform_user_"))


@pytest.fixture(scope="session")
def extension():
    """Enable the extension once per session; return its top module (``bl_ext.<repo>.detail_deform``)."""
    import addon_utils
    import bpy

    folder = tempfile.mkdtemp(prefix="detail_deform_repo_")
    os.symlink(REPOSITORY, os.path.join(folder, "detail_deform"))
    bpy.context.preferences.extensions.repos.new(
        name=REPO_MODULE, module=REPO_MODULE, custom_directory=folder, source="USER"
    )
    module = addon_utils.enable(ADDON_MODULE, default_set=True, handle_error=_raise)
    assert module is not None and hasattr(bpy.types.Object, "detail_deform")
    yield module
    addon_utils.disable(ADDON_MODULE, default_set=True)


def _raise(error):
    raise error


@pytest.fixture
def empty_scene(extension):
    """An empty scene with the extension enabled."""
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    return bpy.context.scene


@pytest.fixture
def glue(extension):
    """The add-on's Blender-side package, as Blender imported it (``...detail_deform.deform_addon``)."""
    return sys.modules[f"{ADDON_MODULE}.deform_addon"]


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    """Flush pytest's closing summary to the log before the interpreter's exit handlers run.

    The summary sits in the block-buffered stdout of a file or pipe until Python flushes it, which it
    does only after the atexit handlers; the bpy module registers its own (Blender's shutdown), and an
    exit from inside one would end the process with the summary unwritten.
    """
    sys.stdout.flush()
    sys.stderr.flush()
