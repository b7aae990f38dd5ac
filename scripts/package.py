"""Build the Detail Deform extension: one zip per Blender range and platform in dist/, wheels bundled.

    make package            (= python -m scripts.package --dist dist)

Each zip carries the wheels of one Python only, so ``BUILDS`` cuts the Blender versions by their Python:

    detail_deform-<version>-blender4.2-5.0-<platform>.zip        Python 3.11 (cp311), Blender 4.2 to 5.0:
        linux_x64, windows_x64, macos_arm64, macos_x64 (Intel Macs: Blender 4.5 LTS is their last)
    detail_deform-<version>-blender5.1-and-later-<platform>.zip  Python 3.13 (cp313), Blender 5.1 on:
        linux_x64, windows_x64, macos_arm64

Each range's manifest says ``blender_version_min`` and ``blender_version_max`` (exclusive), so Blender
and its extensions platform refuse or skip the other range's zip. One zip with both Pythons' wheels was
278 MB on Linux, mostly two llvmlites; now every zip is at most 140 MB (CONTRIBUTING.md, "Packaging").

Steps, each skipped when already done:
1. ``pip download`` the wheels of scipy, libigl, cvxopt, cholespy, numba and llvmlite (never numpy:
   Blender ships it) for every build's Python and platforms into wheels/. What pip chose is remembered in
   wheels/.resolved.json, so a re-run asks no index.
2. Per build, stage the shipped files (hard links) with a manifest of its own: blender_manifest.toml plus
   its range, ``platforms`` and ``wheels``. The source manifest holds what all builds share.
3. ``blender_ext.py validate`` and ``blender_ext.py build --split-platforms`` on each stage (Blender's own
   tool, from the bpy module of this interpreter); Blender puts each platform's wheels into its zip.
4. Fail when a zip is over ``MAX_ZIP_BYTES`` (200 MB), so the next dependency cannot grow it unnoticed.

Pins: the cp311 wheels use requirements-blender-4.2.txt (they must load beside Blender 4.2's numpy 1.24.3,
so scipy 1.15.3 there); the cp313 wheels use requirements.txt (scipy 1.17.1). Any failure prints one
line ``package: error: ...`` and exits with 2.
"""

from __future__ import annotations

import argparse
import fnmatch
import importlib.util
import itertools
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib
import zipfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
WHEELS = ROOT / "wheels"
DIST = ROOT / "dist"
MANIFEST = ROOT / "blender_manifest.toml"
RESOLVED = WHEELS / ".resolved.json"

# What the extension bundles (distribution names as pip and requirements files spell them).
BUNDLED = ("scipy", "libigl", "cvxopt", "cholespy", "numba", "llvmlite")

#: The largest zip allowed (bytes): every artist downloads it, and an upload limit must not be near.
MAX_ZIP_BYTES = 200 * 10**6


@dataclass(frozen=True)
class Build:
    """One Blender range: the Python its Blenders run, the pins of its wheels, the platforms it serves."""

    name: str  # in the zip's name: <id>-<version>-<name>-<platform>.zip
    python: str
    requirements: str
    blender_min: str
    blender_max: str | None  # exclusive, as blender_version_max; None: no upper bound
    platforms: tuple[str, ...]

    @property
    def label(self) -> str:
        """The range as a person reads it: ``Blender 4.2 to 5.0``, ``Blender 5.1 and later``."""
        low = _short_version(self.blender_min)
        if self.blender_max is None:
            return f"Blender {low} and later"
        major, minor, _patch = (int(part) for part in self.blender_max.split("."))
        # blender_version_max is exclusive: below 5.1.0 is "to 5.0", below 5.0.0 "to 4.x".
        high = f"{major}.{minor - 1}" if minor > 0 else f"{major - 1}.x"
        return f"Blender {low} to {high}"

    def serves(self, blender_version: tuple[int, ...]) -> bool:
        """Whether Blender ``(major, minor, patch)`` installs this build (as Blender compares them)."""
        version = tuple(blender_version[:3])
        if version < _version_tuple(self.blender_min):
            return False
        return self.blender_max is None or version < _version_tuple(self.blender_max)


