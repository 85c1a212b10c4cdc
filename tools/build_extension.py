"""Build the Coupled Spine extension, one zip per platform, with Blender's own builder.

Run with any Python that has the ``bpy`` wheel installed::

    python tools/build_extension.py [--output-dir dist] [--platforms linux-x64 ...]

For each platform of the manifest's ``platforms`` (or of ``--platforms``) it stages a clean
copy of ``coupled_spine_addon/`` into ``build/stage/<platform>/coupled_spine`` (the ``solver``
symlink resolved into a real copy, no ``__pycache__``, no dotfiles, the compiled kernel of
that platform alone beside the kernel's C source) together with ``blender_manifest.toml``,
runs ``blender_ext.py build --split-platforms`` on it and keeps that platform's zip
(``coupled_spine-<version>-linux_x64.zip``: Blender's name, and its manifest with Blender's
generated ``platforms = ["linux-x64"]``; Blender's builder splits wheels by platform, not a
library of the package's own, so each platform is staged with its own), then checks it with
``blender_ext.py validate`` and :func:`check_zip`, and prints the zips' paths.  A platform
without its kernel built (``tools/dev.sh kernel``) is an error.  The exit code is non-zero on
any failure.
"""

from __future__ import annotations

import argparse
import glob
import importlib.util
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PACKAGE = REPO / "coupled_spine_addon"
MANIFEST = REPO / "blender_manifest.toml"
IGNORED = ("__pycache__", "*.pyc", "*.pyo", "tests", ".*", "*.blend1", "*.zip")
KERNEL = "solver/kernel"  #: the kernel's package inside the add-on's
LIBRARY_NAME = "coupled_spine_kernel"
#: Blender's platform names and their libraries' suffixes (as solver/kernel/loader.py).
SUFFIXES = {
    "linux-x64": ".so", "linux-arm64": ".so", "windows-x64": ".dll",
    "macos-arm64": ".dylib", "macos-x64": ".dylib",
}
#: The kernel's source, in every zip (its licence asks for it beside the binary).
KERNEL_SOURCES = ("kernel.c", "kernel.h", "step.c")
#: Folders of the repository that are no part of the add-on.
NOT_SHIPPED = ("benchmarks", "experiments", "tests", "tools")


class BuildError(RuntimeError):
    """A build step failed; the message says which."""


def find_blender_ext() -> Path:
    """``blender_ext.py`` inside the installed ``bpy`` wheel (without importing ``bpy``)."""
    override = os.environ.get("BLENDER_EXT_PY")
    if override:
        return Path(override)
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise BuildError("the bpy wheel is not installed for " + sys.executable)
    for location in spec.submodule_search_locations:
        pattern = os.path.join(location, "*", "scripts", "addons_core", "bl_pkg", "cli",
                               "blender_ext.py")
        found = sorted(glob.glob(pattern))
        if found:
            return Path(found[-1])
    raise BuildError("blender_ext.py not found inside the bpy wheel")


def manifest_info(manifest: Path = MANIFEST) -> dict:
    with open(manifest, "rb") as fh:
        return tomllib.load(fh)


def library(platform: str) -> str:
    """The kernel library of ``platform``, relative to the add-on's package."""
    return f"{KERNEL}/bin/{platform}/{LIBRARY_NAME}{SUFFIXES[platform]}"


def stage(stage_root: Path, platform: str) -> Path:
    """Copy the add-on package (with ``platform``'s kernel library alone) and the manifest into
    ``stage_root/<id>``; return that folder."""
    info = manifest_info()
    if not (PACKAGE / "__init__.py").is_file():
        raise BuildError(f"{PACKAGE} has no __init__.py")
    if not (PACKAGE / library(platform)).is_file():
        raise BuildError(f"no compiled kernel for {platform} ({library(platform)}): run "
                         "tools/dev.sh kernel")
    target = stage_root / info["id"]
    if target.exists():
        shutil.rmtree(target)
    stage_root.mkdir(parents=True, exist_ok=True)
    others = shutil.ignore_patterns(*(name for name in SUFFIXES if name != platform))

    def ignored(directory: str, names: list[str]) -> set[str]:
        dropped = set(shutil.ignore_patterns(*IGNORED)(directory, names))
        if Path(directory).name == "bin" and Path(directory).parent.name == "kernel":
            dropped |= others(directory, names)  # the other platforms' libraries
        return dropped

    # symlinks=False copies what a symlink points to: the solver becomes part of the package.
    shutil.copytree(PACKAGE, target, symlinks=False, ignore=ignored)
    solver = target / "solver"
    if not (solver / "__init__.py").is_file():
        raise BuildError("the staged package has no solver/ (is coupled_spine_addon/solver "
                         "a symlink to ../solver?)")
    shutil.copy2(MANIFEST, target / "blender_manifest.toml")
    return target


