"""The extension zips, one per platform: build them, check each holds its own platform's
kernel (by the library's own header: ELF, PE or Mach-O, and its machine) with the kernel's
source, install this platform's into a throwaway Blender user folder, use it (on the compiled
kernel), remove it.

Blender reads its user folders when ``bpy`` is first imported, so the install runs in a fresh
process of the same Python with ``HOME`` and ``BLENDER_USER_RESOURCES`` pointing at a temporary
folder: nothing touches a real user's Blender.
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

pytest.importorskip("bpy")

ROOT = Path(__file__).resolve().parents[2]
PKG = "bl_ext.user_default.coupled_spine"
PLATFORMS = ("linux-x64", "linux-arm64", "windows-x64", "macos-arm64", "macos-x64")
BIN = ROOT / "solver" / "kernel" / "bin"
SUFFIXES = {"linux": ".so", "windows": ".dll", "macos": ".dylib"}

INSTALL_SCRIPT = r'''
import importlib, json, os, sys
import bpy

PKG = "bl_ext.user_default.coupled_spine"


def leftovers():
    """Everything of ours registered in Blender right now."""
    handlers = sorted(
        f"{name}:{getattr(fn, '__module__', '')}.{getattr(fn, '__name__', '')}"
        for name in dir(bpy.app.handlers) if not name.startswith("_")
        for fn in (getattr(bpy.app.handlers, name) if isinstance(
            getattr(bpy.app.handlers, name), list) else ())
        if "coupled_spine" in getattr(fn, "__module__", ""))
    types = sorted(n for n in dir(bpy.types) if n.upper().startswith("COUPLED_SPINE")
                   or n.startswith("CoupledSpine"))
    props = sorted(f"{t.__name__}.{p}" for t in (bpy.types.Object, bpy.types.Armature,
                                                 bpy.types.Bone, bpy.types.Scene)
                   for p in dir(t) if p.startswith("coupled_spine"))
    return {"handlers": handlers, "types": types, "props": props}


out = {"before": leftovers()}
prefs = bpy.context.preferences
repo_index = [r.module for r in prefs.extensions.repos].index("user_default")
repo_dir = prefs.extensions.repos[repo_index].directory
out["repo_dir"] = repo_dir
assert bpy.ops.extensions.package_install_files(
    filepath=os.environ["CS_ZIP"], repo="user_default", enable_on_install=True) == {"FINISHED"}
out["enabled"] = PKG in [a.module for a in prefs.addons]
out["installed_files"] = sorted(os.listdir(os.path.join(repo_dir, "coupled_spine")))
out["while_enabled"] = leftovers()
ext = sys.modules[PKG]
out["module_file"] = ext.__file__
out["kernel"] = ext.solver.kernel.status()
for name in ("ui.operators.bake", "headless.demo", "bridge.keyframes"):
    importlib.import_module(f"{PKG}.{name}")

# The hook: the add-on's register() should register the bake module; do it here if not yet.
own_bake = not ext.ui.operators.bake.COUPLED_SPINE_OT_bake.is_registered
out["bake_registered_by_addon"] = not own_bake
if own_bake:
    bpy.utils.register_class(ext.ui.operators.bake.COUPLED_SPINE_OT_bake)

bpy.ops.wm.read_homefile(use_empty=True)
obj = ext.headless.demo.build_humanoid("Body", "COUPLED8", 0.0, size=0.3, period=12)
assert bpy.ops.coupled_spine.bake(use_scene_range=False, frame_start=1,
                                  frame_end=36) == {"FINISHED"}
bag = ext.bridge.keyframes.find_channelbag(obj)
out["keyed_bones"] = len({fc.group.name for fc in bag.fcurves})
out["keys_per_curve"] = sorted({len(fc.keyframe_points) for fc in bag.fcurves})
out["drift"] = [d.value for d in obj.coupled_spine_bake.drift]
bpy.context.scene.frame_set(20)
hand = obj.matrix_world @ obj.pose.bones["l_radiocarpal"].tail
goal = [t.target for t in obj.coupled_spine.tasks if t.bone == "l_radiocarpal"][0]
out["hand_error"] = (hand - goal.matrix_world.translation).length
bpy.ops.wm.read_homefile(use_empty=True)

if own_bake:
    bpy.utils.unregister_class(ext.ui.operators.bake.COUPLED_SPINE_OT_bake)
bpy.ops.preferences.addon_disable(module=PKG)
out["after_disable"] = leftovers()
assert bpy.ops.extensions.package_uninstall(repo_index=repo_index,
                                            pkg_id="coupled_spine") == {"FINISHED"}
out["after_uninstall"] = leftovers()
out["still_enabled"] = PKG in [a.module for a in prefs.addons]
out["folder_left"] = os.path.exists(os.path.join(repo_dir, "coupled_spine"))
print("RESULT " + json.dumps(out))
'''


def _library(platform: str) -> str:
    return f"solver/kernel/bin/{platform}/coupled_spine_kernel{SUFFIXES[platform.split('-')[0]]}"


def _native() -> str:
    import platform

    cpu = {"x86_64": "x64", "amd64": "x64", "aarch64": "arm64", "arm64": "arm64"}
    system = {"linux": "linux", "win32": "windows", "darwin": "macos"}[sys.platform]
    return f"{system}-{cpu[platform.machine().lower()]}"


@pytest.fixture(scope="module")
def extension_zips(tmp_path_factory) -> dict[str, Path]:
    """Every platform's zip whose kernel is built (``tools/dev.sh kernel``; this platform's
    always: ``tools/dev.sh test`` builds them all)."""
    built = [p for p in PLATFORMS if (ROOT / "coupled_spine_addon" / _library(p)).is_file()]
    assert _native() in built, f"no kernel built for {_native()}: run tools/dev.sh kernel"
    out = tmp_path_factory.mktemp("dist")
    build = tmp_path_factory.mktemp("build")
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "build_extension.py"),
                           "--output-dir", str(out), "--build-dir", str(build),
                           "--platforms", *built],
                          capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr
    paths = [Path(line) for line in proc.stdout.strip().splitlines()]
    names = [f"coupled_spine-0.1.0-{p.replace('-', '_')}.zip" for p in built]
    assert paths == [out / name for name in names] and all(p.is_file() for p in paths)
    assert sorted(os.listdir(out)) == sorted(names)  # (no zip of another platform left)
    return dict(zip(built, paths, strict=True))


@pytest.fixture(scope="module")
def extension_zip(extension_zips) -> Path:
    """This platform's zip."""
    return extension_zips[_native()]