#: Oldest range first; each range's max is the next one's min. Blender 5.1 moved to Python 3.13.
#: Intel Macs: Blender 4.5 LTS is their last, so no Blender there has 3.13 (nor numba a wheel for it).
BUILDS = (
    Build(
        name="blender4.2-5.0",
        python="3.11",
        requirements="requirements-blender-4.2.txt",
        blender_min="4.2.0",
        blender_max="5.1.0",
        platforms=("linux-x64", "macos-arm64", "macos-x64", "windows-x64"),
    ),
    Build(
        name="blender5.1-and-later",
        python="3.13",
        requirements="requirements.txt",
        blender_min="5.1.0",
        blender_max=None,
        platforms=("linux-x64", "macos-arm64", "windows-x64"),
    ),
)

# Blender platform -> pip platform tags, oldest first: pip prefers a tag listed earlier, so each package
# gets its most widely compatible wheel (macOS tags are expanded by pip down to older releases).
PLATFORMS = {
    "linux-x64": ["manylinux_2_17_x86_64", "manylinux2014_x86_64", "manylinux_2_28_x86_64"],
    "windows-x64": ["win_amd64"],
    "macos-arm64": [f"macosx_{v}_0_arm64" for v in (11, 12, 13, 14, 15)],
    "macos-x64": ["macosx_10_9_x86_64", "macosx_10_13_x86_64"] + [f"macosx_{v}_0_x86_64" for v in (11, 12, 13, 14, 15)],
}

# Keys of the source manifest that package.py writes per build; the source must not set them.
_PER_BUILD_KEYS = ("blender_version_max", "platforms", "wheels")


class PackageError(Exception):
    """One-line failure shown to the user."""


def check_builds(builds=BUILDS) -> None:
    """``builds`` cover one run of Blender versions, oldest first, without overlap (a Blender gets one zip).

    Blender's tool only warns when two zips of one id overlap; an overlap would hand a Blender either one.
    """
    for older, newer in itertools.pairwise(builds):
        if older.blender_max is None or _version_tuple(older.blender_max) != _version_tuple(newer.blender_min):
            raise PackageError(f"build {older.name} must end (blender_max) where {newer.name} starts")
    for build in builds:
        if build.blender_max is not None and _version_tuple(build.blender_max) <= _version_tuple(build.blender_min):
            raise PackageError(f"build {build.name} ends before it starts")
        unknown = [p for p in build.platforms if p not in PLATFORMS]
        if unknown:
            raise PackageError(f"build {build.name} names unknown platforms {', '.join(unknown)}")


def _version_tuple(version: str) -> tuple[int, int, int]:
    return tuple(int(part) for part in version.split("."))


def _short_version(version: str) -> str:
    major, minor, patch = _version_tuple(version)
    return f"{major}.{minor}" if patch == 0 else version


def build_for_blender(blender_version: tuple[int, ...]) -> Build:
    """The build that Blender ``(major, minor, patch)`` gets (the one whose range holds it)."""
    for build in BUILDS:
        if build.serves(blender_version):
            return build
    raise PackageError(f"no build serves Blender {'.'.join(map(str, blender_version[:3]))}")


def read_pins(requirements: Path) -> dict[str, str]:
    """``name==version`` pins of the bundled packages in one requirements file."""
    if not requirements.is_file():
        raise PackageError(f"{requirements.name} is missing")
    pins = {}
    for line in requirements.read_text().splitlines():
        m = re.match(r"\s*([A-Za-z0-9_.-]+)\s*==\s*([^\s#;]+)", line)
        if m and m.group(1).lower() in BUNDLED:
            pins[m.group(1).lower()] = m.group(2)
    missing = [name for name in BUNDLED if name not in pins]
    if missing:
        raise PackageError(f"{requirements.name} pins no {', '.join(missing)} (need name==version)")
    return pins


def _load_resolved() -> dict[str, list[str]]:
    try:
        return json.loads(RESOLVED.read_text())
    except (OSError, ValueError):
        return {}


def _dist_name(wheel_filename: str) -> str:
    return wheel_filename.split("-", 1)[0].lower().replace("_", "-")


