"""Build the Coupled Spine extension zip with Blender's own extension builder.

Run with any Python that has the ``bpy`` wheel installed::

    python tools/build_extension.py [--output-dir dist]

It stages a clean copy of ``coupled_spine_addon/`` into ``build/stage/coupled_spine`` (the
``solver`` symlink resolved into a real copy, no ``__pycache__``, no dotfiles)
together with ``blender_manifest.toml``, runs ``blender_ext.py build`` on it, then
``blender_ext.py validate`` on the zip, and prints the zip's path.  The exit code is non-zero
on any failure.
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
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PACKAGE = REPO / "coupled_spine_addon"
MANIFEST = REPO / "blender_manifest.toml"
IGNORED = ("__pycache__", "*.pyc", "*.pyo", "tests", ".*", "*.blend1", "*.zip")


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


def stage(stage_root: Path) -> Path:
    """Copy the add-on package and the manifest into ``stage_root/<id>``; return that folder."""
    info = manifest_info()
    if not (PACKAGE / "__init__.py").is_file():
        raise BuildError(f"{PACKAGE} has no __init__.py")
    target = stage_root / info["id"]
    if target.exists():
        shutil.rmtree(target)
    stage_root.mkdir(parents=True, exist_ok=True)
    # symlinks=False copies what a symlink points to: the solver becomes part of the package.
    shutil.copytree(PACKAGE, target, symlinks=False, ignore=shutil.ignore_patterns(*IGNORED))
    solver = target / "solver"
    if not (solver / "__init__.py").is_file():
        raise BuildError("the staged package has no solver/ (is coupled_spine_addon/solver "
                         "a symlink to ../solver?)")
    shutil.copy2(MANIFEST, target / "blender_manifest.toml")
    return target


def _run(cmd: list[str]) -> str:
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    output = (proc.stdout + proc.stderr).strip()
    if proc.returncode != 0:
        raise BuildError(f"{' '.join(cmd[1:3])} failed:\n{output}")
    return output


def build(output_dir: Path, build_dir: Path | None = None) -> Path:
    """Stage, build and validate; return the zip's path."""
    info = manifest_info()
    build_dir = build_dir or REPO / "build"
    output_dir = Path(output_dir).resolve()
    output_dir.mkdir(parents=True, exist_ok=True)
    staged = stage(build_dir / "stage")
    zip_path = output_dir / f"{info['id']}-{info['version']}.zip"
    if zip_path.exists():
        zip_path.unlink()
    ext = str(find_blender_ext())
    _run([sys.executable, ext, "build", "--source-dir", str(staged),
          "--output-dir", str(output_dir)])
    if not zip_path.is_file():
        raise BuildError(f"blender_ext.py build did not write {zip_path}")
    _run([sys.executable, ext, "validate", str(zip_path)])
    return zip_path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output-dir", default=str(REPO / "dist"),
                        help="where the zip goes (default: dist/)")
    parser.add_argument("--build-dir", default=str(REPO / "build"),
                        help="staging area (default: build/)")
    args = parser.parse_args(argv)
    try:
        zip_path = build(Path(args.output_dir), Path(args.build_dir))
    except (BuildError, OSError) as exc:
        print(f"build_extension: {exc}", file=sys.stderr)
        return 1
    print(zip_path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