def _machine(binary: bytes) -> str:
    """The platform a shared library is for, read from its own header."""
    if binary[:4] == b"\x7fELF":
        machine = struct.unpack_from("<H", binary, 18)[0]
        return {0x3E: "linux-x64", 0xB7: "linux-arm64"}.get(machine, f"ELF {machine:#x}")
    if binary[:2] == b"MZ":
        pe = struct.unpack_from("<I", binary, 0x3C)[0]
        assert binary[pe:pe + 4] == b"PE\0\0"
        machine = struct.unpack_from("<H", binary, pe + 4)[0]
        return {0x8664: "windows-x64"}.get(machine, f"PE {machine:#x}")
    magic, cpu = struct.unpack_from("<II", binary, 0)
    assert magic == 0xFEEDFACF, f"not a 64-bit Mach-O library: {magic:#x}"
    return {0x01000007: "macos-x64", 0x0100000C: "macos-arm64"}.get(cpu, f"Mach-O {cpu:#x}")


@pytest.mark.parametrize("platform", PLATFORMS)
def test_each_platforms_zip_holds_its_own_kernel_and_its_source(extension_zips, platform):
    if platform not in extension_zips:
        if os.environ.get("COUPLED_SPINE_REQUIRE_KERNEL") == "1":
            pytest.fail(f"{platform}: no kernel built (tools/dev.sh kernel)")
        pytest.skip(f"{platform}: no kernel built (tools/dev.sh kernel)")
    with zipfile.ZipFile(extension_zips[platform]) as zf:
        names = zf.namelist()
        manifest = tomllib.loads(zf.read("blender_manifest.toml").decode())
        libraries = [n for n in names if n.startswith("solver/kernel/bin/")
                     and not n.endswith("/")]
        binary = zf.read(libraries[0]) if libraries else b""
        sources = {name: zf.read(f"solver/kernel/{name}") for name in
                   ("kernel.c", "kernel.h", "step.c") if f"solver/kernel/{name}" in names}
    assert manifest["platforms"] == list(PLATFORMS)  # the source manifest's, as written
    assert manifest["build"]["generated"]["platforms"] == [platform]  # Blender's split
    assert libraries == [_library(platform)]  # its own library, no other platform's
    assert _machine(binary) == platform
    assert binary == (ROOT / "coupled_spine_addon" / _library(platform)).read_bytes()
    assert sources.keys() == {"kernel.c", "kernel.h", "step.c"}  # the kernel's source
    for name, text in sources.items():
        assert text == (ROOT / "solver" / "kernel" / name).read_bytes(), name
    assert "cs_exact_step" in sources["kernel.h"].decode()
    assert not [n for n in names if n.split("/")[0] in ("benchmarks", "experiments", "tests",
                                                        "tools")
                or "/experiments/" in n or "/benchmarks/" in n or "/tests/" in n]


