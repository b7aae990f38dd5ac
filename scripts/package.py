"""Build the Detail Deform extension: one zip per platform in dist/, with the solver wheels bundled.

    make package            (= python -m scripts.package --dist dist)

Steps, each skipped when already done:
1. ``pip download`` the wheels of scipy, libigl, cvxopt, cholespy, numba and llvmlite (never numpy:
   Blender ships it) for every platform and for both Pythons Blender uses (3.11: Blender 4.2 to 5.0;
   3.13: Blender 5.1 on; Intel macOS only 3.11: Blender 4.5 is its last release) into wheels/. What
   pip chose is remembered in wheels/.resolved.json, so a re-run asks no index.
2. Write that exact list into ``wheels = [...]`` of blender_manifest.toml (between its BEGIN/END marks).
3. ``blender_ext.py validate`` and ``blender_ext.py build --split-platforms`` (Blender's own tool, from the
   bpy module of this interpreter); Blender puts each platform's wheels and ``platforms`` into its zip.

Pins: the cp311 wheels use requirements-blender-4.2.txt (they must load beside Blender 4.2's numpy 1.24.3,
so scipy 1.15.3 there); the cp313 wheels use requirements.txt (scipy 1.17.1). Any failure prints one
line ``package: error: ...`` and exits with 2.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
WHEELS = ROOT / "wheels"
DIST = ROOT / "dist"
MANIFEST = ROOT / "blender_manifest.toml"
RESOLVED = WHEELS / ".resolved.json"

# What the extension bundles (distribution names as pip and requirements files spell them).
BUNDLED = ("scipy", "libigl", "cvxopt", "cholespy", "numba", "llvmlite")

# Python of the Blender versions served -> the requirements file whose pins its wheels take.
PYTHONS = {
    "3.11": "requirements-blender-4.2.txt",
    "3.13": "requirements.txt",
}

# Blender platform -> pip platform tags, oldest first: pip prefers a tag listed earlier, so each package
# gets its most widely compatible wheel (macOS tags are expanded by pip down to older releases).
#: Platforms whose Blender releases run only some of PYTHONS: Blender 4.5 LTS is the last for Intel
#: Macs, so no Blender there has Python 3.13 (and numba has no Intel macOS wheel for it).
PLATFORM_PYTHONS = {"macos-x64": ("3.11",)}

PLATFORMS = {
    "linux-x64": ["manylinux_2_17_x86_64", "manylinux2014_x86_64", "manylinux_2_28_x86_64"],
    "windows-x64": ["win_amd64"],
    "macos-arm64": [f"macosx_{v}_0_arm64" for v in (11, 12, 13, 14, 15)],
    "macos-x64": ["macosx_10_9_x86_64", "macosx_10_13_x86_64"] + [f"macosx_{v}_0_x86_64" for v in (11, 12, 13, 14, 15)],
}

BEGIN_MARK = "# BEGIN wheels: written by scripts/package.py (make package); change the pins, not this list."
END_MARK = "# END wheels"

# Top-level names that never go into the zip (mirrors [build] paths_exclude_pattern; used for staleness).
_NOT_SHIPPED = {"tests", "benchmarks", "scripts", "sample_blends", "data", "out", "dist", "wheels", "Makefile"}


class PackageError(Exception):
    """One-line failure shown to the user."""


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


def resolve_wheels(platforms=None, log=print) -> list[tuple[str, str, str]]:
    """Make sure every wheel is in wheels/; return sorted ``(platform, python, filename)``.

    A (python, platform) already resolved with the same pins and tags, whose files are all present,
    costs no pip call.
    """
    platforms = list(PLATFORMS) if platforms is None else list(platforms)
    WHEELS.mkdir(exist_ok=True)
    resolved = _load_resolved()
    out = []
    for python, req_file in PYTHONS.items():
        pins = read_pins(ROOT / req_file)
        reqs = [f"{name}=={pins[name]}" for name in BUNDLED]
        for platform in platforms:
            if python not in PLATFORM_PYTHONS.get(platform, PYTHONS):
                continue
            key = f"cp{python.replace('.', '')} {platform} {' '.join(reqs)} {' '.join(PLATFORMS[platform])}"
            files = resolved.get(key)
            if not files or not all((WHEELS / f).is_file() for f in files):
                log(f"package: fetching {len(reqs)} wheels for cp{python.replace('.', '')} {platform}")
                files = _pip_download(python, platform, reqs)
                resolved[key] = files
                RESOLVED.write_text(json.dumps(resolved, indent=1, sort_keys=True) + "\n")
            out.extend((platform, python, f) for f in files)
    return sorted(set(out))


def manifest_text_with_wheels(text: str, wheels: list[tuple[str, str, str]], platforms: list[str]) -> str:
    """The manifest text with its generated ``platforms``/``wheels`` block replaced (or inserted)."""
    lines = [BEGIN_MARK, "platforms = [" + ", ".join(f'"{p}"' for p in platforms) + "]", "wheels = ["]
    last = None
    for platform, python, filename in wheels:
        if (platform, python) != last:
            lines.append(f"  # {platform}, Python {python}")
            last = (platform, python)
        lines.append(f'  "./wheels/{filename}",')
    lines += ["]", END_MARK]
    block = "\n".join(lines) + "\n"
    pattern = re.compile(re.escape(BEGIN_MARK) + r".*?" + re.escape(END_MARK) + r"\n?", re.S)
    if pattern.search(text):
        return pattern.sub(lambda _m: block, text, count=1)
    table = re.search(r"^\[", text, re.M)
    at = table.start() if table else len(text)
    head = text[:at].rstrip("\n") + "\n\n"
    return head + block + "\n" + text[at:]


def write_manifest(wheels: list[tuple[str, str, str]], platforms=None) -> bool:
    """Write the wheel list into blender_manifest.toml; True when the file changed."""
    platforms = sorted(PLATFORMS) if platforms is None else sorted(platforms)
    text = MANIFEST.read_text()
    new = manifest_text_with_wheels(text, wheels, platforms)
    try:
        tomllib.loads(new)
    except tomllib.TOMLDecodeError as ex:
        raise PackageError(f"blender_manifest.toml would not parse after writing the wheels: {ex}") from ex
    if new == text:
        return False
    MANIFEST.write_text(new)
    return True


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
    data = tomllib.loads(MANIFEST.read_text())
    return data["id"], data["version"]


def zip_path(platform: str, dist: Path = DIST) -> Path:
    pkg_id, version = manifest_id_version()
    return dist / f"{pkg_id}-{version}-{platform.replace('-', '_')}.zip"


def newest_source_mtime(wheels: list[tuple[str, str, str]] = ()) -> float:
    """Newest modification time of what goes into a zip (the add-on tree, manifest, bundled wheels)."""
    newest = MANIFEST.stat().st_mtime
    for path in ROOT.iterdir():
        name = path.name
        if name.startswith(".") or name in _NOT_SHIPPED or name.startswith("requirements") or name.endswith(".zip"):
            continue
        files = [path] if path.is_file() else path.rglob("*")
        for f in files:
            if "__pycache__" in f.parts or not f.is_file():
                continue
            newest = max(newest, f.stat().st_mtime)
    for _platform, _python, filename in wheels:
        newest = max(newest, (WHEELS / filename).stat().st_mtime)
    return newest


def ensure_packages(dist: Path = DIST, force: bool = False, log=print) -> dict[str, Path]:
    """Fetch, list, validate and build; return {platform: zip}. Rebuilds only when a zip is stale."""
    wheels = resolve_wheels(log=log)
    if write_manifest(wheels):
        log("package: wrote the wheel list into blender_manifest.toml")
    _run_blender_ext("validate", str(ROOT))
    zips = {platform: zip_path(platform, dist) for platform in sorted(PLATFORMS)}
    newest = newest_source_mtime(wheels)
    if not force and all(z.is_file() and z.stat().st_mtime > newest for z in zips.values()):
        log("package: zips are up to date")
        return zips
    dist.mkdir(parents=True, exist_ok=True)
    pkg_id, _version = manifest_id_version()
    for old in dist.glob(f"{pkg_id}-*.zip"):
        old.unlink()
    _run_blender_ext("build", "--source-dir", str(ROOT), "--output-dir", str(dist), "--split-platforms")
    missing = [str(z) for z in zips.values() if not z.is_file()]
    if missing:
        raise PackageError(f"blender_ext.py build did not produce {', '.join(missing)}")
    return zips


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dist", type=Path, default=DIST, help="output folder for the zips (default dist/)")
    parser.add_argument("--force", action="store_true", help="rebuild the zips even when they are up to date")
    args = parser.parse_args(argv)
    try:
        zips = ensure_packages(dist=args.dist.resolve(), force=args.force)
    except PackageError as ex:
        print(f"package: error: {ex}", file=sys.stderr)
        return 2
    except OSError as ex:
        print(f"package: error: {ex}", file=sys.stderr)
        return 2
    for platform, z in zips.items():
        print(f"{z.relative_to(ROOT) if z.is_relative_to(ROOT) else z}  {z.stat().st_size / 1e6:.1f} MB  ({platform})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
