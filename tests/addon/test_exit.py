"""A script that registers the add-on in the ``bpy`` module and exits, exits cleanly (on bpy
4.5 such a script crashed with signal 11 or hung while the add-on's classes were registered)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("bpy")

ROOT = Path(__file__).resolve().parents[2]

SCRIPTS = {
    "register and exit": "import bpy, coupled_spine_addon; coupled_spine_addon.register()",
    "use it and exit": (
        "import bpy, coupled_spine_addon\n"
        "coupled_spine_addon.register()\n"
        "bpy.ops.coupled_spine.add_humanoid(spine='COUPLED8', body='SPINE', live=True)\n"
        "obj = bpy.context.active_object\n"
        "obj.data.bones.active = obj.data.bones['skullbase']\n"
        "assert bpy.ops.coupled_spine.add_goal() == {'FINISHED'}\n"
        "bpy.context.scene.frame_set(3)\n"
        "print('solved:', obj.coupled_spine.status)\n"
    ),
    "register twice over": (
        "import bpy, coupled_spine_addon\n"
        "coupled_spine_addon.register(); coupled_spine_addon.unregister()\n"
        "coupled_spine_addon.register()\n"
    ),
    "unregister before exit": (
        "import bpy, coupled_spine_addon\n"
        "coupled_spine_addon.register(); coupled_spine_addon.unregister()\n"
    ),
}


@pytest.mark.parametrize("name", list(SCRIPTS))
def test_a_script_registering_the_addon_exits_zero(name):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    try:
        proc = subprocess.run([sys.executable, "-c", SCRIPTS[name]], capture_output=True,
                              text=True, timeout=120, env=env, cwd=ROOT, check=False)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{name}: the interpreter hung at exit")
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-2000:])
    if name == "use it and exit":
        assert "solved: converged" in proc.stdout, proc.stdout