def test_zip_holds_a_clean_package(extension_zip):
    with zipfile.ZipFile(extension_zip) as zf:
        names = zf.namelist()
        manifest = zf.read("blender_manifest.toml").decode()
    assert "__init__.py" in names and "solving/bake.py" in names and "headless/cli.py" in names
    assert "solver/__init__.py" in names and "solver/skeleton.py" in names  # symlink resolved
    assert "solver/body/data/spine_ranges.toml" in names
    assert "solver/body/data/body_limits.toml" in names
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")
                or n.startswith("tests/") or "/." in n or n.startswith(".")]
    assert not [n for n in names if "numpy" in n or n.endswith(".whl")]
    assert not [n for n in names if n.endswith("bench.py")]  # development tools stay out
    assert not [n for n in names if n.split("/")[0] in ("benchmarks", "experiments")
                or "/experiments/" in n or n.endswith("mjcf.py")]  # nor the lab's packages
    assert 'id = "coupled_spine"' in manifest and 'blender_version_min = "4.5.0"' in manifest
    assert "SPDX:GPL-3.0-or-later" in manifest


def test_install_use_and_remove_in_a_throwaway_user_folder(extension_zip, tmp_path):
    home = tmp_path / "home"
    home.mkdir()
    env = dict(os.environ)
    env.update(HOME=str(home), BLENDER_USER_RESOURCES=str(home / "blender"),
               CS_ZIP=str(extension_zip))
    env.pop("PYTHONPATH", None)  # the installed copy only, not the repository's
    env.pop("COUPLED_SPINE_KERNEL", None)  # (the default path: the compiled kernel)
    proc = subprocess.run([sys.executable, "-c", INSTALL_SCRIPT], capture_output=True,
                          text=True, timeout=600, env=env, cwd=tmp_path, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT "))
    out = json.loads(line.removeprefix("RESULT "))

    assert Path(out["repo_dir"]).is_relative_to(home)  # nothing outside the throwaway folder
    assert out["enabled"] and Path(out["module_file"]).is_relative_to(home)
    assert out["kernel"] == f"compiled kernel ({_native()})"  # the zip's own library loads
    assert "blender_manifest.toml" in out["installed_files"]
    assert out["before"] == {"handlers": [], "types": [], "props": []}
    enabled = out["while_enabled"]
    assert any("frame_change_post" in h for h in enabled["handlers"])
    assert "COUPLED_SPINE_OT_add_periodic_path" in enabled["types"]
    assert "Object.coupled_spine" in enabled["props"]

    assert out["keyed_bones"] > 20 and out["keys_per_curve"] == [36]
    assert len(out["drift"]) == 3 and out["drift"][0] == 0.0
    assert out["hand_error"] < 0.05

    assert out["after_disable"] == out["before"], out["after_disable"]
    assert out["after_uninstall"] == out["before"]
    assert not out["still_enabled"] and not out["folder_left"]


EXIT_SCRIPT = r'''
import os
import bpy

assert bpy.ops.extensions.package_install_files(
    filepath=os.environ["CS_ZIP"], repo="user_default", enable_on_install=True) == {"FINISHED"}
bpy.ops.coupled_spine.add_humanoid(spine="COUPLED8", body="SPINE", live=True)
print("installed and used")
'''


def test_installing_and_exiting_prints_no_exception(extension_zip, tmp_path):
    """Exiting with the installed add-on still enabled unregisters it once, quietly (Blender's
    own disable at exit and the add-on's exit hook both call unregister)."""
    home = tmp_path / "home"
    home.mkdir()
    env = dict(os.environ)
    env.update(HOME=str(home), BLENDER_USER_RESOURCES=str(home / "blender"),
               CS_ZIP=str(extension_zip))
    env.pop("PYTHONPATH", None)
    proc = subprocess.run([sys.executable, "-c", EXIT_SCRIPT], capture_output=True, text=True,
                          timeout=300, env=env, cwd=tmp_path, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "installed and used" in proc.stdout
    for words in ("Exception in module unregister", "Traceback", "bl_rna"):
        assert words not in proc.stderr + proc.stdout, proc.stderr[-3000:]