def _pip_download(python: str, platform: str, reqs: list[str]) -> list[str]:
    what = f"cp{python.replace('.', '')} {platform}"
    cmd = [
        sys.executable,
        "-m",
        "pip",
        "download",
        "--disable-pip-version-check",
        "--no-input",
        "--progress-bar",
        "off",
        "--retries",
        "1",
        "--timeout",
        "20",
        "--only-binary=:all:",
        "--no-deps",
        "--python-version",
        python,
        "--implementation",
        "cp",
        *[arg for tag in PLATFORMS[platform] for arg in ("--platform", tag)],
        "-d",
        str(WHEELS),
        *reqs,
    ]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    except subprocess.TimeoutExpired as ex:
        raise PackageError(f"pip download timed out for {what}") from ex
    if proc.returncode != 0:
        errors = [ln.strip() for ln in (proc.stderr + proc.stdout).splitlines() if ln.startswith("ERROR:")]
        why = errors[0] if errors else f"pip exited with {proc.returncode}"
        hint = " (no network to the package index, or no such wheel)" if "from versions: none" in why else ""
        raise PackageError(f"pip could not fetch {' '.join(reqs)} for {what}{hint}: {why}")
    files = []
    for line in proc.stdout.splitlines():
        m = re.search(r"(?:Saved|File was already downloaded)\s+(\S+\.whl)\s*$", line)
        if m:
            files.append(Path(m.group(1)).name)
    got = {_dist_name(f) for f in files}
    want = {r.split("==")[0] for r in reqs}
    if got != want or len(files) != len(reqs):
        raise PackageError(f"pip download for {what} gave {files}, expected {sorted(want)}")
    return sorted(files)


def resolve_wheels(build: Build, platforms=None, log=print) -> list[tuple[str, str]]:
    """Make sure every wheel of ``build`` is in wheels/; return sorted ``(platform, filename)``.

    platforms: a subset of the build's (default all of them). A (python, platform) already resolved with
    the same pins and tags, whose files are all present, costs no pip call.
    """
    platforms = build.platforms if platforms is None else [p for p in build.platforms if p in platforms]
    WHEELS.mkdir(exist_ok=True)
    resolved = _load_resolved()
    pins = read_pins(ROOT / build.requirements)
    reqs = [f"{name}=={pins[name]}" for name in BUNDLED]
    tag = f"cp{build.python.replace('.', '')}"
    out = []
    for platform in platforms:
        key = f"{tag} {platform} {' '.join(reqs)} {' '.join(PLATFORMS[platform])}"
        files = resolved.get(key)
        if not files or not all((WHEELS / f).is_file() for f in files):
            log(f"package: fetching {len(reqs)} wheels for {tag} {platform}")
            files = _pip_download(build.python, platform, reqs)
            resolved[key] = files
            RESOLVED.write_text(json.dumps(resolved, indent=1, sort_keys=True) + "\n")
        out.extend((platform, f) for f in files)
    return sorted(set(out))


def _source_manifest() -> tuple[str, dict]:
    """The source manifest's text and data, checked to leave the per-build keys to this script."""
    try:
        text = MANIFEST.read_text()
        data = tomllib.loads(text)
    except OSError as ex:
        raise PackageError(f"cannot read blender_manifest.toml: {ex}") from ex
    except tomllib.TOMLDecodeError as ex:
        raise PackageError(f"blender_manifest.toml does not parse: {ex}") from ex
    written = [key for key in _PER_BUILD_KEYS if key in data]
    if written:
        raise PackageError(f"blender_manifest.toml sets {', '.join(written)}; scripts/package.py writes them per build")
    if data.get("blender_version_min") != BUILDS[0].blender_min:
        raise PackageError(
            f"blender_manifest.toml's blender_version_min is {data.get('blender_version_min')!r}, "
            f"but the oldest build of scripts/package.py starts at {BUILDS[0].blender_min!r}"
        )
    return text, data


