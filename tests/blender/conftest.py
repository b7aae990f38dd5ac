"""Blender tests' set-up: Blender as a Python module, with the extension enabled the way Blender loads one.

``scripts.blender_session`` (shared with the scripts and benchmarks) points an extension repository at a
temporary folder holding ``detail_deform`` (a link to this checkout), and ``addon_utils.enable`` loads it
as ``bl_ext.<repo>.detail_deform``, so the add-on runs under the package name, manifest and import
rules of a real installation.
"""

import sys

import pytest

from scripts import blender_session

REPO_MODULE = "detail_deform_tests"
ADDON_MODULE = blender_session.addon_name(REPO_MODULE)

# Blender keeps its user configuration in a scratch folder during the tests, not in the user's home.
blender_session.private_user_folder()


@pytest.fixture(scope="session")
def extension():
    """Enable the extension once per session; return its top module (``bl_ext.<repo>.detail_deform``)."""
    name = blender_session.enable_extension(REPO_MODULE, handle_error=_raise)
    yield sys.modules[name]
    blender_session.disable_extension(name)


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
    return blender_session.glue()