def zip_name(info: dict, platform: str) -> str:
    """The file name Blender's builder gives ``platform``'s zip."""
    return f"{info['id']}-{info['version']}-{platform.replace('-', '_')}.zip"


def check_zip(path: Path, platform: str) -> list[str]:
    """What is wrong with ``platform``'s zip at ``path`` (nothing: an empty list): its manifest
    declares that platform alone, it holds that platform's kernel library and no other, the
    kernel's C source, and nothing of the repository's development folders."""
    problems = []
    with zipfile.ZipFile(path) as archive:
        names = archive.namelist()
        manifest = tomllib.loads(archive.read("blender_manifest.toml").decode())
    generated = manifest.get("build", {}).get("generated", {}).get("platforms")
    if generated != [platform]:
        problems.append(f"its manifest's generated platforms are {generated}, not [{platform!r}]")
    if platform not in manifest.get("platforms", []):
        problems.append(f"its manifest's platforms do not list {platform}")
    libraries = sorted(n for n in names if n.startswith(f"{KERNEL}/bin/") and not n.endswith("/"))
    if libraries != [library(platform)]:
        problems.append(f"its kernel libraries are {libraries}, not [{library(platform)!r}]")
    missing = [f"{KERNEL}/{source}" for source in KERNEL_SOURCES
               if f"{KERNEL}/{source}" not in names]
    if missing:
        problems.append(f"the kernel's source is missing: {missing}")
    shipped = sorted({n.split("/")[0] for n in names} & set(NOT_SHIPPED))
    shipped += sorted({n for n in names for part in n.split("/")[1:-1] if part in NOT_SHIPPED})
    if shipped:
        problems.append(f"it holds development folders: {shipped}")
    return problems


def _run(cmd: list[str]) -> str:
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    output = (proc.stdout + proc.stderr).strip()
    if proc.returncode != 0:
        raise BuildError(f"{' '.join(cmd[1:3])} failed:\n{output}")
    return output


def build(output_dir: Path, build_dir: Path | None = None,
          platforms: list[str] | None = None) -> list[Path]:
    """Stage, build and check each platform's zip; return their paths.

    Args:
        output_dir: Where the zips go.
        build_dir: The staging area (default: ``build/``).
        platforms: Blender platform names (default: the manifest's ``platforms``).
    """
    info = manifest_info()
    declared = info.get("platforms", [])
    platforms = list(declared) if platforms is None else list(platforms)
    unknown = [p for p in platforms if p not in declared]
    if unknown or not platforms:
        raise BuildError(f"platforms {unknown or platforms} are not the manifest's {declared}")
    build_dir = Path(build_dir or REPO / "build")
    output_dir = Path(output_dir).resolve()
    output_dir.mkdir(parents=True, exist_ok=True)
    ext = str(find_blender_ext())
    zips = []
    for platform in platforms:
        staged = stage(build_dir / "stage" / platform, platform)
        split = build_dir / "split" / platform  # the builder writes a zip for every platform
        if split.exists():
            shutil.rmtree(split)
        split.mkdir(parents=True)
        _run([sys.executable, ext, "build", "--source-dir", str(staged),
              "--output-dir", str(split), "--split-platforms"])
        built = split / zip_name(info, platform)
        if not built.is_file():
            raise BuildError(f"blender_ext.py build did not write {built.name}")
        zip_path = output_dir / built.name
        shutil.move(built, zip_path)  # (the others hold this platform's library: dropped)
        shutil.rmtree(split)
        _run([sys.executable, ext, "validate", str(zip_path)])
        problems = check_zip(zip_path, platform)
        if problems:
            raise BuildError(f"{zip_path.name}: " + "; ".join(problems))
        zips.append(zip_path)
    return zips


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output-dir", default=str(REPO / "dist"),
                        help="where the zips go (default: dist/)")
    parser.add_argument("--build-dir", default=str(REPO / "build"),
                        help="staging area (default: build/)")
    parser.add_argument("--platforms", nargs="+", choices=tuple(SUFFIXES), default=None,
                        help="only these platforms (default: the manifest's)")
    args = parser.parse_args(argv)
    try:
        zips = build(Path(args.output_dir), Path(args.build_dir), args.platforms)
    except (BuildError, OSError) as exc:
        print(f"build_extension: {exc}", file=sys.stderr)
        return 1
    for zip_path in zips:
        print(zip_path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