def build_manifest_text(text: str, build: Build, wheels: list[tuple[str, str]]) -> str:
    """The manifest of one build: the source's, with its range and a generated platforms/wheels block."""
    lines = [f'blender_version_min = "{build.blender_min}"']
    if build.blender_max is not None:
        lines.append(f'blender_version_max = "{build.blender_max}"  # exclusive: {build.label}')
    text, count = re.subn(r"^blender_version_min\s*=.*$", lambda _m: "\n".join(lines), text, count=1, flags=re.M)
    if count != 1:
        raise PackageError("blender_manifest.toml has no blender_version_min line")
    block = [
        f"# Written by scripts/package.py for {build.label} (Python {build.python}).",
        "platforms = [" + ", ".join(f'"{p}"' for p in sorted(build.platforms)) + "]",
        "wheels = [",
    ]
    last = None
    for platform, filename in wheels:
        if platform != last:
            block.append(f"  # {platform}")
            last = platform
        block.append(f'  "./wheels/{filename}",')
    block.append("]")
    table = re.search(r"^\[", text, re.M)
    at = table.start() if table else len(text)
    new = text[:at].rstrip("\n") + "\n\n" + "\n".join(block) + "\n\n" + text[at:]
    try:
        tomllib.loads(new)
    except tomllib.TOMLDecodeError as ex:
        raise PackageError(f"the manifest of {build.name} would not parse: {ex}") from ex
    return new


def _excluded(data: dict):
    """``(top-level patterns, patterns at any depth)`` of the manifest's ``[build] paths_exclude_pattern``.

    Only the forms used here: ``/name``, ``/name/``, ``/glob*`` (top level) and ``name/`` (anywhere).
    """
    top, anywhere = [], []
    for pattern in data.get("build", {}).get("paths_exclude_pattern", []):
        if pattern.startswith("/") and "/" not in pattern.strip("/"):
            top.append(pattern.strip("/"))
        elif not pattern.startswith("/") and "/" not in pattern.rstrip("/"):
            anywhere.append(pattern.rstrip("/"))
    return top, anywhere


def shipped_paths(data: dict) -> list[Path]:
    """Top-level files and folders of the checkout that go into a zip (besides manifest and wheels)."""
    top, _anywhere = _excluded(data)
    return sorted(
        path
        for path in ROOT.iterdir()
        if path.name != MANIFEST.name and not any(fnmatch.fnmatchcase(path.name, p) for p in top)
    )


def _link_or_copy(source, target):
    """Hard-link ``source`` to ``target`` (a stage costs no copy), or copy it across file systems."""
    try:
        os.link(source, target)
    except OSError:
        shutil.copy2(source, target)
    return target


def _stage(stage: Path, data: dict, manifest_text: str, wheels: list[tuple[str, str]]) -> None:
    """Fill ``stage`` with what one build's zip holds, as a source folder for ``blender_ext.py build``."""
    _top, anywhere = _excluded(data)
    ignore = shutil.ignore_patterns(*anywhere)
    for path in shipped_paths(data):
        if path.is_dir():
            shutil.copytree(path, stage / path.name, ignore=ignore, copy_function=_link_or_copy)
        else:
            _link_or_copy(path, stage / path.name)
    (stage / "wheels").mkdir()
    for _platform, filename in wheels:
        _link_or_copy(WHEELS / filename, stage / "wheels" / filename)
    (stage / MANIFEST.name).write_text(manifest_text)


def blender_ext() -> Path:
    """Blender's extension tool inside the bpy module of this interpreter."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise PackageError(f"no bpy module for {sys.executable}; run `make venv` first")
    for location in spec.submodule_search_locations:
        found = sorted(Path(location).glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
        if found:
            return found[-1]
    raise PackageError("blender_ext.py not found inside the bpy module")


def _run_blender_ext(*args: str) -> str:
    proc = subprocess.run([sys.executable, str(blender_ext()), *args], capture_output=True, text=True, timeout=1200)
    output = (proc.stdout + proc.stderr).strip()
    if proc.returncode != 0:
        why = "; ".join(ln.strip() for ln in output.splitlines() if ln.strip()) or f"exit {proc.returncode}"
        raise PackageError(f"blender_ext.py {args[0]} failed: {why[:400]}")
    return output


def manifest_id_version() -> tuple[str, str]:
    _text, data = _source_manifest()
    return data["id"], data["version"]


def zip_path(build: Build, platform: str, dist: Path = DIST) -> Path:
    """Where ``blender_ext.py build --output-filepath <id>-<version>-<build>.zip`` puts a platform's zip."""
    pkg_id, version = manifest_id_version()
    return dist / f"{pkg_id}-{version}-{build.name}-{platform.replace('-', '_')}.zip"


