"""The extension zip this Blender would get installs the way a user installs it, unpacks its wheels and works.

The zips come from scripts/package.py (rebuilt only when older than their sources; the wheels are
cached in wheels/): one per Blender range and platform. The test takes the linux-x64 zip of the range
that holds the running Blender (4.2 to 5.0: the cp311 wheels; 5.1 and later: cp313), and checks that
this Blender refuses the other ranges' zips (their blender_version_min/max). Blender runs in child
interpreters on a temporary ``BLENDER_USER_RESOURCES`` (it must be set before ``import bpy``, and other
tests in this process have imported bpy already): one session installs the zip, a second one (Blender
restarted) imports the bundled wheels, binds and poses.
"""

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

CHILD = r"""
import importlib, json, os, sys

stage, zip_path, expected, refused = sys.argv[1], sys.argv[2], json.loads(sys.argv[3]), json.loads(sys.argv[4])
user = os.environ["BLENDER_USER_RESOURCES"]
site = os.path.join(user, "extensions", ".local", "lib",
                    "python{}.{}".format(*sys.version_info[:2]), "site-packages")
ADDON = "bl_ext.user_default.detail_deform"

import bpy  # noqa: E402  (first: it puts Blender's modules such as addon_utils on sys.path)
import addon_utils  # noqa: E402
from mathutils import Vector  # noqa: E402


def operators_registered():
    for name in ("detail_deform_bind", "detail_deform_update", "detail_deform_reset"):
        getattr(bpy.ops.object, name).get_rna_type()  # KeyError when the operator is not registered


if stage == "install":
    # The other ranges' zips first: Blender reports the version and installs nothing.
    installed = os.path.join(user, "extensions", "user_default", "detail_deform")
    for other in refused:
        bpy.ops.extensions.package_install_files(filepath=other, repo="user_default", enable_on_install=True)
        assert not os.path.exists(installed), "Blender installed " + other + ", a zip for other Blender versions"
        assert ADDON not in bpy.context.preferences.addons, other
    result = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
    assert result == {"FINISHED"}, result
    assert ADDON in bpy.context.preferences.addons, "the extension is not enabled after the install"
    assert os.path.isdir(site), site
    for folder in ("scipy", "igl", "cvxopt", "cholespy", "numba", "llvmlite"):
        assert os.path.isdir(os.path.join(site, folder)), "no " + folder + " in " + site
    operators_registered()
    print("install stage passed")
    sys.exit(0)

# stage "use": a new session on the same user folder (Blender restarted). Blender puts the extensions'
# site-packages before the interpreter's here (on the install session it appends it, so there the
# venv's scipy would win). The bpy module does not load saved preferences: enable the add-on by name.
assert sys.path.index(site) < min(i for i, p in enumerate(sys.path) if p.endswith("site-packages") and p != site)
addon_utils.enable(ADDON, default_set=True, handle_error=lambda ex: (_ for _ in ()).throw(ex))
operators_registered()
import cholespy, cvxopt, igl, llvmlite, numba, scipy  # noqa: E401,E402
for module in (scipy, igl, cvxopt, cholespy, numba, llvmlite):
    where = os.path.realpath(module.__file__)
    assert where.startswith(os.path.realpath(site) + os.sep), module.__name__ + " came from " + where
assert scipy.__version__ == expected["scipy"], (scipy.__version__, expected)
assert numba.__version__ == expected["numba"], (numba.__version__, expected)
kernels = importlib.import_module(ADDON + ".deform_addon.core.kernels")
assert kernels.decoder() is not None, "the bundled numba does not compile the detail decode"
assert kernels.rigid_fit() is not None, "the bundled numba does not compile the rigid fit"

# One bind and one update on a grid: "fixed" has no Empty, "handle" follows its Empty up by 1.
bpy.ops.mesh.primitive_grid_add(x_subdivisions=8, y_subdivisions=8, size=2.0)
ob = bpy.context.active_object
rest = [v.co.copy() for v in ob.data.vertices]
fixed = [i for i, co in enumerate(rest) if co.x < -0.5]
handle = [i for i, co in enumerate(rest) if co.x > 0.5]
assert fixed and handle and len(fixed) + len(handle) < len(rest)
ob.vertex_groups.new(name="fixed").add(fixed, 1.0, "REPLACE")
ob.vertex_groups.new(name="handle").add(handle, 1.0, "REPLACE")
empty = bpy.data.objects.new("handle empty", None)
bpy.context.scene.collection.objects.link(empty)
empty.location = (1.0, 0.0, 0.0)
item = ob.detail_deform.handles.add()
item.vertex_group = "fixed"
item = ob.detail_deform.handles.add()
item.vertex_group = "handle"
item.empty = empty
for other in bpy.context.view_layer.objects:
    other.select_set(False)
ob.select_set(True)
bpy.context.view_layer.objects.active = ob
bpy.context.view_layer.update()

assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
empty.location.z += 1.0
bpy.context.view_layer.update()
assert bpy.ops.object.detail_deform_update() == {"FINISHED"}

moved = [v.co.copy() for v in ob.data.vertices]
for i in handle:
    assert (moved[i] - rest[i] - Vector((0.0, 0.0, 1.0))).length < 1e-5, (i, rest[i], moved[i])
for i in fixed:
    assert (moved[i] - rest[i]).length < 1e-5, (i, rest[i], moved[i])
print("use stage passed:", len(handle), "handle and", len(fixed), "fixed vertices")
"""


def _package_module():
    """scripts/package.py, loaded from its file (the tests do not rely on the repository root being on sys.path)."""
    spec = importlib.util.spec_from_file_location("detail_deform_package", ROOT / "scripts" / "package.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_zip_installs_unpacks_wheels_and_deforms(tmp_path):
    import bpy

    package = _package_module()
    try:
        zips = package.ensure_packages(log=lambda *_: None)
        build = package.build_for_blender(bpy.app.version)
    except package.PackageError as ex:
        raise AssertionError(f"could not build the extension zips: {ex}") from None
    python = "{}.{}".format(*sys.version_info[:2])
    assert build.python == python, f"Blender {bpy.app.version_string} gets the Python {build.python} zip, runs {python}"
    zip_path = zips[(build.name, "linux-x64")]
    refused = [str(z) for (name, platform), z in zips.items() if platform == "linux-x64" and name != build.name]
    assert refused, "only one Blender range is built: no other zip to refuse"
    bundled = {
        filename.split("-")[0]: filename.split("-")[1]
        for _platform, filename in package.resolve_wheels(build, platforms=["linux-x64"], log=lambda *_: None)
    }
    assert set(bundled) == set(package.BUNDLED), bundled

    script = tmp_path / "install_child.py"
    script.write_text(CHILD)
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    for stage in ("install", "use"):
        proc = subprocess.run(
            [sys.executable, str(script), stage, str(zip_path), json.dumps(bundled), json.dumps(refused)],
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
            cwd=tmp_path,
        )
        report = f"{stage} stage failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
        assert proc.returncode == 0, report
        assert f"{stage} stage passed" in proc.stdout, report