def newest_source_mtime(data: dict, wheels=()) -> float:
    """Newest modification time of what goes into a zip (the add-on tree, manifest, bundled wheels)."""
    _top, anywhere = _excluded(data)
    newest = MANIFEST.stat().st_mtime
    for path in shipped_paths(data):
        for f in [path] if path.is_file() else path.rglob("*"):
            if f.is_file() and not any(part in anywhere for part in f.relative_to(ROOT).parts):
                newest = max(newest, f.stat().st_mtime)
    for filename in wheels:
        newest = max(newest, (WHEELS / filename).stat().st_mtime)
    return newest


def _zip_is_current(path: Path, manifest_text: str, newest: float) -> bool:
    """A zip newer than its sources whose manifest is this build's (Blender appends its own lines)."""
    if not path.is_file() or path.stat().st_mtime <= newest:
        return False
    try:
        with zipfile.ZipFile(path) as zf:
            return zf.read(MANIFEST.name).decode("utf-8").startswith(manifest_text)
    except (OSError, KeyError, zipfile.BadZipFile, UnicodeDecodeError):
        return False


def ensure_packages(dist: Path = DIST, force: bool = False, log=print) -> dict[tuple[str, str], Path]:
    """Fetch, stage, validate and build; return ``{(build name, platform): zip}``.

    A build is rebuilt only when one of its zips is missing, older than its sources or made from another
    manifest. Zips of this extension in ``dist`` that no build makes (an older version or layout) go.
    """
    check_builds()
    text, data = _source_manifest()
    pkg_id = data["id"]
    zips: dict[tuple[str, str], Path] = {}
    for build in BUILDS:
        wheels = resolve_wheels(build, log=log)
        manifest_text = build_manifest_text(text, build, wheels)
        wanted = {platform: zip_path(build, platform, dist) for platform in build.platforms}
        zips.update({(build.name, platform): z for platform, z in wanted.items()})
        newest = newest_source_mtime(data, [filename for _platform, filename in wheels])
        if not force and all(_zip_is_current(z, manifest_text, newest) for z in wanted.values()):
            log(f"package: {build.name} is up to date")
            continue
        dist.mkdir(parents=True, exist_ok=True)
        log(f"package: building {build.name} ({build.label}, Python {build.python})")
        with tempfile.TemporaryDirectory(prefix=f".stage-{build.name}-", dir=dist) as stage:
            _stage(Path(stage), data, manifest_text, wheels)
            _run_blender_ext("validate", stage)
            for z in wanted.values():
                z.unlink(missing_ok=True)
            output = dist / f"{pkg_id}-{data['version']}-{build.name}.zip"
            _run_blender_ext("build", "--source-dir", stage, "--output-filepath", str(output), "--split-platforms")
        missing = [z.name for z in wanted.values() if not z.is_file()]
        if missing:
            raise PackageError(f"blender_ext.py build did not produce {', '.join(missing)}")
    if dist.is_dir():
        for old in dist.glob(f"{pkg_id}-*.zip"):
            if old not in zips.values():
                old.unlink()
    too_big = [
        f"{z.name} is {z.stat().st_size / 1e6:.1f} MB" for z in zips.values() if z.stat().st_size > MAX_ZIP_BYTES
    ]
    if too_big:
        raise PackageError(
            f"{'; '.join(too_big)}: over the {MAX_ZIP_BYTES / 1e6:.0f} MB limit (CONTRIBUTING.md, Packaging)"
        )
    return zips


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dist", type=Path, default=DIST, help="output folder for the zips (default dist/)")
    parser.add_argument("--force", action="store_true", help="rebuild the zips even when they are up to date")
    args = parser.parse_args(argv)
    try:
        zips = ensure_packages(dist=args.dist.resolve(), force=args.force)
    except (PackageError, OSError) as ex:
        print(f"package: error: {ex}", file=sys.stderr)
        return 2
    labels = {build.name: build.label for build in BUILDS}
    for (name, platform), z in zips.items():
        shown = z.relative_to(ROOT) if z.is_relative_to(ROOT) else z
        print(f"{shown}  {z.stat().st_size / 1e6:.1f} MB  ({labels[name]}, {platform})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
